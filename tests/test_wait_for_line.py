"""The test helper that waits for a daemon's line, which must not wait for ever."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from tests.conftest import wait_for_line


def _python(code: str) -> subprocess.Popen[str]:
    """A Python process running ``code``, its stderr piped."""
    return subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True)


def test_a_process_gone_quiet_is_killed_at_the_timeout() -> None:
    # It prints one line and sleeps: the wait ends at 1 s (5 s allowed on a loaded
    # machine), not when the process would have exited a minute later.
    p = _python("import sys,time; print('hello', file=sys.stderr, flush=True); time.sleep(60)")
    t0 = time.monotonic()
    with pytest.raises(AssertionError, match="killed after 1 s: hello"):
        wait_for_line(p, "never", timeout=1.0)
    assert time.monotonic() - t0 < 5
    p.wait(5)


def test_the_lines_up_to_the_one_wanted_are_returned() -> None:
    p = _python("import sys; print('a', file=sys.stderr); print('b here', file=sys.stderr)")
    assert wait_for_line(p, "here") == ["a\n", "b here\n"]
    p.wait(5)


def test_a_process_that_exits_without_the_line_fails_the_test() -> None:
    p = _python("pass")
    with pytest.raises(AssertionError, match="ended"):
        wait_for_line(p, "x")
