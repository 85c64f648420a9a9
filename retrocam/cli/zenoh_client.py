"""What ``listen``, ``emitter`` and ``status`` share: a Zenoh session towards a running daemon."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from typing import Any

from ..config import load_config
from ..errors import ConfigError, RetrocamError
from ..transport.zenoh_config import ZenohConfig


def add_session_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "-c", "--config", help="the daemon's configuration (for its zenoh section and cameras)"
    )
    p.add_argument(
        "--connect",
        action="append",
        help="Zenoh endpoint of the daemon (default: the config's listen endpoints, else tcp/127.0.0.1:7447)",
    )
    p.add_argument("--prefix", help="key prefix (default: the config's, else retrocam)")


def client_config(args: argparse.Namespace) -> ZenohConfig:
    """A peer that listens on nothing and connects to the daemon's endpoints."""
    base = load_config(args.config).zenoh if args.config else ZenohConfig()
    connect = tuple(
        args.connect or [e.replace("0.0.0.0", "127.0.0.1") for e in base.listen] or base.connect
    )
    return replace(base, mode="peer", listen=(), connect=connect, prefix=args.prefix or base.prefix)


def query(
    session: Any, selector: str, timeout_s: float, payload: bytes | None = None
) -> Any | None:
    """The first reply's JSON, or None when nobody answered.

    Raises:
        RetrocamError: the daemon answered with an error.
    """
    replies = (
        session.get(selector, payload=payload, timeout=timeout_s)
        if payload
        else session.get(selector, timeout=timeout_s)
    )
    for reply in replies:
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
        err = reply.err.payload.to_bytes() if reply.err is not None else b""
        try:
            message = json.loads(err).get("error", err.decode())
        except (ValueError, AttributeError):
            message = err.decode(errors="replace")
        raise RetrocamError(message)
    return None


def need_zenoh() -> Any:
    try:
        from ..transport import zenoh_link
    except ImportError:
        raise ConfigError("this command needs Zenoh: pip install 'retrocam[zenoh]'") from None
    return zenoh_link
