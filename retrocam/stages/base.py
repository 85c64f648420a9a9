"""The ``Stage`` protocol: a step every fused result of one camera passes through, in order.

After fusion, each camera's results pass through the configured stages in the
order the ``stages:`` list gives, then go to the outputs. A stage:

- is created once per camera (``factory(options, camera)``), so what it keeps
  on ``self`` is that camera's state (a tracker's tracks, a filter's history);
- sees every result of its camera exactly once, in sequence order, always
  from the same thread (the camera's delivery thread, see
  ``pipeline/delivery.py``); it never needs a lock for its own state;
- returns the result to pass on: the same object, or a copy that adds to it
  (``dataclasses.replace`` with other ``markers`` or more ``annotations``);
- keeps counters (``counters()``), which the daemon shows in the camera's status.

A stage that raises is logged once and counted; the result goes on unchanged,
so a faulty stage never stops the outputs.
"""

from __future__ import annotations

from typing import Protocol

from ..result import PairResult


class Stage(Protocol):
    """One step of a camera's stage chain."""

    #: The stage's kind, as named in the configuration.
    name: str

    def process(self, result: PairResult) -> PairResult:
        """Take one result; return the result to pass on."""
        ...

    def counters(self) -> dict[str, int]:
        """What the stage has counted so far, for status (never decreasing)."""
        ...
