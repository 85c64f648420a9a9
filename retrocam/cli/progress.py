"""A progress bar on standard error (a line per 10% when standard error is not a terminal)."""

from __future__ import annotations

import sys
import time


class Progress:
    """``Progress(total, "simulating")(done, label)`` redraws the bar."""

    def __init__(self, total: int, what: str, width: int = 30) -> None:
        self.total = max(total, 1)
        self.what = what
        self.width = width
        self.tty = sys.stderr.isatty()
        self._t0 = time.monotonic()
        self._last_decile = -1

    def __call__(self, done: int, total: int | None = None, label: str = "") -> None:
        total = max(total or self.total, 1)
        frac = min(done / total, 1.0)
        elapsed = time.monotonic() - self._t0
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        text = f"{self.what} {done}/{total} {label}".rstrip()
        if self.tty:
            filled = int(frac * self.width)
            bar = "#" * filled + "-" * (self.width - filled)
            sys.stderr.write(f"\r[{bar}] {100 * frac:5.1f}% {text} (eta {eta:.0f} s)\x1b[K")
            if done >= total:
                sys.stderr.write("\n")
            sys.stderr.flush()
            return
        decile = int(frac * 10)
        if decile != self._last_decile:
            self._last_decile = decile
            print(f"{100 * frac:3.0f}% {text} ({elapsed:.0f} s)", file=sys.stderr, flush=True)
