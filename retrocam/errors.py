"""The one exception hierarchy of retrocam.

Every error a user can cause or a device can raise is a ``RetrocamError``. The
command line turns these into one readable line and a non-zero exit; any other
exception is a bug and keeps its traceback.

Vendor SDK exceptions never leave a backend: each backend wraps them into the
matching ``CameraError`` subclass at the point where it calls the SDK.
"""

from __future__ import annotations


class RetrocamError(Exception):
    """Base class of every error retrocam raises on purpose."""

    #: Exit status the command line uses for this kind of error.
    exit_status: int = 1


class ConfigError(RetrocamError):
    """A configuration value, option or command-line argument is invalid.

    The message starts with the key path of the offending value, for example
    ``cameras.front.speed: expected a number, got 'fast'``.
    """

    exit_status = 2


class RecordingError(RetrocamError):
    """A recording cannot be read or written (missing, corrupt, wrong layout, disk full)."""


class CameraError(RetrocamError):
    """Base class of the errors a camera backend raises."""


class BackendUnavailableError(CameraError):
    """A backend's SDK or system library is not installed; the message says what to install."""


class DeviceNotFoundError(CameraError):
    """The requested device is not connected; the message lists what is."""


class DeviceLostError(CameraError):
    """The device stopped delivering frames or disappeared while streaming."""


class FrameTimeoutError(CameraError):
    """No frame pair arrived within the read timeout."""


class EndOfStreamError(CameraError):
    """A finite source (a recording without ``loop``) has delivered its last pair."""


class UnsupportedError(CameraError):
    """The camera cannot do what was asked (an option, a mode, a capability); the message says why."""
