"""The stage chain: per camera, in order, in configuration order, faults contained."""

from __future__ import annotations

import threading

import pytest

from retrocam.config import parse_config
from retrocam.daemon import Daemon
from retrocam.errors import ConfigError
from retrocam.outputs import Output
from retrocam.plugins import Kind
from retrocam.result import PairResult
from retrocam.stages import registry
from tests.conftest import FAKES, REPO
from tests.stage_example import CountingOptions


class Collect(Output):
    name = "collect"

    def __init__(self) -> None:
        self.results: list[PairResult] = []
        self.lock = threading.Lock()

    def write(self, result: PairResult) -> None:
        with self.lock:
            self.results.append(result)


@pytest.fixture(autouse=True)
def counting(monkeypatch: pytest.MonkeyPatch) -> None:
    # The one registration line a new stage needs.
    monkeypatch.setitem(
        registry.STAGE_KINDS, "counting", Kind(CountingOptions, "tests.stage_example:CountingStage")
    )


def run(stages: list[object], workers: int = 3) -> tuple[Daemon, Collect]:
    cfg = parse_config(
        {
            "cameras": {
                "a": {"backend": "replay", "source": str(FAKES / "d435.mcap"), "speed": 0},
                "b": {"backend": "replay", "source": str(FAKES / "kinect2.mcap"), "speed": 0},
            },
            "markers": {"sizes_m": {23: 0.10}},
            "pipeline": {"workers": workers},
            "stages": stages,
        },
        "test",
        REPO,
    )
    out = Collect()
    d = Daemon(cfg, outputs=[out])
    assert d.run() == 0
    return d, out


def test_each_camera_has_its_own_stage_state_and_sees_its_results_in_order() -> None:
    d, out = run(["counting"])
    for cam, n in (("a", 16), ("b", 10)):
        got = [r for r in out.results if r.pair.camera_name == cam]
        assert [r.pair.seq for r in got] == list(range(n))
        # The stage's additions reach the outputs: a count of this camera's results only.
        assert [r.annotations["counting"]["n"] for r in got] == list(range(1, n + 1))
        assert {r.annotations["counting"]["camera"] for r in got} == {cam}
        assert d.pipeline is not None
        assert d.pipeline.stage_counters(cam) == {"counting": {"seen": n, "out_of_order": 0}}


def test_stages_run_in_the_order_written() -> None:
    # filter first: the counter never sees the dropped marker; the other way round it would.
    _, out = run([{"filter": {"ids": [7]}}, "counting"])
    assert out.results and all([m.id for m in r.markers] == [7] for r in out.results)
    d, _ = run(["counting", {"filter": {"ids": [23]}}])
    assert d.pipeline is not None
    assert d.pipeline.stage_counters("a")["filter"] == {"kept": 16, "dropped": 16}


def test_a_failing_stage_is_counted_and_the_result_still_goes_out() -> None:
    d, out = run([{"counting": {"fail_on_seq": 3}}])
    a = [r for r in out.results if r.pair.camera_name == "a"]
    assert [r.pair.seq for r in a] == list(range(16))
    assert "counting" not in a[3].annotations  # passed on unchanged
    assert d.pipeline is not None
    assert d.pipeline.stage_counters("a")["counting"]["errors"] == 1
    assert d.camera_status("a")["stages"]["counting"]["errors"] == 1


def test_stage_options_are_checked_with_their_key_path() -> None:
    with pytest.raises(ConfigError, match=r"stages\[1\].filter.max_distance_m: must be greater"):
        run(["counting", {"filter": {"max_distance_m": -1}}])
