"""``retrocam``: one entry point, one subcommand per task.

A ``RetrocamError`` (bad configuration, missing file, unplugged camera) is
printed as one line, ``retrocam: error: ...``, with its exit status (2 for
configuration errors, 1 otherwise). Any other exception is a bug and keeps its
traceback.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence

from .. import __version__
from ..errors import RetrocamError
from . import (
    backends_cmd,
    detect_cmd,
    devices_cmd,
    doctor_cmd,
    emitter_cmd,
    eval_cmd,
    listen_cmd,
    marker_cmd,
    record_cmd,
    replay_cmd,
    run_cmd,
    simulate_cmd,
    status_cmd,
    udev_cmd,
)

COMMANDS = (
    run_cmd,
    replay_cmd,
    detect_cmd,
    record_cmd,
    backends_cmd,
    listen_cmd,
    emitter_cmd,
    status_cmd,
    devices_cmd,
    doctor_cmd,
    udev_cmd,
    marker_cmd,
    simulate_cmd,
    eval_cmd,
)


#: syslog priorities by logging level, for journald's ``<N>`` line prefixes.
_PRIORITY = {"CRITICAL": 2, "ERROR": 3, "WARNING": 4, "INFO": 6, "DEBUG": 7}


class _JournalFormatter(logging.Formatter):
    """``LEVEL logger: message`` on a terminal.

    Under systemd (``JOURNAL_STREAM`` set) the level becomes a ``<N>`` syslog
    priority prefix instead, which journald stores as the entry's priority, so
    ``journalctl -p warning -u retrocam`` filters by it.
    """

    def __init__(self) -> None:
        super().__init__()
        self.journal = bool(os.environ.get("JOURNAL_STREAM"))

    def format(self, record: logging.LogRecord) -> str:
        name = record.name.removeprefix("retrocam.")
        if self.journal:
            text = f"<{_PRIORITY.get(record.levelname, 6)}>{name}: {record.getMessage()}"
        else:
            text = f"{record.levelname} {name}: {record.getMessage()}"
        if record.exc_info:
            text += "\n" + self.formatException(record.exc_info)
        return text


def setup_logging(level: str) -> None:
    """Log to standard error at ``level``."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_JournalFormatter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="retrocam",
        description="Detect retroreflective ArUco markers in the RGB and IR images of depth cameras.",
    )
    parser.add_argument("--version", action="version", version=f"retrocam {__version__}")
    levels = ["debug", "info", "warning", "error"]
    level_help = "messages on standard error at this level and above (default: info)"
    parser.add_argument("--log-level", default="info", choices=levels, help=level_help)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in COMMANDS:
        module.add_parser(sub)
    # Also accepted after the command (`retrocam run --log-level debug`).
    for command in sub.choices.values():
        command.add_argument(
            "--log-level", default=argparse.SUPPRESS, choices=levels, help=level_help
        )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    try:
        return int(args.func(args))
    except RetrocamError as exc:
        print(f"retrocam: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
