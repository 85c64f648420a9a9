"""The pipeline: parallel detection equals sequential, order is kept, faults are contained."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest

from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frames import FramePair
from retrocam.outputs import Output
from retrocam.pipeline import PairProcessor, Pipeline, PipelineConfig
from retrocam.result import PairResult
from tests.conftest import assert_fused_close_to_truth

MARKERS = MarkersConfig(sizes_m={23: 0.10})


def detectors() -> tuple[MarkerDetector, MarkerDetector]:
    d = load_dictionary("DICT_4X4_50")
    return MarkerDetector(d, MARKERS, stream="color"), MarkerDetector(d, MARKERS, stream="ir")


class Collect(Output):
    name = "collect"

    def __init__(self, delay_s: float = 0.0) -> None:
        self.results: list[PairResult] = []
        self.delay_s = delay_s
        self.flushed = 0

    def write(self, result: PairResult) -> None:
        if self.delay_s:
            time.sleep(self.delay_s)
        self.results.append(result)

    def flush(self) -> None:
        self.flushed += 1

    def close(self) -> None:
        pass


def signature(result: PairResult) -> list[tuple[int, tuple[str, ...], list[float]]]:
    return [(m.id, m.sources, np.round(m.T_color_marker.t, 9).tolist()) for m in result.markers]


def test_parallel_processing_gives_the_sequential_result(d435_pairs: list[FramePair]) -> None:
    rgb, ir = detectors()
    sequential = PairProcessor(rgb, ir)
    with ThreadPoolExecutor(2) as pool:
        parallel = PairProcessor(rgb, ir, pool=pool)
        for pair in d435_pairs:
            a, b = sequential.process(pair), parallel.process(pair)
            assert signature(a) == signature(b)
            assert a.times.detect_color_ms > 0
            assert a.times.detect_ir_ms > 0


def test_every_pair_fuses_both_markers_close_to_the_truth(d435_pairs: list[FramePair]) -> None:
    # Colour tolerance 1% of distance (see test_detect.py for why); fused poses stay
    # within it because colour carries most of the weight.
    rgb, ir = detectors()
    proc = PairProcessor(rgb, ir)
    for pair in d435_pairs:
        assert_fused_close_to_truth(proc.process(pair), pair.truth, 0.01, 1.5)


def run_pipeline(
    pairs: list[FramePair], outputs: list[Collect], workers: int, cameras: tuple[str, ...] = ("a",)
) -> Pipeline:
    rgb, ir = detectors()
    pipe = Pipeline(rgb, ir, outputs, config=PipelineConfig(workers=workers, queue_size=2))
    for cam in cameras:
        pipe.add_camera(cam, "block")
    pipe.start()

    def feed(cam: str) -> None:
        for i, pair in enumerate(pairs):
            assert pipe.submit(cam, replace(pair, camera_name=cam, seq=i))
        pipe.close_camera(cam)

    feeders = [threading.Thread(target=feed, args=(c,)) for c in cameras]
    for f in feeders:
        f.start()
    for f in feeders:
        f.join(30)
    assert pipe.join(30)
    pipe.shutdown()
    return pipe


@pytest.mark.parametrize("workers", [1, 3])
def test_results_come_out_in_order_per_camera(d435_pairs: list[FramePair], workers: int) -> None:
    out = Collect()
    pipe = run_pipeline(d435_pairs * 2, [out], workers, cameras=("a", "b"))
    for cam in ("a", "b"):
        seqs = [r.pair.seq for r in out.results if r.pair.camera_name == cam]
        assert seqs == list(range(len(d435_pairs) * 2))
        assert pipe.counters(cam).processed == len(seqs)
        assert pipe.queue_stats(cam).dropped == 0
    assert pipe.finished()
    assert out.flushed >= 1


def _run_camera(pipe: Pipeline, camera: str, pairs: list[FramePair]) -> None:
    """Start ``pipe``, feed ``pairs`` to ``camera`` numbered 0, 1, ..., let them all through
    and shut it down."""
    pipe.start()
    for i, pair in enumerate(pairs):
        pipe.submit(camera, replace(pair, seq=i, color=replace(pair.color, seq=i)))
    pipe.close_camera(camera)
    assert pipe.join(30)
    pipe.shutdown()


def test_a_pair_that_breaks_detection_is_counted_and_skipped(
    d435_pairs: list[FramePair], monkeypatch: pytest.MonkeyPatch
) -> None:
    out = Collect()
    rgb, ir = detectors()
    original = rgb.prepare
    bad_seq = 2
    # ``prepare`` is the first step of every search (whole image or regions): the bad
    # pair is known by its colour image, which the pipeline hands on as it is.
    bad_image = d435_pairs[bad_seq].color.image

    def flaky(image, emitter_on=None):  # type: ignore[no-untyped-def]
        if image is bad_image:
            raise RuntimeError("simulated detector bug")
        return original(image, emitter_on)

    monkeypatch.setattr(rgb, "prepare", flaky)
    pipe = Pipeline(rgb, ir, [out], config=PipelineConfig(workers=2))
    pipe.add_camera("a", "block")
    _run_camera(pipe, "a", d435_pairs)
    assert [r.pair.seq for r in out.results] == [i for i in range(len(d435_pairs)) if i != bad_seq]
    assert pipe.counters("a").failed == 1


def test_ir_gate_skips_ir_detection(d435_pairs: list[FramePair]) -> None:
    out = Collect()
    rgb, ir = detectors()
    pipe = Pipeline(rgb, ir, [out], ir_gate=lambda pair: pair.seq % 2 == 0)
    pipe.add_camera("a", "block")
    pipe.start()
    for i, pair in enumerate(d435_pairs):
        pipe.submit("a", replace(pair, seq=i))
    pipe.close_camera("a")
    assert pipe.join(30)
    pipe.shutdown()
    for r in out.results:
        assert r.ir_skipped == (r.pair.seq % 2 == 1)
        assert all(("ir" in m.sources) != r.ir_skipped for m in r.markers)


def test_a_failing_output_neither_stalls_nor_starves_the_others(
    d435_pairs: list[FramePair],
) -> None:
    class Broken(Collect):
        name = "broken"

        def write(self, result: PairResult) -> None:
            if result.pair.seq % 2:
                raise OSError("No space left on device")
            super().write(result)

    good, broken = Collect(), Broken()
    pipe = run_pipeline(d435_pairs, [broken, good], workers=2)
    assert [r.pair.seq for r in good.results] == list(range(len(d435_pairs)))
    assert [r.pair.seq for r in broken.results] == list(range(0, len(d435_pairs), 2))
    assert pipe.output_errors == {"broken": len(d435_pairs) // 2}


@pytest.mark.parametrize(
    ("policy", "recording", "mode", "at_most"),
    [
        ("block", None, "roi", 1),  # a block lane, taken for a recording
        ("block", True, "roi", 1),
        ("block", False, "roi", 2),  # a live camera configured with queue: block
        ("drop_oldest", None, "roi", 2),
        ("block", True, "full", 2),
    ],
)
def test_a_recording_searched_around_its_markers_is_detected_one_pair_at_a_time(
    d435_pairs: list[FramePair],
    monkeypatch: pytest.MonkeyPatch,
    policy: str,
    recording: bool | None,
    mode: str,
    at_most: int,
) -> None:
    """Under ``mode: roi`` a pair is searched around the markers of the pairs before it. A
    recording is therefore detected in order, one pair at a time, so that its replay gives
    the same results every time; live cameras (whatever their queue policy) and the full
    search keep both workers on one camera. With a slowed detector, two workers would
    overlap every pair."""
    from retrocam.search.options import SearchConfig

    out = Collect()
    rgb, ir = detectors()
    pipe = Pipeline(
        rgb,
        ir,
        [out],
        config=PipelineConfig(workers=2),
        search=SearchConfig(mode=mode),  # type: ignore[arg-type]
    )
    busy, most = [0], [0]
    lock = threading.Lock()
    original = pipe.processor.process

    def slow(*args, **kwargs):  # type: ignore[no-untyped-def]
        with lock:
            busy[0] += 1
            most[0] = max(most[0], busy[0])
        try:
            time.sleep(0.02)
            return original(*args, **kwargs)
        finally:
            with lock:
                busy[0] -= 1

    monkeypatch.setattr(pipe.processor, "process", slow)
    pipe.add_camera("a", policy, queue_size=64, recording=recording)  # type: ignore[arg-type]
    _run_camera(pipe, "a", d435_pairs)
    assert [r.pair.seq for r in out.results] == list(range(len(d435_pairs)))
    assert most[0] == at_most


def test_opencvs_thread_count_is_given_back_at_shutdown(d435_pairs: list[FramePair]) -> None:
    """``opencv_threads: 1`` (the default) is process-wide in OpenCV: a program that runs a
    pipeline has its own setting back once the pipeline is shut down."""
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        out = Collect()
        rgb, ir = detectors()
        pipe = Pipeline(rgb, ir, [out])
        pipe.add_camera("a", "block")
        pipe.start()
        assert cv2.getNumThreads() == 1
        pipe.submit("a", d435_pairs[0])
        pipe.close_camera("a")
        assert pipe.join(30)
        pipe.shutdown()
        assert cv2.getNumThreads() == 2
        assert len(out.results) == 1
    finally:
        cv2.setNumThreads(before)


@pytest.mark.parametrize("first_to_stop", ["a", "b"])
def test_two_pipelines_side_by_side_share_opencvs_thread_count(first_to_stop: str) -> None:
    """While pipelines run, the one started last has its setting; one that stops leaves the
    other's in force; the last to stop gives the program its own count back."""
    import cv2

    from retrocam.pipeline import opencv_threads

    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    a, b = object(), object()
    try:
        opencv_threads.claim(a, 1)
        assert cv2.getNumThreads() == 1
        opencv_threads.claim(b, 3)
        assert cv2.getNumThreads() == 3
        opencv_threads.release(a if first_to_stop == "a" else b)
        assert cv2.getNumThreads() == (3 if first_to_stop == "a" else 1)
        opencv_threads.release(b if first_to_stop == "a" else a)
        assert cv2.getNumThreads() == 2
        opencv_threads.release(a)  # twice: nothing more
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)
