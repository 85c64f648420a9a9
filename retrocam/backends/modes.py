"""Stream modes (``WIDTHxHEIGHT@FPS``) as camera options name them."""

from __future__ import annotations

import re
from dataclasses import dataclass

from ..errors import ConfigError

_MODE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*(?:@\s*(\d+)\s*)?$")


@dataclass(frozen=True, order=True)
class StreamMode:
    """A stream's image size and frame rate."""

    width: int
    height: int
    fps: int

    @classmethod
    def parse(cls, text: str, default_fps: int = 30, what: str = "mode") -> StreamMode:
        """``"848x480@30"`` (or ``"848x480"`` at ``default_fps``) as a mode.

        Raises:
            ConfigError: the text is not WIDTHxHEIGHT[@FPS].
        """
        m = _MODE.match(text)
        if not m:
            msg = f"{what}: expected WIDTHxHEIGHT@FPS such as 848x480@30, got {text!r}"
            raise ConfigError(msg)
        w, h, fps = int(m[1]), int(m[2]), int(m[3]) if m[3] else default_fps
        return cls(w, h, fps)

    def __str__(self) -> str:
        return f"{self.width}x{self.height}@{self.fps}"


def mode_or_auto(value: str) -> str | None:
    """Check: ``auto`` or a valid ``WxH@FPS``."""
    if value == "auto":
        return None
    try:
        StreamMode.parse(value)
    except ConfigError as exc:
        return str(exc).partition(": ")[2]
    return None
