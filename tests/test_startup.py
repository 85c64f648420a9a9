"""Start-up: what ``retrocam --version``, ``--help`` and ``import retrocam`` load.

A command that only prints must not pay for OpenCV's detector, the compiled
corner kernels (numba), rosbags, matplotlib or Zenoh: about a second on a small
robot computer. Each check runs in a fresh interpreter, since this test
process has imported everything already.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bench.search_cost import moving_sequence, processors
from retrocam import pose_fusion, pose_solutions
from retrocam.backends.replay import ReplayCamera
from retrocam.cli import main as cli
from retrocam.corners import (
    aot,
    cell_kernels,
    edge_kernels,
    fusion_kernels,
    pose_kernels,
    predictor_kernels,
    projection_kernels,
    refine,
    tone_kernels,
    tracker_kernels,
)
from retrocam.search import predict, roi, track
from retrocam.stages import se3_filter
from retrocam.stages.registry import StageConfig, build_stages
from retrocam.stages.tracker import TrackerOptions
from tests.conftest import FAKES, fusing_processor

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


def _threads_after_numpy(env: dict[str, str]) -> int:
    """The OS threads of a new interpreter that imported the command line, then numpy."""
    probe = (
        "import os, retrocam.cli.main, numpy\n"
        "numpy.ones((64, 64)) @ numpy.ones((64, 64))\n"
        "print(len(os.listdir('/proc/self/task')))"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
        env={k: v for k, v in os.environ.items() if k not in cli.BLAS_THREAD_VARIABLES} | env,
    )
    return int(done.stdout.strip())


def _openblas() -> bool:
    blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]  # type: ignore[func-returns-value]
    return "openblas" in str(blas.get("name", "")).lower()


@pytest.mark.skipif(
    len(os.sched_getaffinity(0)) < 2 or not _openblas(),
    reason="OpenBLAS starts a pool only on two or more usable cores, and only OpenBLAS",
)
def test_the_command_line_keeps_numpys_blas_on_one_thread_unless_the_user_says() -> None:
    # OpenBLAS starts a thread per further core when numpy is imported; retrocam's small
    # matrices never use them, and starting them is most of a short command's fixed cost.
    assert _threads_after_numpy({}) == 1
    assert _threads_after_numpy({"OPENBLAS_NUM_THREADS": "2"}) == 2
    assert _threads_after_numpy({"OMP_NUM_THREADS": "2"}) == 2  # OpenBLAS reads it too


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


# -- the corner kernel built ahead of time (retrocam/corners/aot.py) ----------------------------


@pytest.fixture(scope="module")
def built_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory holding the kernel module built for this key and this processor.

    The installation's own when it has one (``python -m retrocam.corners.aot``);
    otherwise one built for these tests (about 25 s).
    """
    if aot.import_from(aot.directory()) is not None:
        return aot.directory()
    if not any(shutil.which(c) for c in ("cc", "gcc", "clang")):
        pytest.skip("no C compiler here: numba.pycc needs one to build the module")
    where = tmp_path_factory.mktemp("aot")
    aot.build(where)
    return where


def _detect_in_the_fakes() -> None:
    """Six pairs of each fake through both detectors and fusion."""
    processor = fusing_processor()
    for name in ("d435.mcap", "kinect2.mcap"):
        with ReplayCamera("aot", source=FAKES / name, speed=0) as cam:
            for _ in range(6):
                processor.process(cam.read())


def _kernel_calls(monkeypatch: pytest.MonkeyPatch) -> list[tuple[tuple[Any, ...], Any]]:
    """``refine_all``'s arguments and results (numba's, JIT) for the fakes' pairs.

    Six pairs of each recording through both detectors: uint8 colour grey and
    D435 IR, uint16 Kinect IR; and the Kinect IR calls once more as float32.
    """
    calls: list[tuple[tuple[Any, ...], Any]] = []

    def numba_kernel(dtype: np.dtype[Any]) -> Callable[..., Any]:
        def call(*args: Any) -> Any:
            out = edge_kernels.refine_all(*args)
            # Copies: a caller may write into what it was given (tracking in place puts a
            # settled marker's corners into the array the first refinement returned).
            calls.append((args, out.copy()))
            return out

        return call

    monkeypatch.setattr(refine, "refine_all_for", numba_kernel)
    _detect_in_the_fakes()
    # float32 (a caller's float image; frames never hold one): the Kinect IR calls again.
    for args, _ in [c for c in calls if c[0][0].dtype == np.uint16]:
        img = args[0].astype(np.float32)
        img.flags.writeable = False
        numba_kernel(img.dtype)(img, args[1], float("inf"), *args[3:])
    return calls


