"""The live view in a running daemon: a stalled and a hostile client cost the other outputs nothing."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from tests.conftest import FAKES, REPO

from .client import FoxgloveClient
from .raw import StalledClient

# The D435 fake replayed as a live camera at a pace a loaded two-core machine keeps
# (15 fps recorded, a quarter speed): the jsonl rate is then the pace, unless the
# viewers slow the pipeline, which is what the test looks for.
CONFIG = """\
cameras:
  front: {{backend: replay, source: {source}, loop: true, speed: 0.25, queue: drop_oldest}}
markers: {{sizes_m: {{23: 0.10}}}}
outputs:
  - jsonl: {out}
  - foxglove: {{port: 0, image_rate_hz: 30}}
daemon: {{status_period_s: 0.2}}
"""


def _lines(path: Path) -> list[dict[str, object]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _rate(path: Path, seconds: float) -> float:
    n0 = len(_lines(path))
    time.sleep(seconds)
    return (len(_lines(path)) - n0) / seconds


def test_a_stalled_and_a_hostile_viewer_leave_the_jsonl_rate_and_the_daemon_healthy(
    tmp_path: Path,
) -> None:
    out = tmp_path / "poses.jsonl"
    cfg = tmp_path / "view.yaml"
    cfg.write_text(CONFIG.format(out=out, source=FAKES / "d435.mcap"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    stderr: list[str] = []
    port: list[int] = []

    def read_stderr() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            stderr.append(line)
            if m := re.search(r"foxglove: listening on ws://127\.0\.0\.1:(\d+)", line):
                port.append(int(m.group(1)))

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (port and len(_lines(out)) >= 4):
            time.sleep(0.05)
        assert port, "".join(stderr)
        before = _rate(out, 3.0)

        # A viewer subscribed to everything that never reads, one that floods the server
        # with bad and churning requests, and one that behaves.
        with FoxgloveClient(f"ws://127.0.0.1:{port[0]}") as good:
            good.wait_for_topics({"/front/color/image/compressed", "/retrocam/status"})
            ids = [c.id for c in good.channels.values()]
            stalled = StalledClient(port[0], ids)
            hostile = StalledClient(port[0], [])
            try:
                for i in range(300):
                    hostile.send_text("{not json")
                    hostile.send_text(
                        json.dumps(
                            {"op": "subscribe", "subscriptions": [{"id": i, "channelId": ids[0]}]}
                        )
                    )
                    hostile.send_text(json.dumps({"op": "unsubscribe", "subscriptionIds": [i]}))
            except (ConnectionResetError, BrokenPipeError):
                # The server may drop a client that floods it with bad requests (seen once in
                # a loaded full run): allowed, as long as the daemon and the others go on.
                pass
            good.subscribe("/front/color/image/compressed", "/retrocam/status", "/tf")
            during = _rate(out, 3.0)
            good.recv_until({"/front/color/image/compressed": 5, "/retrocam/status": 3})
            status = good.messages("/retrocam/status")[-1].message
            stalled.close()
            hostile.close()

        # Detection and the jsonl output kept their rate (the machine is shared, so
        # within 30 %), and the daemon reports its camera streaming.
        assert before > 2.0  # the pace is 3.75 pairs/s
        assert during >= 0.7 * before, (before, during)
        assert status["cameras"]["front"]["state"] == "streaming"
        seqs = [int(str(o["seq"])) for o in _lines(out)]
        assert seqs == sorted(seqs)

        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    finally:
        proc.kill()
        reader.join(timeout=5)
    assert proc.returncode == 0, "".join(stderr)
    text = "".join(stderr)
    assert "Traceback" not in text
