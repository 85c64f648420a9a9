"""Optional camera features, discovered at run time with ``Camera.capability(Kind)``.

A capability is an object the camera hands out only when the device really has
the feature: a D435 offers ``EmitterControl``, a Kinect V2 or a recording does
not. Callers ask instead of checking flags::

    emitter = camera.capability(EmitterControl)
    if emitter is None:
        ...  # this camera has no projector to switch
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Literal

EmitterMode = Literal["off", "on", "interleaved"]
EMITTER_MODES: tuple[EmitterMode, ...] = ("off", "on", "interleaved")


@dataclass(frozen=True)
class EmitterState:
    """The IR projector's state as the device reports it.

    Attributes:
        mode: ``off`` (clean IR, no depth), ``on`` (laser on), or ``interleaved``
            (the projector toggles every frame).
        laser_power_mw: projector power in milliwatts, None when unknown.
    """

    mode: EmitterMode
    laser_power_mw: float | None = None


class EmitterControl(ABC):
    """Switches a camera's IR projector."""

    #: Modes this device accepts.
    modes: tuple[EmitterMode, ...] = EMITTER_MODES
    #: ``(min, max, step)`` of ``laser_power_mw``, or None when power is fixed.
    laser_power_range_mw: tuple[float, float, float] | None = None

    @abstractmethod
    def get_emitter(self) -> EmitterState:
        """Read the state back from the device."""

    @abstractmethod
    def set_emitter(self, mode: EmitterMode, laser_power_mw: float | None = None) -> EmitterState:
        """Switch the projector and return the state the device now reports.

        Raises:
            UnsupportedError: the mode or power is not available on this device, with the reason.
        """