def test_the_built_kernel_gives_numbas_corners_bit_for_bit(
    built_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same source compiled ahead of time: corners equal to the last bit, every image type."""
    module = aot.import_from(built_dir)
    assert module is not None
    calls = _kernel_calls(monkeypatch)
    seen = {np.dtype(args[0].dtype) for args, _ in calls}
    assert seen == set(aot.EXPORTS), seen
    assert sum(len(out) for _, out in calls) >= 40  # markers refined, not empty calls
    for args, out in calls:
        ahead = getattr(module, aot.EXPORTS[np.dtype(args[0].dtype)])(*args)
        assert ahead.shape == out.shape
        assert ahead.tobytes() == out.tobytes()


def test_the_built_pose_kernel_gives_numbas_poses_and_covariances_bit_for_bit(
    built_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The per-detection pose kernel (pose_kernels.py) compiled ahead of time: every output
    array equal to the last bit, on every detection of six pairs of each fake."""
    module = aot.import_from(built_dir)
    assert module is not None
    calls: list[tuple[tuple[Any, ...], int]] = []

    def numba_kernel() -> Callable[..., Any]:
        def call(*args: Any) -> Any:
            flags = pose_kernels.solve_detection(*args)
            calls.append((tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args), flags))
            return flags

        return call

    monkeypatch.setattr(pose_solutions, "pose_kernel", numba_kernel)
    _detect_in_the_fakes()
    assert len(calls) >= 40
    for args, flags in calls:
        outs = [np.full_like(a, np.nan) for a in args[-4:]]
        inputs = [_read_only_copy(a) for a in args[:-6]]
        norm, given = args[-6].copy(), args[-5]  # in and out: undistorted here or given
        assert module.solve_detection(*inputs, norm, given, *outs) == flags
        assert norm.tobytes() == args[-6].tobytes()
        (R, t, reproj, cov), (R_jit, t_jit, reproj_jit, cov_jit) = outs, args[-4:]
        # Only what the flags say was written is compared (the rest is np.empty's).
        for s in range(R.shape[0]):
            if flags & (pose_kernels.POSE_OK << (2 * s)):
                assert R[s].tobytes() == R_jit[s].tobytes()
                assert t[s].tobytes() == t_jit[s].tobytes()
                assert reproj[s].tobytes() == reproj_jit[s].tobytes()
            if flags & (pose_kernels.COV_OK << (2 * s)):
                assert cov[s].tobytes() == cov_jit[s].tobytes()


