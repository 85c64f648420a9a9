"""``retrocam emitter``: show or switch a camera's IR projector.

Through the running daemon's ``<prefix>/<camera>/emitter`` queryable; when no
daemon answers, the device is opened directly from the configuration (the
projector setting stays on the device after it is closed).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from typing import Any

from ..backends.capabilities import EMITTER_MODES, EmitterControl
from ..backends.registry import load_backend
from ..config import load_config
from ..errors import ConfigError, UnsupportedError
from .arguments import seconds
from .zenoh_client import add_session_arguments, client_config, need_zenoh, query

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "emitter", help="show or set a camera's IR projector (off | on | interleaved)"
    )
    p.add_argument("camera", help="camera name in the configuration")
    p.add_argument("mode", nargs="?", choices=EMITTER_MODES)
    p.add_argument(
        "--laser-power", type=float, metavar="MW", help="projector power, 0-360 in steps of 30"
    )
    add_session_arguments(p)
    p.add_argument(
        "--timeout",
        type=seconds,
        help="seconds to wait for a daemon (default: the config's query_timeout_s, else 2)",
    )
    p.set_defaults(func=run)


def _print(state: dict[str, Any]) -> None:
    power = state.get("laser_power_mw")
    print(f"{state['camera']}: {state['mode']}" + (f", {power:g} mW" if power is not None else ""))


def _direct(args: argparse.Namespace) -> dict[str, Any]:
    if not args.config:
        msg = "no daemon answered; give -c CONFIG to open the camera directly"
        raise ConfigError(msg)
    config = load_config(args.config)
    if args.camera not in config.cameras:
        msg = f"{args.config} has no camera {args.camera!r} (it has {', '.join(config.cameras)})"
        raise ConfigError(msg)
    cfg = config.cameras[args.camera]
    with load_backend(cfg.backend)(args.camera, cfg.options) as cam:
        control = cam.capability(EmitterControl)
        if control is None:
            msg = f"camera {args.camera!r} has no switchable IR projector"
            raise UnsupportedError(msg)
        st = (
            control.set_emitter(args.mode, args.laser_power) if args.mode else control.get_emitter()
        )
    return {"camera": args.camera, "mode": st.mode, "laser_power_mw": st.laser_power_mw}


def run(args: argparse.Namespace) -> int:
    if args.laser_power is not None and not args.mode:
        raise ConfigError("--laser-power needs a mode (on or interleaved)")
    state = None
    try:
        zl = need_zenoh()
    except ConfigError:
        zl = None
    if zl is not None:
        cfg = client_config(args)
        timeout = cfg.query_timeout_s if args.timeout is None else args.timeout
        session = zl.open_session(cfg)
        try:
            params = {}
            if args.mode:
                params["mode"] = args.mode
            if args.laser_power is not None:
                params["laser_power_mw"] = args.laser_power
            key = f"{cfg.prefix}/{args.camera}/emitter"
            t0 = time.monotonic()
            state = query(session, key, timeout)  # is a daemon there? (a get: safe to repeat)
            if state is not None and params:
                left = max(0.5, timeout - (time.monotonic() - t0))
                state = query(session, key, left, json.dumps(params).encode(), idempotent=False)
        finally:
            session.close()
    if state is None:
        print("no daemon answered; opening the camera directly", file=sys.stderr)
        state = _direct(args)
    _print(state)
    return 0
