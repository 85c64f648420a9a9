"""systemd's notify protocol: READY, STATUS, STOPPING and watchdog pings.

Under ``Type=notify`` systemd passes ``NOTIFY_SOCKET`` (a datagram socket,
``@`` for the abstract namespace) and, with ``WatchdogSec=``, ``WATCHDOG_USEC``.
Each message is ``KEY=VALUE`` lines in one datagram. Without ``NOTIFY_SOCKET``
every call does nothing, so the daemon runs the same in a terminal.

The daemon sends ``WATCHDOG=1`` from its main loop only while it is healthy;
``keepalive_if_due`` makes sure a ping goes out at least twice per watchdog
interval, as sd_notify(3) recommends, even when status updates are slower.
"""

from __future__ import annotations

import logging
import os
import socket
import time

log = logging.getLogger(__name__)


class Notifier:
    """Sends notifications to systemd; a no-op without ``NOTIFY_SOCKET``."""

    def __init__(self, address: str | None, watchdog_usec: int | None = None) -> None:
        self.address = address
        self.watchdog_s = watchdog_usec / 1e6 if watchdog_usec else None
        self._sock: socket.socket | None = None
        self._last_ping = 0.0
        if address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)

    @classmethod
    def from_environment(cls) -> Notifier:
        """From ``NOTIFY_SOCKET`` and ``WATCHDOG_USEC`` (checked against ``WATCHDOG_PID``)."""
        address = os.environ.get("NOTIFY_SOCKET") or None
        usec = os.environ.get("WATCHDOG_USEC")
        pid = os.environ.get("WATCHDOG_PID")
        if pid and pid.isdigit() and int(pid) != os.getpid():
            usec = None  # the watchdog is meant for another process
        return cls(address, int(usec) if usec and usec.isdigit() else None)

    @property
    def enabled(self) -> bool:
        """True when systemd listens."""
        return self._sock is not None

    def notify(self, *lines: str) -> None:
        """Send ``KEY=VALUE`` lines in one datagram."""
        if self._sock is None or self.address is None:
            return
        target = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            self._sock.sendto("\n".join(lines).encode(), target)
        except OSError as exc:
            log.debug("sd_notify to %s failed: %s", self.address, exc)
            return
        if any(line == "WATCHDOG=1" for line in lines):
            self._last_ping = time.monotonic()

    def keepalive_if_due(self, healthy: bool) -> None:
        """Ping the watchdog when half its interval has passed and the daemon is healthy."""
        if self.watchdog_s is None or not healthy:
            return
        if time.monotonic() - self._last_ping >= self.watchdog_s / 2:
            self.notify("WATCHDOG=1")
