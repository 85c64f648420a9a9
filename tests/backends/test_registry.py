"""Backend lookup: built-ins, entry points, missing SDKs, URLs."""

from __future__ import annotations

import importlib
import textwrap
from pathlib import Path

import pytest

from retrocam.backends import registry
from retrocam.backends.registry import (
    backend_statuses,
    backend_targets,
    load_backend,
    open_url,
    parse_camera_url,
)
from retrocam.backends.replay import ReplayCamera
from retrocam.backends.synthetic import SyntheticCamera
from retrocam.errors import BackendUnavailableError, ConfigError


@pytest.fixture
def plugin_dist(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A real installed distribution (dist-info on sys.path) declaring two backends."""
    site = tmp_path / "site"
    info = site / "retrocam_plugin_test-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: retrocam-plugin-test\nVersion: 1.0\n"
    )
    (info / "entry_points.txt").write_text(
        textwrap.dedent("""\
        [retrocam.backends]
        plugcam = retrocam_plugin_cam:PlugCamera
        needs_sdk = retrocam_plugin_sdk:SdkCamera
        replay = retrocam_plugin_cam:PlugCamera
        """)
    )
    (site / "retrocam_plugin_cam.py").write_text(
        textwrap.dedent("""\
        from retrocam.backends.synthetic import SyntheticCamera

        class PlugCamera(SyntheticCamera):
            pass
        """)
    )
    (site / "retrocam_plugin_sdk.py").write_text(
        "import retrocam_vendor_sdk_that_is_not_installed\n"
    )
    monkeypatch.syspath_prepend(str(site))
    importlib.invalidate_caches()
    return site


def test_builtins_load_lazily() -> None:
    assert load_backend("replay") is ReplayCamera
    assert load_backend("synthetic") is SyntheticCamera
    assert ReplayCamera.backend_name == "replay"


def test_unknown_backend_lists_the_known_ones() -> None:
    with pytest.raises(
        ConfigError, match="unknown camera backend 'realsens'; known: .*replay.*synthetic"
    ):
        load_backend("realsens")


def test_entry_points_extend_the_registry(plugin_dist: Path) -> None:
    targets = backend_targets()
    assert targets["plugcam"] == "retrocam_plugin_cam:PlugCamera"
    assert targets["replay"] == registry.BUILTIN["replay"]  # a plugin cannot shadow a built-in
    cls = load_backend("plugcam")
    assert issubclass(cls, SyntheticCamera)
    with open_url("plugcam:kinect2?frames=1&speed=0") as cam:
        assert cam.read().ir.image.dtype.name == "uint16"


def test_missing_sdk_is_a_typed_error_with_a_hint(
    plugin_dist: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with pytest.raises(
        BackendUnavailableError, match="needs retrocam_vendor_sdk_that_is_not_installed"
    ):
        load_backend("needs_sdk")
    monkeypatch.setitem(
        registry.INSTALL_HINTS, "retrocam_vendor_sdk_that_is_not_installed", "pip install 'x[y]'"
    )
    with pytest.raises(BackendUnavailableError, match=r"pip install 'x\[y\]'"):
        load_backend("needs_sdk")
    statuses = {s.name: s for s in backend_statuses()}
    assert statuses["plugcam"].available
    assert not statuses["needs_sdk"].available
    assert "pip install" in statuses["needs_sdk"].reason


def test_camera_urls() -> None:
    assert parse_camera_url("replay:fakes/d435.mcap?speed=0&loop=true") == (
        "replay",
        {"speed": "0", "loop": "true", "source": "fakes/d435.mcap"},
    )
    assert parse_camera_url("synthetic:?frames=3") == ("synthetic", {"frames": "3"})
    cam = open_url("replay:rec.mcap?speed=0.5&loop=1", base_dir=Path("/data"))
    assert isinstance(cam, ReplayCamera)
    assert cam.options.source == Path("/data/rec.mcap")
    assert cam.options.speed == 0.5
    assert cam.options.loop is True
    with pytest.raises(ConfigError, match="expected BACKEND:TARGET"):
        parse_camera_url("fakes/d435.mcap")
    with pytest.raises(ConfigError, match="speed: expected a number"):
        open_url("replay:x.mcap?speed=fast")
    with pytest.raises(ConfigError, match="unknown key"):
        open_url("synthetic:d435?fps=30&colour=1")
