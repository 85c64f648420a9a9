"""Backend lookup: built-ins, entry points, options without SDKs, missing SDKs, URLs."""

from __future__ import annotations

import importlib
import sys
import textwrap
from pathlib import Path

import pytest

from retrocam.backends import registry
from retrocam.backends.realsense.options import RealSenseOptions
from retrocam.backends.registry import (
    BackendSpec,
    backend_statuses,
    backend_targets,
    load_backend,
    load_backend_options,
    open_url,
    parse_camera_url,
)
from retrocam.backends.replay import ReplayCamera
from retrocam.backends.synthetic import SyntheticCamera
from retrocam.config import parse_camera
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

        [retrocam.backend_options]
        needs_sdk = retrocam_plugin_sdk_options:SdkOptions
        orphan = retrocam_plugin_sdk_options:SdkOptions
        """)
    )
    (site / "retrocam_plugin_sdk_options.py").write_text(
        textwrap.dedent("""\
        from dataclasses import dataclass
        from typing import ClassVar

        @dataclass(frozen=True)
        class SdkOptions:
            url_target: ClassVar[str] = "device"
            device: str = ""
            rate: int = 30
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
    assert targets["replay"] == "retrocam.backends.replay:ReplayCamera"  # no shadowing a built-in
    assert "orphan" not in targets  # an options entry point alone is no backend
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


@pytest.mark.parametrize("name", sorted(registry.BUILTIN))
def test_builtin_specs_match_their_classes(name: str) -> None:
    spec = registry.backend_specs()[name]
    assert spec.options is not None and spec.url_target is not None
    module_name, _, attr = spec.target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:  # its SDK is not installed here
        pytest.skip(f"{name}: {exc}")
    cls = getattr(module, attr)
    assert cls.Options is load_backend_options(name)
    assert cls.url_target == spec.url_target
    assert load_backend(name) is cls


def test_options_and_urls_need_no_sdk(monkeypatch: pytest.MonkeyPatch) -> None:
    # None in sys.modules makes `import pyrealsense2` fail; the camera module is dropped so
    # that anything reaching for it would import it (and the SDK) again.
    for sdk in ("pyrealsense2", "openni"):
        monkeypatch.setitem(sys.modules, sdk, None)
    for module in ("retrocam.backends.realsense.camera", "retrocam.backends.kinect2.camera"):
        monkeypatch.delitem(sys.modules, module, raising=False)
    assert load_backend_options("realsense") is RealSenseOptions
    assert load_backend_options("kinect2").__name__ == "Kinect2Options"
    assert parse_camera_url("realsense:123?emitter=on") == (
        "realsense",
        {"emitter": "on", "serial": "123"},
    )
    assert parse_camera_url("kinect2:freenect2://0") == ("kinect2", {"uri": "freenect2://0"})
    cfg = parse_camera("front", {"backend": "realsense", "serial": "123", "emitter": "on"}, None)
    assert isinstance(cfg.options, RealSenseOptions)
    assert cfg.options.serial == "123"
    assert "retrocam.backends.realsense.camera" not in sys.modules
    assert "retrocam.backends.kinect2.camera" not in sys.modules
    with pytest.raises(BackendUnavailableError, match="needs pyrealsense2"):
        load_backend("realsense")


def test_the_package_imports_its_camera_lazily() -> None:
    import retrocam.backends.realsense as pkg

    assert pkg.RealSenseOptions is RealSenseOptions
    with pytest.raises(AttributeError, match="no attribute 'Nothing'"):
        pkg.Nothing  # noqa: B018


def test_plugin_options_entry_point(plugin_dist: Path) -> None:
    opts = load_backend_options("needs_sdk")
    assert opts.__name__ == "SdkOptions"
    cfg = parse_camera("cam", {"backend": "needs_sdk", "device": "d0", "rate": 15}, None)
    assert (cfg.options.device, cfg.options.rate) == ("d0", 15)
    with pytest.raises(ConfigError, match="cameras.cam.rat: unknown key"):
        parse_camera("cam", {"backend": "needs_sdk", "rat": 15}, None)
    # The options dataclass's url_target fills the URL's target, without the SDK.
    assert parse_camera_url("needs_sdk:d0?rate=5") == ("needs_sdk", {"rate": "5", "device": "d0"})
    with pytest.raises(BackendUnavailableError, match="needs retrocam_vendor_sdk"):
        load_backend("needs_sdk")
    # Without an options entry point, the options are the class's (imported for it).
    assert load_backend_options("plugcam") is SyntheticCamera.Options
    assert parse_camera_url("plugcam:kinect2") == ("plugcam", {"preset": "kinect2"})
    with pytest.raises(ConfigError, match="unknown camera backend 'orphan'"):
        load_backend_options("orphan")


def test_a_class_must_match_its_registered_options(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(
        registry.BUILTIN,
        "mismatch",
        BackendSpec(
            "retrocam.backends.replay:ReplayCamera",
            "retrocam.backends.synthetic:SyntheticOptions",
            "source",
        ),
    )
    with pytest.raises(BackendUnavailableError, match="Options is not"):
        load_backend("mismatch")
    monkeypatch.setitem(
        registry.BUILTIN,
        "notdata",
        BackendSpec("retrocam.backends.replay:ReplayCamera", "retrocam.backends.replay:Path"),
    )
    with pytest.raises(BackendUnavailableError, match="not an options dataclass"):
        load_backend_options("notdata")
    # A plain target string still registers a backend (options from the class).
    monkeypatch.setitem(registry.BUILTIN, "plain", "retrocam.backends.replay:ReplayCamera")
    assert load_backend_options("plain") is ReplayCamera.Options
    assert parse_camera_url("plain:x.mcap") == ("plain", {"source": "x.mcap"})
