"""Configuration files: the schema, its errors, the embedded default, the examples."""

from __future__ import annotations

from pathlib import Path

import pytest

from retrocam.backends.replay import ReplayOptions
from retrocam.config import DEFAULT_CONFIG, default_config, load_config, parse_config
from retrocam.errors import ConfigError
from tests.conftest import FAKES, REPO


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "robot.yaml"
    path.write_text(text)
    return path


def test_embedded_default_replays_the_fakes() -> None:
    cfg = default_config()
    assert set(cfg.cameras) == {"d435", "kinect2"}
    for cam in cfg.cameras.values():
        assert isinstance(cam.options, ReplayOptions)
        assert cam.options.source.parent.resolve() == FAKES.resolve()
        assert cam.options.source.is_file()
    assert cfg.markers.size_for(23) == 0.10
    assert [o.kind for o in cfg.outputs] == ["stdout"]


@pytest.mark.parametrize(
    "example", sorted((REPO / "examples").glob("*.yaml")), ids=lambda p: p.name
)
def test_examples_are_valid(example: Path) -> None:
    cfg = load_config(example)
    assert cfg.cameras


def test_relative_paths_resolve_against_the_file(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    path = tmp_path / "sub" / "c.yaml"
    path.write_text("cameras: {a: {backend: replay, source: ../rec.mcap}}\n")
    assert load_config(path).cameras["a"].options.source == tmp_path / "sub" / ".." / "rec.mcap"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "cameras: {front: {backend: replay, source: x.mcap, speed: fast}}",
            "cameras.front.speed: expected a number, got 'fast'",
        ),
        (
            "cameras: {front: {backend: synthetic, fps: 30, colour: 1}}",
            "cameras.front.colour: unknown key",
        ),
        (
            "cameras: {front: {backend: realsens}}",
            "cameras.front.backend: unknown camera backend 'realsens'",
        ),
        ("cameras: {front: {source: x}}", "cameras.front.backend: missing"),
        (
            "cameras: {front-left: {backend: synthetic}}",
            "cameras.front-left: a camera name has letters",
        ),
        ("cameras: {}", "cameras: at least one camera is required"),
        ("cameras: {a: {backend: synthetic}}\nmarker: {}", "marker: unknown key"),
        (
            "cameras: {a: {backend: synthetic}}\nmarkers: {size_m: -1}",
            "markers.size_m: must be greater than 0",
        ),
        (
            "cameras: {a: {backend: synthetic}}\nmarkers: {sizes_m: {7: 0}}",
            "sizes_m.7: must be greater than 0",
        ),
        (  # millimetres where metres are meant: it would validate and put poses 1000x away
            "cameras: {a: {backend: synthetic}}\nmarkers: {size_m: 150}",
            "markers.size_m: must be at most 5: sides are in metres",
        ),
        (
            "cameras: {a: {backend: synthetic}}\nmarkers: {sizes_m: {7: 100}}",
            "sizes_m.7: must be at most 5: sides are in metres",
        ),
        (
            "cameras: {a: {backend: synthetic}}\nfusion: {weights: median}",
            "fusion.weights: expected one of",
        ),
        (
            "cameras: {a: {backend: synthetic}}\ndetection: {ir: {tone_map: {method: log}}}",
            "detection.ir.tone_map.method: expected one of",
        ),
        (
            "cameras: {a: {backend: synthetic}}\npipeline: {workers: 0}",
            "pipeline.workers: must be between 1 and 64",
        ),
        ("cameras: {a: {backend: synthetic, queue: lossy}}", "cameras.a.queue: expected one of"),
        (
            "cameras: {a: {backend: synthetic}}\noutputs: [zenohh]",
            r"outputs\[0\]: unknown output 'zenohh'",
        ),
        (
            "cameras: {a: {backend: synthetic}}\noutputs: [{jsonl: {path: x, queue: {policy: lossy}}}]",
            r"outputs\[0\].jsonl.queue.policy: expected one of",
        ),
        (
            "cameras: {a: {backend: synthetic}}\nstages: [tracker9]",
            r"stages\[0\]: unknown stage 'tracker9'",
        ),
        ("cameras: [a, b]", "cameras: at least one camera"),
        (
            "cameras:\n  a: {backend: synthetic}\n  a: {backend: replay}\n",
            "key 'a' at line 3 repeats the one at line 2",
        ),
        (
            "cameras: {a: {backend: synthetic}}\noutputs: [{jsonl: x.jsonl}, {jsonl: ./x.jsonl}]",
            r"outputs\[1\].jsonl: the file .*x.jsonl is also written by outputs\[0\]",
        ),
        (
            "cameras: {a: {backend: synthetic}}\noutputs: [stdout, stdout]",
            r"outputs\[1\].stdout: standard output \(stdout\) is also written",
        ),
        (
            "cameras: {a: {backend: synthetic}}\n"
            "outputs: [{zenoh: {listen: [tcp/127.0.0.1:7447]}}, {zenoh: {listen: [tcp/127.0.0.1:7447]}}]",
            r"outputs\[1\].zenoh: the endpoint tcp/127.0.0.1:7447 is also written",
        ),
        (
            "cameras: {a: {backend: synthetic}}\noutputs: [{zenoh: {prefix: ''}}]",
            "must not be empty",
        ),
        (
            "cameras: {a: {backend: synthetic}}\noutputs: [{zenoh: {prefix: 'a b'}}]",
            "without spaces",
        ),
        (
            "cameras: {a: {backend: synthetic, preset: kinect2, emitter: interleaved}}",
            "no IR projector",
        ),
        ("- just\n- a list", "must be a mapping"),
        ("cameras: {a: {backend: synthetic}\n", "not valid YAML at line 2"),
    ],
)
def test_errors_name_the_key_path(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_config(write(tmp_path, text))


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config("/nonexistent/robot.yaml")


def test_default_text_is_the_documented_shape() -> None:
    import yaml

    data = yaml.safe_load(DEFAULT_CONFIG)
    assert set(data) == {"cameras", "markers", "fusion", "outputs"}
    cfg = parse_config(data, "x", FAKES.parent)
    assert cfg.fusion.weights == "covariance"


def test_a_bare_off_or_on_in_yaml_means_the_word() -> None:
    # YAML 1.1 turns `emitter: off` into False; the schema takes the word back.
    from retrocam.config import _yaml

    data = _yaml("cameras:\n  c: {backend: synthetic, preset: d435, emitter: off}\n", "t")
    assert data["cameras"]["c"]["emitter"] is False
    cfg = parse_config(data, "t", REPO)
    assert cfg.cameras["c"].options.emitter == "off"
    data = _yaml("cameras:\n  c: {backend: synthetic, preset: d435, emitter: on}\n", "t")
    assert parse_config(data, "t", REPO).cameras["c"].options.emitter == "on"


def test_the_old_name_detection_rgb_still_works_and_both_names_at_once_are_an_error(
    caplog: pytest.LogCaptureFixture,
) -> None:
    base = {"cameras": {"a": {"backend": "synthetic"}}}
    cfg = parse_config({**base, "detection": {"rgb": {"refinement": "contour"}}}, "t", REPO)
    assert cfg.detection.color.refinement == "contour"
    assert "detection.rgb: deprecated name" in caplog.text
    with pytest.raises(ConfigError, match="both 'rgb' and 'color'"):
        parse_config({**base, "detection": {"rgb": {}, "color": {}}}, "t", REPO)


def test_numbers_in_exponent_form_are_numbers(tmp_path: Path) -> None:
    # YAML 1.1 reads 1e1 as a string; a user means ten.
    path = tmp_path / "c.yaml"
    path.write_text("cameras: {a: {backend: synthetic, fps: 1e1, laser_power_mw: 1.5e2}}\n")
    options = load_config(path).cameras["a"].options
    assert (options.fps, options.laser_power_mw) == (10.0, 150.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        # Values YAML reads as numbers, which no option can mean.
        (
            "cameras: {a: {backend: synthetic}}\ndaemon: {reconnect_initial_s: .inf}",
            r"daemon.reconnect_initial_s: expected a finite number, got inf",
        ),
        (
            "cameras: {a: {backend: synthetic}}\ndaemon: {status_period_s: .nan}",
            "expected a finite number, got nan",
        ),
        ("cameras: {a: {backend: synthetic, fps: 1.0e-300}}", r"cameras.a.fps: must be between"),
        ("cameras: {a: {backend: synthetic, seed: -1}}", r"cameras.a.seed: must be between"),
        (
            "cameras: {a: {backend: synthetic, seed: 99999999999999999999999}}",
            "out of the 64-bit integer range",
        ),
        ("cameras: {a: {backend: synthetic, laser_power_mw: 17}}", "in steps of 30"),
        (
            "cameras: {a: {backend: replay, source: x.mcap, T_color_ir: "
            "{translation: [.nan, 0, 0]}}}",
            "expected a finite number, got nan",
        ),
        # Unsafe values.
        ('cameras: {"a\\n": {backend: synthetic}}', "a camera name has letters"),
        (
            "cameras: {a: {backend: synthetic}}\noutputs: [{record: {path: r, prefix: ../escaped}}]",
            r"outputs\[0\].record.prefix: must be a plain name",
        ),
        (
            "cameras: {a: {backend: synthetic}}\noutputs: [{record: {path: r, prefix: a/b}}]",
            "must be a plain name",
        ),
        ("cameras: {a: {backend: synthetic}}\noutputs: []", "at least one output is required"),
    ],
)
def test_values_that_validate_must_also_run(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "c.yaml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError, match=message):
        load_config(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "cameras: {a: {backend: synthetic}}\n"
            "detection: {color: {aruco: {adaptiveThreshWinSizeMin: -5}}}",
            r"detection.color.aruco: OpenCV refuses these parameters: adaptiveThreshWinSizeMin >= 3",
        ),
        (
            "cameras: {a: {backend: synthetic}}\n"
            "detection: {ir: {aruco: {adaptiveThreshWinSizeStep: 0}}}",
            "adaptiveThreshWinSizeStep > 0",
        ),
        (
            "cameras: {a: {backend: synthetic}}\n"
            "detection: {color: {aruco: {adaptiveThreshWinSizeMax: 4294967296}}}",
            "does not fit OpenCV's 32-bit integer",
        ),
        (
            "cameras: {a: {backend: synthetic}}\n"
            "detection: {color: {aruco: {minMarkerPerimeterRate: .nan}}}",
            "expected a finite number",
        ),
    ],
)
def test_detector_parameters_opencv_would_refuse_on_every_pair_are_refused_before_start(
    tmp_path: Path, text: str, message: str
) -> None:
    # The daemon builds its detectors before it opens a camera (Daemon.prepare), and so does
    # `retrocam run --check`: the refusal comes at start, with exit 2, not once per pair.
    from retrocam.cli.run_cmd import check

    path = tmp_path / "c.yaml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError, match=message):
        check(load_config(path))
