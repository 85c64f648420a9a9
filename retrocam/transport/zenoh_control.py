"""The daemon's ``Control`` interface served as Zenoh queryables.

Keys (``<p>`` is the output's ``prefix``, ``retrocam`` by default):

==============================  =============================================================
``<p>/status``                  the whole daemon's status
``<p>/<camera>/status``         that camera's status
``<p>/<camera>/emitter``        get, or set with ``?mode=on;laser_power_mw=150``
                                (or a JSON payload ``{"mode": "on", "laser_power_mw": 150}``)
==============================  =============================================================

Replies are JSON. A request that cannot be carried out (an unknown camera, a
camera that is reconnecting or has no projector, a mode the device refuses)
gets an error reply ``{"error": "..."}`` with the reason. Zenoh calls the
handlers on its own threads; anything that touches a device is carried out on
the camera's thread by the ``Control`` implementation.

Each query is answered on a small pool of threads of its own, never on
Zenoh's callback thread: a request that waits for a slow camera (up to the
command timeout) must not hold up the requests for the other cameras. A
malformed request gets one error reply and one debug line, never a traceback,
so a client cannot flood the log.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import zenoh

from ..control import Control, ControlError
from ..errors import RetrocamError

log = logging.getLogger(__name__)


#: Largest request payload read; a control request is a few dozen bytes.
MAX_PAYLOAD_BYTES = 4096
#: Threads answering queries at once.
POOL_SIZE = 8


def request_parameters(query: Any) -> dict[str, Any]:
    """A query's ``k=v;k=v`` parameters, merged with its JSON-object payload.

    Raises:
        ControlError: the payload is too large or not a flat JSON object.
    """
    params: dict[str, Any] = {}
    text = str(query.parameters or "")
    for part in text.replace("&", ";").split(";"):
        if "=" in part:
            k, v = part.split("=", 1)
            params[k] = v
    if query.payload is not None:
        raw = query.payload.to_bytes()
        if len(raw) > MAX_PAYLOAD_BYTES:
            msg = f"the payload is {len(raw)} bytes; a request has at most {MAX_PAYLOAD_BYTES}"
            raise ControlError(msg)
        if raw.strip():
            try:
                body = json.loads(raw)
            except (ValueError, RecursionError):
                body = None
            if not isinstance(body, dict):
                msg = 'the payload must be a JSON object such as {"mode": "on"}'
                raise ControlError(msg)
            params.update(body)
    return params


def laser_power(value: Any) -> float | None:
    """A requested projector power in mW: None, or a finite number >= 0.

    Raises:
        ControlError: anything else (a list, a string that is no number, NaN, -5).
    """
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        msg = f"laser_power_mw: expected a number, got {type(value).__name__}"
        raise ControlError(msg)
    try:
        power = float(value)
    except (ValueError, OverflowError):
        msg = f"laser_power_mw: expected a number, got {str(value)[:40]!r}"
        raise ControlError(msg) from None
    if not math.isfinite(power) or power < 0:
        msg = f"laser_power_mw: expected a finite number >= 0, got {power}"
        raise ControlError(msg)
    return power + 0.0  # -0.0 is 0


class ZenohControlServer:
    """Declares the control queryables on ``session`` and answers them from ``control``."""

    def __init__(self, session: zenoh.Session, prefix: str, control: Control) -> None:
        self.prefix = prefix.strip("/")
        self.control = control
        self._pool = ThreadPoolExecutor(POOL_SIZE, thread_name_prefix="retrocam-control")
        p = self.prefix
        self._queryables = [
            session.declare_queryable(f"{p}/*/emitter", self._later(self._on_emitter)),
            session.declare_queryable(f"{p}/*/status", self._later(self._on_camera_status)),
            session.declare_queryable(f"{p}/status", self._later(self._on_status)),
        ]

    def _later(self, handler: Callable[[Any], None]) -> Callable[[Any], None]:
        def submit(query: Any) -> None:
            try:
                self._pool.submit(handler, query)
            except RuntimeError:  # shutting down: the query ends unanswered
                query.drop()

        return submit

    def close(self) -> None:
        """Undeclare the queryables; requests still waiting end unanswered."""
        for q in self._queryables:
            try:
                q.undeclare()
            except Exception:
                log.debug("zenoh: undeclare failed", exc_info=True)
        self._queryables = []
        self._pool.shutdown(wait=False, cancel_futures=True)

    def _camera_of(self, query: Any) -> str:
        camera = str(query.key_expr).removeprefix(self.prefix + "/").split("/", 1)[0]
        if camera not in self.control.cameras():
            known = ", ".join(self.control.cameras()) or "none"
            msg = f"no camera {camera!r} (cameras: {known})"
            raise ControlError(msg)
        return camera

    def _reply(self, query: Any, answer: Callable[[], dict[str, Any]]) -> None:
        try:
            try:
                body = answer()
            except RetrocamError as exc:
                log.debug("zenoh: %s: %s", query.selector, exc)
                query.reply_err(json.dumps({"error": str(exc)}))
                return
            except Exception as exc:
                log.exception("zenoh: query %s failed", query.selector)
                query.reply_err(json.dumps({"error": f"internal error: {exc}"}))
                return
            query.reply(query.key_expr, json.dumps(body))
        finally:
            # Finish the query now: a reference kept alive by an exception's traceback
            # would otherwise delay its end until garbage collection, and the client
            # would get a second reply ("Timeout") after the real one.
            query.drop()

    def _on_emitter(self, query: Any) -> None:
        def answer() -> dict[str, Any]:
            camera = self._camera_of(query)
            params = request_parameters(query)
            mode = params.get("mode")
            if mode is None:
                return self.control.get_emitter(camera)
            power_mw = laser_power(params.get("laser_power_mw"))
            return self.control.set_emitter(camera, str(mode), power_mw)  # type: ignore[arg-type]

        self._reply(query, answer)

    def _on_camera_status(self, query: Any) -> None:
        self._reply(query, lambda: self.control.camera_status(self._camera_of(query)))

    def _on_status(self, query: Any) -> None:
        self._reply(query, self.control.status)
