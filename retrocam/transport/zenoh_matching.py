"""Whether a Zenoh publisher has a subscriber, kept current by Zenoh's matching listener.

The outputs ask before every message whether anyone reads it, so that nobody
pays for encoding what nobody reads. Asking Zenoh (``Publisher.matching_status``)
costs about 1 us on an idle process, but the call leaves Python's interpreter
lock and must take it back: with the detection threads busy, that costs 17 us
of CPU on average and up to a switch interval (5 ms) of waiting, for each of
the seven or so publishers a pair consults. A matching listener instead tells
``Matching`` when the answer changes (Zenoh calls it on its own thread), and
the question becomes a read of a Python attribute.

The listener reports the current status when it is declared with a
subscriber already there; the status read at construction covers the other
case. Whichever comes first is kept only if the listener has not spoken yet,
so a change reported while the status is read cannot be overwritten by the
older answer.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

log = logging.getLogger(__name__)


class Matching:
    """``matching``: whether ``publisher`` has a matching subscriber (see the module docstring)."""

    def __init__(self, publisher: Any) -> None:
        self._lock = threading.Lock()
        self._matching: bool | None = None
        self._listener = publisher.declare_matching_listener(self._changed)
        now = bool(publisher.matching_status.matching)
        with self._lock:
            if self._matching is None:
                self._matching = now

    def _changed(self, status: Any) -> None:
        with self._lock:
            self._matching = bool(status.matching)

    @property
    def matching(self) -> bool:
        """The last status Zenoh reported (read without waiting)."""
        return bool(self._matching)

    def close(self) -> None:
        """Undeclare the listener (idempotent; before its publisher is undeclared)."""
        listener, self._listener = self._listener, None
        if listener is None:
            return
        try:
            listener.undeclare()
        except Exception:
            log.debug("zenoh: undeclaring a matching listener failed", exc_info=True)
