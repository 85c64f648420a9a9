"""Option types several backends share."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..geometry import Transform
from ..small_arrays import norm


@dataclass(frozen=True)
class TransformOptions:
    """A rigid transform in a configuration file.

    ``translation`` in metres; ``rotation`` as a quaternion ``[x, y, z, w]``.
    """

    translation: tuple[float, float, float] = field(metadata={"doc": "[x, y, z] in metres"})
    rotation: tuple[float, float, float, float] = field(
        default=(0.0, 0.0, 0.0, 1.0), metadata={"doc": "quaternion [x, y, z, w]"}
    )

    def __post_init__(self) -> None:
        if norm(self.rotation) < 1e-9:
            msg = "rotation: not a quaternion (all zero)"
            raise ValueError(msg)

    def transform(self) -> Transform:
        """As a ``Transform``."""
        return Transform.from_quat(self.rotation, self.translation)
