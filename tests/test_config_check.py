"""``retrocam run --check``: every example validates, and needs no vendor SDK to do so."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import textwrap
from importlib.metadata import distributions
from pathlib import Path

import pytest

from retrocam.cli.main import main

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples").glob("*.yaml"))

#: The optional SDKs: distribution names and the modules they provide.
SDK_DISTRIBUTIONS = {"pyrealsense2", "openni", "primesense", "eclipse-zenoh"}
SDK_MODULES = ("pyrealsense2", "openni", "primesense", "zenoh")

BROKEN_REALSENSE = """\
cameras:
  front:
    backend: realsense
    emitter: sometimes
outputs: [stdout]
"""


def _name(path: Path) -> str:
    return path.name


def _one_line_error(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


def test_there_are_examples() -> None:
    assert len(EXAMPLES) >= 3


@pytest.mark.parametrize("path", EXAMPLES, ids=_name)
def test_every_example_checks(path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--check", "-c", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 1
    assert out[0].startswith(f"{path}: ok (")
    assert "camera" in out[0] and "outputs: " in out[0]


def test_the_embedded_default_checks(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--check"]) == 0
    assert capsys.readouterr().out == (
        "<embedded default>: ok (2 cameras: d435, kinect2; outputs: stdout)\n"
    )


def test_the_summary_names_cameras_and_outputs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "c.yaml"
    path.write_text(
        textwrap.dedent("""\
        cameras:
          front: {backend: realsense, serial: "123"}
          spare: {backend: synthetic, enabled: false}
        outputs: [text, {jsonl: poses.jsonl}]
        """)
    )
    assert main(["run", "--check", "-c", str(path)]) == 0
    assert capsys.readouterr().out == (
        f"{path}: ok (2 cameras: front, spare (disabled); outputs: text, jsonl)\n"
    )
    assert not (tmp_path / "poses.jsonl").exists()  # nothing is created


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (BROKEN_REALSENSE, "cameras.front.emitter: "),
        ("cameras:\n  front: {backend: realsense, sped: 1}\n", "cameras.front.sped: unknown key"),
        (
            "cameras:\n  front: {backend: realsens}\n",
            "cameras.front.backend: unknown camera backend",
        ),
        (
            "cameras:\n  front: {backend: synthetic}\nmarkers: {dictionary: DICT_4X4_5O}\n",
            "markers.dictionary: unknown ArUco dictionary",
        ),
        (
            "cameras:\n  front: {backend: synthetic}\ndetection: {color: {aruco: {noSuchParam: 1}}}\n",
            "detection.color.aruco",
        ),
    ],
)
def test_a_broken_file_is_one_line_and_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text(text)
    assert main(["run", "--check", "-c", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    line = _one_line_error(captured.err)
    assert line.startswith("retrocam: error: ")
    assert message in line


# -- in a virtual environment without the SDKs --------------------------------------------------


def _base_python() -> Path:
    base = getattr(sys, "_base_executable", None)
    if base and Path(base).exists():
        return Path(base)
    return Path(sys.base_prefix) / "bin" / f"python{sys.version_info[0]}.{sys.version_info[1]}"


def _sdk_entries() -> set[str]:
    """Top-level site-packages entries of the SDK distributions (packages and their dist-info)."""
    entries = set()
    for dist in distributions():
        name = (dist.metadata["Name"] or "").lower().replace("_", "-")
        if name not in SDK_DISTRIBUTIONS:
            continue
        for file in dist.files or ():
            entries.add(Path(str(file)).parts[0])
    return entries


@pytest.fixture(scope="module")
def bare_python(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real virtual environment with everything installed here except the vendor SDKs.

    Installing retrocam and its dependencies into a fresh venv with pip would
    fetch and build them from the registry, which is slow and needs the
    network. Instead the venv is made by the interpreter behind this one
    (``venv --without-pip``), and its site-packages gets a symlink to every
    top-level entry of this environment's site-packages except those of
    pyrealsense2, openni/primesense and eclipse-zenoh (their packages and
    dist-info). The interpreter, the venv isolation (no system site-packages)
    and the installed distributions are then real; only the SDKs are absent,
    as on a machine where retrocam was installed without its extras. The
    editable install's ``.pth`` and finder are linked too, and the commands
    run from the checkout, so it is this source tree that is tested.
    """
    venv = tmp_path_factory.mktemp("bare") / "venv"
    subprocess.run([str(_base_python()), "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = Path(
        subprocess.run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
    )
    here = {Path(sysconfig.get_paths()[key]) for key in ("purelib", "platlib")}
    skip = _sdk_entries()
    for directory in here:
        for entry in directory.iterdir():
            if entry.name in skip or entry.name.split(".")[0] in SDK_MODULES:
                continue
            if not (site / entry.name).exists():
                (site / entry.name).symlink_to(entry)
    return python


def _run(python: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in {"PYTHONPATH", "VIRTUAL_ENV"}}
    return subprocess.run(
        [str(python), *args],
        check=False,
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_bare_venv_has_no_sdk_but_everything_else(bare_python: Path) -> None:
    probe = textwrap.dedent("""\
        import importlib, json, sys
        failed = {}
        for name in ("pyrealsense2", "openni", "zenoh"):
            try:
                importlib.import_module(name)
            except ModuleNotFoundError:
                failed[name] = True
            else:
                failed[name] = False
        import cv2, numpy, yaml, retrocam
        print(json.dumps({"failed": failed, "retrocam": retrocam.__file__, "prefix": sys.prefix}))
        """)
    done = _run(bare_python, "-c", probe)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["failed"] == {"pyrealsense2": True, "openni": True, "zenoh": True}
    assert Path(report["retrocam"]).resolve() == ROOT / "retrocam" / "__init__.py"
    assert Path(report["prefix"]).resolve() == bare_python.parent.parent.resolve()


@pytest.mark.parametrize("path", EXAMPLES, ids=_name)
def test_examples_check_without_the_sdks(bare_python: Path, path: Path) -> None:
    done = _run(bare_python, "-m", "retrocam", "run", "--check", "-c", str(path))
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"{path}: ok (")
    assert done.stderr == ""


def test_the_default_checks_without_the_sdks(bare_python: Path) -> None:
    done = _run(bare_python, "-m", "retrocam", "run", "--check")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("<embedded default>: ok (2 cameras")


def test_a_bad_realsense_option_without_the_sdk(bare_python: Path, tmp_path: Path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text(BROKEN_REALSENSE)
    done = _run(bare_python, "-m", "retrocam", "run", "--check", "-c", str(path))
    assert done.returncode == 2
    assert done.stdout == ""
    line = _one_line_error(done.stderr)
    assert line.startswith("retrocam: error: cameras.front.emitter: ")
    assert "sometimes" in line


def test_urls_and_options_without_the_sdk(bare_python: Path) -> None:
    probe = textwrap.dedent("""\
        import sys
        from retrocam.backends.registry import load_backend, load_backend_options, parse_camera_url
        from retrocam.backends.realsense.options import RealSenseOptions
        from retrocam.backends.kinect2.options import Kinect2Options
        from retrocam.errors import BackendUnavailableError

        assert parse_camera_url("realsense:123?emitter=on") == (
            "realsense", {"emitter": "on", "serial": "123"}
        )
        assert parse_camera_url("kinect2:freenect2://0") == ("kinect2", {"uri": "freenect2://0"})
        assert load_backend_options("realsense") is RealSenseOptions
        assert load_backend_options("kinect2") is Kinect2Options
        import retrocam.backends.realsense
        for sdk in ("pyrealsense2", "openni", "zenoh"):
            assert sdk not in sys.modules, sdk
        try:
            load_backend("realsense")
        except BackendUnavailableError as exc:
            print(exc)
        """)
    done = _run(bare_python, "-c", probe)
    assert done.returncode == 0, done.stderr
    assert (
        "needs pyrealsense2" in done.stdout and "pip install 'retrocam[realsense]'" in done.stdout
    )


def test_a_garbage_ros_domain_id_fails_the_check_as_it_fails_the_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The domain of an rmw_zenoh output without ``domain_id`` comes from the environment."""
    path = tmp_path / "c.yaml"
    path.write_text(
        "cameras:\n  front: {backend: synthetic}\noutputs:\n  - zenoh: {ros2: rmw_zenoh}\n"
    )
    monkeypatch.setenv("ROS_DOMAIN_ID", "robot7")
    assert main(["run", "--check", "-c", str(path)]) == 2
    err = capsys.readouterr().err
    assert "ROS_DOMAIN_ID='robot7'" in err and "Traceback" not in err
    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    assert main(["run", "--check", "-c", str(path)]) == 0