def test_the_built_projection_kernel_gives_numbas_corners_and_covariances_bit_for_bit(
    built_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The predicted markers' projection (projection_kernels.py) compiled ahead of time:
    every output array equal to the last bit, on the calls the search in regions of
    interest makes over eight rendered pairs of each sensor, under both guides."""
    module = aot.import_from(built_dir)
    assert module is not None
    calls: list[tuple[Any, ...]] = []

    def numba_kernel() -> Callable[..., Any]:
        def call(*args: Any) -> None:
            projection_kernels.project_markers(*args)
            calls.append(tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args))

        return call

    monkeypatch.setattr(roi, "projection_kernel", numba_kernel)
    for sensor in ("d435", "kinect2"):
        pairs = moving_sequence(sensor, frames=8)
        for guide in ("roi none", "roi ir_first"):
            proc = processors(sensor)[guide]
            for pair in pairs:
                proc.process(pair)
    assert len(calls) >= 40
    for args in calls:
        px, cov_px, behind = (np.full_like(a, -1) for a in args[-3:])
        module.project_markers(*[_read_only_copy(a) for a in args[:-3]], px, cov_px, behind)
        assert behind.tobytes() == args[-1].tobytes()
        front = behind == 0
        assert px[front].tobytes() == args[-3][front].tobytes()
        both = np.concatenate([front, front])
        assert cov_px[both].tobytes() == args[-2][both].tobytes()


def test_the_built_fusion_kernels_give_numbas_fusion_bit_for_bit(
    built_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The fusion of a marker's two poses (fusion_kernels.py) compiled ahead of time:
    every output equal to the last bit, on the fusions of eight rendered pairs of each
    sensor."""
    module = aot.import_from(built_dir)
    assert module is not None
    fused: list[tuple[Any, ...]] = []
    distances: list[tuple[Any, ...]] = []

    def numba_kernels() -> tuple[Callable[..., Any], Callable[..., Any]]:
        def fuse(*args: Any) -> bool:
            ok = fusion_kernels.fuse_two(*args)
            fused.append((tuple(a.copy() for a in args), ok))
            return bool(ok)

        def distance(*args: Any) -> float:
            d2 = fusion_kernels.pose_mahalanobis2(*args)
            distances.append((args, d2))
            return float(d2)

        return fuse, distance

    monkeypatch.setattr(pose_fusion, "fusion_kernels", numba_kernels)
    for sensor in ("d435", "kinect2"):
        proc = processors(sensor)["roi none"]
        for pair in moving_sequence(sensor, frames=8):
            proc.process(pair)
    assert len(fused) >= 20
    assert len(distances) >= len(fused)
    for args, ok in fused:
        outs = [np.full_like(a, np.nan) for a in args[-4:]]
        assert module.fuse_two(*[_read_only_copy(a) for a in args[:-4]], *outs) == ok
        for got, want in zip(outs, args[-4:], strict=True):
            assert got.tobytes() == want.tobytes()
    for args, d2 in distances:
        assert np.float64(module.pose_mahalanobis2(*args)).tobytes() == np.float64(d2).tobytes()


Call = tuple[str, tuple[Any, ...], tuple[Any, ...], Any]


def _recorded(kernels: Any, names: tuple[str, ...], calls: list[Call]) -> Callable[[], Any]:
    """A stand-in for an ``aot`` accessor of ``names``: numba's kernels of the module
    ``kernels``, each call recorded in ``calls`` with copies of its arrays before and
    after."""

    def recording(name: str) -> Callable[..., Any]:
        step = getattr(kernels, name)

        def call(*args: Any) -> Any:
            before = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args)
            out = step(*args)
            after = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args)
            calls.append((name, before, after, out))
            return out

        return call

    return lambda: tuple(recording(name) for name in names)


def _replayed_bit_for_bit(built_dir: Path, names: tuple[str, ...], calls: list[Call]) -> None:
    """Every recorded call, of each of ``names``, made again on the module built in
    ``built_dir``, on copies of the arrays numba's was given: the same result, and every
    array written to the last bit."""
    module = aot.import_from(built_dir)
    assert module is not None
    assert {name for name, *_ in calls} == set(names)
    for name, before, after, out in calls:
        args = [_copy_as(a) for a in before]
        assert getattr(module, name)(*args) == out
        for got, want in zip(args, after, strict=True):
            if isinstance(want, np.ndarray):
                assert got.tobytes() == want.tobytes(), name


