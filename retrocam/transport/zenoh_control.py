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
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import Any

import zenoh

from ..control import Control, ControlError
from ..errors import RetrocamError

log = logging.getLogger(__name__)


def request_parameters(query: Any) -> dict[str, Any]:
    """A query's ``k=v;k=v`` parameters, merged with its JSON-object payload."""
    params: dict[str, Any] = {}
    text = str(query.parameters or "")
    for part in text.replace("&", ";").split(";"):
        if "=" in part:
            k, v = part.split("=", 1)
            params[k] = v
    if query.payload is not None:
        raw = query.payload.to_bytes()
        if raw.strip():
            try:
                body = json.loads(raw)
            except ValueError:
                body = None
            if not isinstance(body, dict):
                msg = 'the payload must be a JSON object such as {"mode": "on"}'
                raise ControlError(msg)
            params.update(body)
    return params


class ZenohControlServer:
    """Declares the control queryables on ``session`` and answers them from ``control``."""

    def __init__(self, session: zenoh.Session, prefix: str, control: Control) -> None:
        self.prefix = prefix.strip("/")
        self.control = control
        p = self.prefix
        self._queryables = [
            session.declare_queryable(f"{p}/*/emitter", self._on_emitter),
            session.declare_queryable(f"{p}/*/status", self._on_camera_status),
            session.declare_queryable(f"{p}/status", self._on_status),
        ]

    def close(self) -> None:
        """Undeclare the queryables."""
        for q in self._queryables:
            try:
                q.undeclare()
            except Exception:
                log.debug("zenoh: undeclare failed", exc_info=True)
        self._queryables = []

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
            power = params.get("laser_power_mw")
            try:
                power_mw = None if power is None else float(power)
            except ValueError:
                msg = f"laser_power_mw: expected a number, got {power!r}"
                raise ControlError(msg) from None
            return self.control.set_emitter(camera, str(mode), power_mw)  # type: ignore[arg-type]

        self._reply(query, answer)

    def _on_camera_status(self, query: Any) -> None:
        self._reply(query, lambda: self.control.camera_status(self._camera_of(query)))

    def _on_status(self, query: Any) -> None:
        self._reply(query, self.control.status)
