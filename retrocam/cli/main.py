"""``retrocam``: one entry point, one subcommand per task.

A ``RetrocamError`` (bad configuration, missing file, unplugged camera) is
printed as one line, ``retrocam: error: ...``, with its exit status (2 for
configuration errors, 1 otherwise). Any other exception is a bug and keeps its
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Collection, Sequence

from .. import __version__
from ..errors import RetrocamError

#: numpy's BLAS (OpenBLAS in numpy's wheels) on one thread, for every command.
#: retrocam's linear algebra is on matrices of 3x3 to 12x12 (poses, covariances,
#: filters), which OpenBLAS never splits across threads; its thread pool only
#: costs the start of every process, about 0.19 s of CPU on a 2-core machine
#: (``bench/replay_vs_naive.py``'s fixed cost went from 0.68 to 0.49 s).
#: Set before anything imports numpy (nothing above does). A thread count the user
#: gave OpenBLAS in any of the variables it reads wins. The daemon's camera
#: processes, and any program a command starts, inherit it.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")
if not any(os.environ.get(v) for v in BLAS_THREAD_VARIABLES):
    os.environ["OPENBLAS_NUM_THREADS"] = "1"

#: Every subcommand, in the order ``--help`` lists them: its name, the module of
#: ``retrocam.cli`` that builds its arguments and runs it, and its one-line help.
#:
#: The help is repeated here so that ``retrocam --help`` and ``retrocam
#: --version`` list the commands without importing their modules: those pull in
#: OpenCV's detector, the compiled corner kernels (numba), rosbags, matplotlib or
#: Zenoh, about a second of start-up a command that needs none of them should
#: not pay. Only the command on the command line is imported and given its full
#: arguments (``tests/test_startup.py`` checks both, and that these lines match
#: what each module says).
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("run", "run_cmd", "run the daemon (default: fake cameras replaying fakes/)"),
    ("replay", "replay_cmd", "detect and fuse markers in a recording"),
    (
        "view",
        "view_cmd",
        "draw a recording's detections: a contact sheet PNG, optionally a video",
    ),
    ("detect", "detect_cmd", "detect markers in images"),
    ("record", "record_cmd", "record a camera to a rosbag2/MCAP file"),
    ("backends", "backends_cmd", "list camera backends and why any is unavailable"),
    ("listen", "listen_cmd", "print what a running daemon publishes on Zenoh"),
    ("emitter", "emitter_cmd", "show or set a camera's IR projector (off | on | interleaved)"),
    ("status", "status_cmd", "show a running daemon's health (over Zenoh)"),
    (
        "devices",
        "devices_cmd",
        "list connected RealSense and Kinect V2 cameras (USB speed, access, SDK)",
    ),
    ("doctor", "doctor_cmd", "check SDKs, drivers, udev rules, USB ports and metadata"),
    ("udev", "udev_cmd", "install or print the cameras' udev rules"),
    (
        "kernels",
        "kernels_cmd",
        "build the corner kernel for this computer (start-up without numba)",
    ),
    (
        "marker",
        "marker_cmd",
        "write print-ready markers (SVG or PDF) and a cut mask for retroreflective foil",
    ),
    (
        "simulate",
        "simulate_cmd",
        "render the paper's rail experiment into a recording with ground truth",
    ),
    ("eval", "eval_cmd", "detection probability vs distance (RGB, IR, fused), as in the paper"),
)
_NAMES = {name for name, _, _ in COMMANDS}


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


def command_in(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` names, or None (``--version``, ``--help``, nothing, a typo).

    The first word that is neither an option nor the value of ``--log-level``
    (which argparse also accepts abbreviated, as ``--log debug``).
    """
    words = iter(argv)
    for word in words:
        if word.startswith("-"):
            if "=" not in word and len(word) > 2 and "--log-level".startswith(word):
                next(words, None)
            continue
        return word if word in _NAMES else None
    return None


def build_parser(load: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser.

    Args:
        load: the subcommands to import and give their full arguments; every
            other one is listed by name and help only. None: all of them.
    """
    parser = argparse.ArgumentParser(
        prog="retrocam",
        description="Detect retroreflective ArUco markers in the RGB and IR images of depth cameras.",
    )
    parser.add_argument("--version", action="version", version=f"retrocam {__version__}")
    levels = ["debug", "info", "warning", "error"]
    level_help = "messages on standard error at this level and above (default: info)"
    parser.add_argument("--log-level", default="info", choices=levels, help=level_help)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module, help_line in COMMANDS:
        if load is None or name in load:
            importlib.import_module(f"{__package__}.{module}").add_parser(sub)
        else:
            sub.add_parser(name, help=help_line)
    # Also accepted after the command (`retrocam run --log-level debug`).
    for command in sub.choices.values():
        command.add_argument(
            "--log-level", default=argparse.SUPPRESS, choices=levels, help=level_help
        )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    words = sys.argv[1:] if argv is None else list(argv)
    command = command_in(words)
    parser = build_parser(load=() if command is None else (command,))
    args = parser.parse_args(words)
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
