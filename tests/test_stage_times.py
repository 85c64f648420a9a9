"""Stage times: filled, non-negative, and nested as their definitions say (result.py)."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from retrocam.config import parse_config
from retrocam.daemon import Daemon
from retrocam.outputs import Output
from retrocam.result import PairResult, StageTimes

FAKES = Path(__file__).resolve().parent.parent / "fakes"
#: Timers around nested steps are read at slightly different moments, and a step
#: timed by its own part may include a little bookkeeping outside the enclosing
#: timer; 1 ms is far above that and far below a detection (several ms).
SLACK_MS = 1.0


class Collect(Output):
    name = "collect"

    def __init__(self) -> None:
        self.results: list[PairResult] = []

    def write(self, result: PairResult) -> None:
        self.results.append(result)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def _results(source: str) -> list[PairResult]:
    cfg = parse_config(
        {"cameras": {"d435": {"backend": "replay", "source": source, "speed": 0}}},
        "test",
        FAKES.parent,
    )
    out = Collect()
    Daemon(cfg, outputs=[out]).run()
    return out.results


def test_every_pair_through_the_daemon_has_its_times_filled_and_nested() -> None:
    results = _results(str(FAKES / "d435.mcap"))
    assert len(results) == 16
    for r in results:
        t = r.times
        values = {f.name: getattr(t, f.name) for f in fields(StageTimes)}
        assert all(v >= 0.0 for v in values.values()), values
        # Filled for every pair: both detections, fusion, the whole, the decode of
        # two JPEGs on the camera thread and the default tracker stage.
        for name in ("detect_color_ms", "detect_ir_ms", "fuse_ms", "process_ms"):
            assert values[name] > 0.0, name
        assert t.decode_ms > 0.0
        assert t.stages_ms > 0.0
        # The whole contains each part. Colour and IR may overlap, so it need not
        # contain their sum; nor is it bounded by that sum, since colour's task may
        # wait in the shared detection pool behind another worker's before it starts.
        assert t.process_ms + SLACK_MS >= max(t.detect_color_ms, t.detect_ir_ms) + t.fuse_ms
        inside = t.tone_map_ms + t.discovery_ms + t.roi_detect_ms + t.refine_ms + t.pnp_ms
        assert inside <= t.detect_color_ms + t.detect_ir_ms + SLACK_MS


def test_the_steps_benchmarks_tabulate_are_fields() -> None:
    names = {f.name for f in fields(StageTimes)}
    assert set(StageTimes.STEPS) <= names
