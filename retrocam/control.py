"""The daemon's control interface, which any transport can serve.

A transport (``transport/zenoh_control.py`` today) turns remote requests into
calls on a ``Control`` and its return values or ``ControlError`` into replies.
The daemon implements it; the calls that touch a device are carried out on
that camera's own acquisition thread (see ``daemon/commands.py``), so a
transport thread never drives a device that is being closed or reopened.

Every method returns JSON-ready values. Errors a client can cause or must be
told about (an unknown camera, a camera that is reconnecting, a mode the device
refuses, a request that timed out) raise ``ControlError`` or another
``RetrocamError`` with a readable message.
"""

from __future__ import annotations

from typing import Any, Protocol

from .backends.capabilities import EmitterMode
from .errors import RetrocamError


class ControlError(RetrocamError):
    """A control request that cannot be carried out, with the reason."""


class Control(Protocol):
    """What a transport may ask of the daemon."""

    def cameras(self) -> list[str]:
        """The configured cameras' names."""
        ...

    def status(self) -> dict[str, Any]:
        """The whole daemon's status snapshot."""
        ...

    def camera_status(self, camera: str) -> dict[str, Any]:
        """One camera's status snapshot."""
        ...

    def get_emitter(self, camera: str) -> dict[str, Any]:
        """The IR projector state of ``camera`` as the device reports it."""
        ...

    def set_emitter(
        self, camera: str, mode: EmitterMode, laser_power_mw: float | None = None
    ) -> dict[str, Any]:
        """Switch the IR projector of ``camera``; returns the state the device then reports."""
        ...
