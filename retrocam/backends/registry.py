"""Backend names to lazily imported classes, extendable through entry points.

Built-in backends are listed in ``BUILTIN``. Other packages add theirs in the
``retrocam.backends`` entry-point group::

    [project.entry-points."retrocam.backends"]
    mycam = "mypackage.camera:MyCamera"

A backend's module is imported only when that backend is chosen. When the
import fails because a vendor SDK is missing, ``BackendUnavailableError`` names
what to install.

A camera can also be named by URL, ``BACKEND:TARGET?option=value&...``, where
the target fills the backend's ``url_target`` option::

    replay:fakes/d435.mcap?speed=0&loop=true
    synthetic:kinect2?frames=30
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl

from ..errors import BackendUnavailableError, ConfigError
from ..schema import parse
from .base import Camera

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "retrocam.backends"

BUILTIN: dict[str, str] = {
    "replay": "retrocam.backends.replay:ReplayCamera",
    "synthetic": "retrocam.backends.synthetic:SyntheticCamera",
    "realsense": "retrocam.backends.realsense:RealSenseCamera",
    "kinect2": "retrocam.backends.kinect2:Kinect2Camera",
}

#: What to install when an import of these modules fails.
INSTALL_HINTS: dict[str, str] = {
    "pyrealsense2": "pip install 'retrocam[realsense]'",
    "openni": "pip install 'retrocam[kinect2]' (and the OpenNI2 runtime: apt install libopenni2-0)",
    "zenoh": "pip install 'retrocam[zenoh]'",
}

#: What to install when an SDK's compiled module cannot load a system library.
SYSTEM_LIBRARY_HINTS: dict[str, str] = {
    "libusb-1.0.so.0": "apt install libusb-1.0-0",
}


def _missing_shared_library(exc: ImportError) -> str | None:
    """The library an extension module failed to load (``libusb-1.0.so.0: cannot open ...``)."""
    text = str(exc)
    if "cannot open shared object file" not in text:
        return None
    return text.split(":", 1)[0].strip() or None


@dataclass(frozen=True)
class BackendStatus:
    """Whether a backend can be used here.

    Attributes:
        name: registry name.
        target: ``module:Class``.
        available: True when it imports and its system requirements are met.
        reason: why not, with what to install; empty when available.
    """

    name: str
    target: str
    available: bool
    reason: str = ""


def backend_targets() -> dict[str, str]:
    """Every known backend name and its ``module:Class`` (built-ins win over entry points)."""
    targets = dict(BUILTIN)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in BUILTIN:
            log.warning(
                "entry point %s=%s ignored: %r is a built-in backend", ep.name, ep.value, ep.name
            )
            continue
        targets.setdefault(ep.name, ep.value)
    return targets


def load_backend(name: str) -> type[Camera]:
    """Import and return the class of backend ``name``.

    Raises:
        ConfigError: no backend has that name.
        BackendUnavailableError: its SDK is missing, with an install hint.
    """
    targets = backend_targets()
    if name not in targets:
        msg = f"unknown camera backend {name!r}; known: {', '.join(sorted(targets))}"
        raise ConfigError(msg)
    target = targets[name]
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        library = _missing_shared_library(exc)
        if library:
            msg = (
                f"backend {name!r}: its SDK is installed but the system library {library} is "
                f"missing: {SYSTEM_LIBRARY_HINTS.get(library, 'install it with your package manager')}"
            )
            raise BackendUnavailableError(msg) from None
        missing = (exc.name or "").split(".")[0]
        hint = INSTALL_HINTS.get(
            missing, f"install the package that provides {missing or module_name!r}"
        )
        msg = f"backend {name!r} needs {missing or module_name}, which is not installed: {hint}"
        raise BackendUnavailableError(msg) from None
    try:
        cls = getattr(module, attr)
    except AttributeError:
        msg = f"backend {name!r}: {module_name} has no {attr!r}"
        raise BackendUnavailableError(msg) from None
    if not (isinstance(cls, type) and issubclass(cls, Camera)):
        msg = f"backend {name!r}: {target} is not a retrocam Camera"
        raise BackendUnavailableError(msg)
    cls.backend_name = name
    return cls


def backend_statuses() -> list[BackendStatus]:
    """Every backend and whether it is usable here (what `retrocam backends` prints)."""
    out = []
    for name, target in sorted(backend_targets().items()):
        try:
            cls = load_backend(name)
            problem = cls.unavailable_reason() if hasattr(cls, "unavailable_reason") else None
        except BackendUnavailableError as exc:
            out.append(BackendStatus(name, target, False, str(exc)))
            continue
        out.append(BackendStatus(name, target, problem is None, problem or ""))
    return out


def create_camera(
    backend: str,
    name: str,
    options: Mapping[str, Any],
    *,
    base_dir: Path | None = None,
    from_strings: bool = False,
    path: str | None = None,
) -> Camera:
    """A (closed) camera of ``backend`` with validated ``options``.

    Args:
        backend: registry name.
        name: the camera's configured name.
        options: the backend's options.
        base_dir: where relative paths are resolved.
        from_strings: option values may be strings (from a URL).
        path: key path for error messages (default: the camera name).
    """
    cls = load_backend(backend)
    opts: Any = parse(
        cls.Options, dict(options), path or name, from_strings=from_strings, base_dir=base_dir
    )
    return cls(name, opts)


def parse_camera_url(url: str) -> tuple[str, dict[str, str]]:
    """Split ``BACKEND:TARGET?k=v&...`` into the backend name and its options (as strings).

    Raises:
        ConfigError: the URL names no backend, or its backend takes no target.
    """
    backend, sep, rest = url.partition(":")
    if not sep or not backend:
        msg = (
            f"camera URL {url!r}: expected BACKEND:TARGET[?option=value&...], e.g. replay:rec.mcap"
        )
        raise ConfigError(msg)
    target, _, query = rest.partition("?")
    options: dict[str, str] = dict(parse_qsl(query, keep_blank_values=True, strict_parsing=False))
    if target:
        cls = load_backend(backend)
        if cls.url_target is None:
            msg = f"camera URL {url!r}: backend {backend!r} takes no target; use ?option=value"
            raise ConfigError(msg)
        options[cls.url_target] = target
    return backend, options


def open_url(url: str, name: str | None = None, base_dir: Path | None = None) -> Camera:
    """A (closed) camera from a URL; ``name`` defaults to the backend name."""
    backend, options = parse_camera_url(url)
    return create_camera(
        backend, name or backend, options, base_dir=base_dir, from_strings=True, path=url
    )
