"""A bound on what clients can make the SDK log.

The Foxglove SDK logs (through Python's ``logging``, under ``foxglove.*``) one
ERROR line per invalid request a client sends. A client that sends thousands
would fill the robot's journal, so the per-client loggers pass at most
``BURST`` records per ``WINDOW_S`` seconds; the rest are counted, and the count
is logged once the window has passed.

The server's logger also says ``Registered client <address>`` and
``Unregistered client <address>`` at INFO for every connection, and at ERROR
``Dropping client <address>: handshake failed`` or ``Failed to send required
server info`` for one that goes before its handshake is done, so a client that
reconnects (or resets) in a loop would fill the journal as well. Those lines get a
limit of their own (``ConnectionLogLimit``; a request flood does not hide who
connects), and the server's other lines (start, shutdown) are left alone. The
lines are told apart by their text: if a later SDK words them differently they
pass unlimited rather than being lost.
"""

from __future__ import annotations

import logging
import threading
import time

#: The SDK's loggers that speak about one client's requests and connection.
CLIENT_LOGGERS = (
    "foxglove.websocket.connected_client",
    "foxglove.websocket.connected_client.poller",
)
BURST = 5
WINDOW_S = 10.0

log = logging.getLogger(__name__)


class ClientLogLimit(logging.Filter):
    """Passes ``burst`` records per ``window_s`` seconds; counts and reports the rest."""

    #: What the records are about, for the count of those not logged.
    about = "clients' requests"

    def __init__(self, burst: int = BURST, window_s: float = WINDOW_S) -> None:
        super().__init__()
        self.burst = burst
        self.window_s = window_s
        self._lock = threading.Lock()
        self._start = time.monotonic()
        self._passed = 0
        self.suppressed = 0
        self._pending = 0

    def filter(self, record: logging.LogRecord) -> bool:
        now = time.monotonic()
        report = 0
        with self._lock:
            if now - self._start >= self.window_s:
                report, self._pending = self._pending, 0
                self._start, self._passed = now, 0
            ok = self._passed < self.burst
            if ok:
                self._passed += 1
            else:
                self._pending += 1
                self.suppressed += 1
        if report:
            log.warning(
                "foxglove: %d more messages about %s were not logged (at most %d per %.0f s)",
                report,
                self.about,
                self.burst,
                self.window_s,
            )
        return ok


class ConnectionLogLimit(ClientLogLimit):
    """``ClientLogLimit`` for the server logger's lines about connections only."""

    about = "clients connecting and leaving"

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.getMessage().startswith(CONNECTION_LINES):
            return True
        return super().filter(record)


#: The SDK's logger of the server as a whole, and the starts of its per-connection lines.
SERVER_LOGGER = "foxglove.websocket.server"
CONNECTION_LINES = (
    "Registered client",
    "Unregistered client",
    "Dropping client",
    "Failed to send required server info",
)

#: The limits of the process, shared by every server (the SDK's loggers are global).
_LIMIT = ClientLogLimit()
_CONNECTIONS = ConnectionLogLimit()


def limit_client_logs() -> ClientLogLimit:
    """Install the limits on the SDK's loggers (once per process); returns the requests' one."""
    for name in CLIENT_LOGGERS:
        logger = logging.getLogger(name)
        if _LIMIT not in logger.filters:
            logger.addFilter(_LIMIT)
    server = logging.getLogger(SERVER_LOGGER)
    if _CONNECTIONS not in server.filters:
        server.addFilter(_CONNECTIONS)
    return _LIMIT
