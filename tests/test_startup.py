"""Start-up: what ``retrocam --version``, ``--help`` and ``import retrocam`` load.

A command that only prints must not pay for OpenCV's detector, the compiled
corner kernels (numba), rosbags, matplotlib or Zenoh: about a second on a small
robot computer. Each check runs in a fresh interpreter, since this test
process has imported everything already.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from retrocam.cli import main as cli

HEAVY = ("cv2", "numpy", "numba", "rosbags", "matplotlib", "zenoh", "retrocam.detect")


def _loaded_after(code: str) -> list[str]:
    """The HEAVY modules in ``sys.modules`` after running ``code`` in a new interpreter."""
    probe = (
        "import sys\n"
        f"{code}\n"
        f"print(__import__('json').dumps([m for m in {HEAVY!r} if m in sys.modules]))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True
    )
    return list(json.loads(done.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("argv", [["--version"], ["--help"]])
def test_printing_the_version_or_the_help_imports_nothing_heavy(argv: list[str]) -> None:
    code = (
        "from retrocam.cli.main import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit:\n"
        "    pass"
    )
    assert _loaded_after(code) == []


def test_import_retrocam_is_light_and_its_values_still_load() -> None:
    assert _loaded_after("import retrocam") == []
    # The lazy values arrive on first use, and then OpenCV is loaded.
    loaded = _loaded_after("from retrocam import CameraModel, FramePair, Transform")
    assert "cv2" in loaded and "numpy" in loaded


def test_a_command_imports_only_its_own_module() -> None:
    code = (
        "from retrocam.cli.main import build_parser, command_in\n"
        "build_parser(load=[command_in(['--log-level', 'debug', 'udev', 'show'])])"
    )
    loaded = _loaded_after(code)
    assert "numba" not in loaded and "matplotlib" not in loaded and "rosbags" not in loaded


@pytest.mark.parametrize(
    ("argv", "command"),
    [
        (["replay", "x.mcap"], "replay"),
        (["--log-level", "debug", "run"], "run"),
        (["--log", "debug", "run"], "run"),
        (["--log-level=debug", "eval", "--grid"], "eval"),
        (["--version"], None),
        (["nosuch"], None),
        ([], None),
    ],
)
def test_the_command_is_found_on_the_command_line(argv: list[str], command: str | None) -> None:
    assert cli.command_in(argv) == command


def test_the_listed_help_matches_each_command_module() -> None:
    """The one-line help main.py lists without importing equals what each module says."""

    def helps(parser: object) -> dict[str, str]:
        sub = next(a for a in parser._actions if a.dest == "command")  # type: ignore[attr-defined]
        return {a.dest: a.help for a in sub._choices_actions}

    full = helps(cli.build_parser())
    listed = helps(cli.build_parser(load=()))
    assert list(listed) == list(full)
    assert listed == full


def test_a_command_still_parses_its_own_arguments() -> None:
    args = cli.build_parser(load=["replay"]).parse_args(["replay", "bag.mcap", "--json"])
    assert args.command == "replay" and args.path == "bag.mcap" and args.json
