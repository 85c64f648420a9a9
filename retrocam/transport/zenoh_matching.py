"""Whether a Zenoh publisher has a subscriber, kept current by Zenoh's matching listener.

The outputs ask before every message whether anyone reads it, so that nobody
pays for encoding what nobody reads. Asking Zenoh (``Publisher.matching_status``)
costs about 1 us on an idle process, but the call leaves Python's interpreter
lock and must take it back: with the detection threads busy, that costs 17 us
of CPU on average and up to a switch interval (5 ms) of waiting, for each of
the seven or so publishers a pair consults. A matching listener instead tells
``Matching`` when the answer changes, and the question becomes a read of a
Python attribute.

The listener is called on Zenoh's own network thread (``Callback(...,
indirect=False)``; it only stores a flag). zenoh-python's default would give
every listener a Python thread of its own: one per publisher, some 270 with
the default limit of per-marker topics, each of which also keeps the
interpreter from exiting until it is undeclared. ``indirect`` is marked
unstable by zenoh-python; should a release drop it, the default handler is
taken instead.

The listener reports the current status when it is declared with a
subscriber already there; the status read at construction covers the other
case. Whichever comes first is kept only if the listener has not spoken yet,
so a change reported while the status is read cannot be overwritten by the
older answer. ``Matching`` holds its publisher, which therefore lives at least
as long as the answer about it.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

log = logging.getLogger(__name__)


def _handler(changed: Any) -> Any:
    """``changed`` as a handler run on Zenoh's network thread (module docstring)."""
    import zenoh

    try:
        return zenoh.handlers.Callback(changed, indirect=False)
    except TypeError:  # a zenoh-python without the (unstable) option
        return changed


class Matching:
    """``matching``: whether ``publisher`` (held as ``publisher``) has a matching subscriber
    (see the module docstring)."""

    def __init__(self, publisher: Any) -> None:
        self._lock = threading.Lock()
        self._matching: bool | None = None
        self.publisher = publisher
        self._listener = publisher.declare_matching_listener(_handler(self._changed))
        try:
            now = bool(publisher.matching_status.matching)
        except BaseException:
            self.close()
            raise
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


def matching_of(publisher: Any) -> Matching:
    """``Matching(publisher)``, the publisher undeclared if that fails (its owner, whose
    constructor fails with it, would never undeclare it)."""
    try:
        return Matching(publisher)
    except BaseException:
        try:
            publisher.undeclare()
        except Exception:
            log.debug("zenoh: undeclaring a publisher failed", exc_info=True)
        raise
