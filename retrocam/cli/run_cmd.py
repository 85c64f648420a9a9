"""``retrocam run``: the daemon in the foreground."""

from __future__ import annotations

import argparse
import signal
from types import FrameType

from ..config import default_config, load_config
from ..daemon import Daemon


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run the daemon (default: fake cameras replaying fakes/)",
        description="Run the acquisition daemon in the foreground until its sources end or SIGINT/SIGTERM. "
        "Without -c it runs the embedded default: two fake cameras replaying fakes/.",
    )
    p.add_argument("-c", "--config", help="configuration file (YAML)")
    p.set_defaults(func=run)


def run_daemon(daemon: Daemon) -> int:
    """Run ``daemon`` with SIGINT and SIGTERM asking it to stop."""

    def stop(signum: int, frame: FrameType | None) -> None:
        daemon.request_stop()

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return daemon.run()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config) if args.config else default_config()
    return run_daemon(Daemon(config))
