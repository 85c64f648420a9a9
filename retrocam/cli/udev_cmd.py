"""``retrocam udev``: install (or print) the udev rules for the cameras."""

from __future__ import annotations

import argparse
from pathlib import Path

from .. import udev


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("udev", help="install or print the cameras' udev rules")
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = actions.add_parser("show", help="print the rules")
    show.add_argument("--group", default="plugdev")
    show.set_defaults(func=run_show)
    inst = actions.add_parser(
        "install", help=f"write {udev.RULES_DIR / udev.RULES_NAME} and reload udev (needs root)"
    )
    inst.add_argument(
        "--group", default="plugdev", help="group that may use the cameras (default plugdev)"
    )
    inst.add_argument("--dry-run", action="store_true", help="print what would be done")
    inst.add_argument("--rules-dir", type=Path, default=udev.RULES_DIR, help=argparse.SUPPRESS)
    inst.set_defaults(func=run_install)


def run_show(args: argparse.Namespace) -> int:
    print(udev.rules(args.group), end="")
    return 0


def run_install(args: argparse.Namespace) -> int:
    text = udev.rules(args.group)
    plan = udev.plan(args.rules_dir)
    if args.dry_run:
        print(f"would write {plan.target} ({len(text.splitlines())} lines, group {args.group})")
        for cmd in plan.commands:
            print("would run:", " ".join(cmd))
        if plan.needs_root:
            print(f"needs root: {plan.sudo_command(args.group)}")
        return 0
    done = udev.install(args.group, args.rules_dir)
    print(f"wrote {done.target}; reloaded udev. Unplug and replug the cameras.")
    print(
        f"Users need to be in {args.group}: sudo usermod -aG {args.group} $USER (then log in again)"
    )
    return 0