def test_the_built_tracker_kernels_give_numbas_filter_steps_bit_for_bit(
    built_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The tracker filter's steps (tracker_kernels.py) compiled ahead of time: every array
    they write equal to the last bit, on the tracker's steps over eight rendered pairs of
    each sensor (each call replayed on copies of the arrays numba's step was given)."""
    calls: list[Call] = []
    steps = _recorded(tracker_kernels, aot.TRACKER_EXPORTS, calls)
    monkeypatch.setattr(se3_filter, "tracker_kernels", steps)
    for sensor in ("d435", "kinect2"):
        proc = processors(sensor)["roi none"]
        (tracker,) = build_stages((StageConfig("tracker", TrackerOptions()),), sensor)
        for pair in moving_sequence(sensor, frames=8):
            tracker.process(proc.process(pair))
    assert len(calls) >= 60
    _replayed_bit_for_bit(built_dir, aot.TRACKER_EXPORTS, calls)


def test_the_built_cell_kernel_reads_numbas_cells_bit_for_bit(
    built_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Tracking in place's cell reading (cell_kernels.py) compiled ahead of time: the same
    means to the last bit and the same answer, for every marker tracked over eight
    rendered pairs of each sensor."""
    module = aot.import_from(built_dir)
    assert module is not None
    calls: list[tuple[tuple[Any, ...], Any, Any]] = []

    def numba_kernel() -> Callable[..., Any]:
        def call(gray: Any, quad: Any, modules: int, out: Any) -> Any:
            ok = cell_kernels.cell_means(gray, quad, modules, out)
            calls.append(((gray, quad.copy(), modules), ok, out.copy()))
            return ok

        return call

    monkeypatch.setattr(track, "cell_kernel", numba_kernel)
    for sensor in ("d435", "kinect2"):
        proc = processors(sensor)["roi none"]
        for pair in moving_sequence(sensor, frames=8):
            proc.process(pair)
    assert sum(ok for _, ok, _ in calls) >= 20
    verdicts = 0
    for (gray, quad, modules), ok, want in calls:
        out = np.full((modules, modules), np.nan)
        assert module.cell_means(gray, _read_only_copy(quad), modules, out) == ok
        if ok:
            assert out.tobytes() == want.tobytes()
            # and their check against two patterns: a diagonal, and the means thresholded
            means = _read_only_copy(out)
            for expected in (np.eye(modules, dtype=np.bool_), want > want.mean()):
                bits = _read_only_copy(expected)
                match = module.cells_match(means, bits, 16.0)
                assert match == cell_kernels.cells_match(means, bits, 16.0)
                verdicts += match
    assert verdicts >= 10  # the check was passed, not only failed


def test_the_built_predictor_kernels_give_numbas_predictions_bit_for_bit(
    built_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The search predictor's extrapolation and miss (predictor_kernels.py) compiled
    ahead of time: every array they write equal to the last bit, on the predictions of
    eight rendered pairs of each sensor (each call replayed on copies of numba's)."""
    calls: list[Call] = []
    monkeypatch.setattr(
        predict, "predictor_kernels", _recorded(predictor_kernels, aot.PREDICTOR_EXPORTS, calls)
    )
    for sensor in ("d435", "kinect2"):
        proc = processors(sensor)["roi none"]
        for pair in moving_sequence(sensor, frames=8):
            proc.process(pair)
    assert len(calls) >= 30
    _replayed_bit_for_bit(built_dir, aot.PREDICTOR_EXPORTS, calls)


def test_the_built_clip_check_answers_as_numbas(built_dir: Path) -> None:
    """The check of a detection's corners against the sensor's clip (pose_kernels.py)
    compiled ahead of time, for both image types: numba's answer on 400 random quads
    (clipped and not, at and beyond the border, not finite)."""
    module = aot.import_from(built_dir)
    assert module is not None
    rng = np.random.default_rng(8)
    answers = set()
    for case in range(400):
        dtype = np.dtype((np.uint8, np.uint16)[case % 2])
        top = 0.99 * float(np.iinfo(dtype).max)
        img = rng.integers(0, np.iinfo(dtype).max, (60, 80)).astype(dtype)
        img[img > 0.99 * np.iinfo(dtype).max] = 0
        img[int(rng.integers(0, 60)), int(rng.integers(0, 80))] = np.iinfo(dtype).max
        corners = rng.uniform(-10, 90, (4, 2))
        if case % 50 == 0:
            corners[2, 1] = np.nan
        c, frozen = _read_only_copy(corners), _read_only_copy(img)
        want = pose_kernels.clipped_near(frozen, c, top)
        assert getattr(module, aot.CLIPPED_EXPORTS[dtype])(frozen, c, top) == want
        answers.add(int(want))
    assert answers == {-1, 0, 1}


def test_the_built_luma_kernel_gives_numbas_grey_bit_for_bit(built_dir: Path) -> None:
    """The D435's YUYV colour as grey (tone_kernels.studio_luma) compiled ahead of time:
    the same grey as numba's, on a random frame through the backend's table and a random
    table."""
    from retrocam.backends.realsense import camera as realsense_camera  # pyrealsense2's

    module = aot.import_from(built_dir)
    assert module is not None
    rng = np.random.default_rng(4)
    yuyv = _read_only_copy(rng.integers(0, 256, (480, 640, 2), dtype=np.uint8))
    for table in (
        realsense_camera._STUDIO_TABLE,
        _read_only_copy(rng.integers(0, 256, 256, dtype=np.uint8)),
    ):
        want = np.empty((480, 640), np.uint8)
        tone_kernels.studio_luma(yuyv, table, want)
        got = np.full((480, 640), 7, np.uint8)
        module.studio_luma(yuyv, table, got)
        assert got.tobytes() == want.tobytes()
        assert np.array_equal(want, table[yuyv[:, :, 0]])


def _copy_as(a: Any) -> Any:
    """A copy of an array, read-only if ``a`` is (scalars as they are)."""
    if not isinstance(a, np.ndarray) or not a.flags.writeable:
        return _read_only_copy(a)
    return a.copy()


def _read_only_copy(a: Any) -> Any:
    if not isinstance(a, np.ndarray):
        return a
    out = a.copy()
    out.flags.writeable = False
    return out


def test_a_replay_reads_no_yaml_and_does_not_import_pyyaml() -> None:
    """PyYAML (29 ms of a start) is imported where a configuration or a calibration file
    is read, or a recording written; a replay of a recording does none of them."""
    code = (
        "import contextlib, io\n"
        "from retrocam.cli.main import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    assert main(['replay', {str(FAKES / 'd435.mcap')!r}]) == 0\n"
        "assert 'yaml' not in sys.modules, 'PyYAML imported'\n"
        "from retrocam.config import default_config\n"
        "default_config()\n"
        "assert 'yaml' in sys.modules"
    )
    assert "cv2" in _loaded_after(code)


def test_a_replay_with_the_built_kernel_never_imports_numba(built_dir: Path) -> None:
    code = (
        "import contextlib, io, os\n"
        "from pathlib import Path\n"
        "os.environ.pop('RETROCAM_AOT', None)\n"
        "import retrocam.corners.aot as aot\n"
        f"aot.directory = lambda: Path({str(built_dir)!r})\n"
        "from retrocam.cli.main import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    assert main(['replay', {str(FAKES / 'd435.mcap')!r}]) == 0\n"
        "assert aot.load() is not None"
    )
    loaded = _loaded_after(code)
    assert "numba" not in loaded and "cv2" in loaded


def test_the_key_follows_the_kernel_source(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """An edited kernel does not load a module built from the old source."""
    for name in aot.SOURCES:
        (tmp_path / name).write_bytes((aot.HERE / name).read_bytes())
    monkeypatch.setattr(aot, "HERE", tmp_path)
    before = aot.key()
    with (tmp_path / "edge_kernels.py").open("a") as f:
        f.write("\n# edited\n")
    assert aot.key() != before
    assert aot.import_from(aot.directory()) is None


def test_without_a_built_module_numba_compiles_the_kernel(built_dir: Path) -> None:
    code = (
        "import os\n"
        "os.environ['RETROCAM_AOT'] = '0'\n"
        "import numpy as np\nfrom retrocam.corners import aot, edge_kernels\n"
        "from retrocam.corners.warm_up import warm_up\n"
        "warm_up()\n"
        "assert aot.load() is None and aot.refine_all_for(np.uint8) is edge_kernels.refine_all"
    )
    assert "numba" in _loaded_after(code)


def test_a_build_beside_the_package_is_found_by_a_user_who_cannot_write_there(
    built_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The owner builds beside the code; the service user's own cache directory is elsewhere."""
    package = tmp_path / "corners"
    (package / "__pycache__").mkdir(parents=True)
    for name in aot.SOURCES:
        (package / name).write_bytes((aot.HERE / name).read_bytes())
    built = next(built_dir.glob(f"{aot.module_name()}*.so"))
    shutil.copy(built, package / "__pycache__" / built.name)
    monkeypatch.setattr(aot, "HERE", package)
    monkeypatch.setattr(aot, "directory", lambda: tmp_path / "service-cache")
    monkeypatch.setattr(aot, "_loaded", aot._UNTRIED)
    monkeypatch.delenv("RETROCAM_AOT", raising=False)
    module = aot.load()
    assert module is not None
    assert Path(module.__file__).parent == package / "__pycache__"
