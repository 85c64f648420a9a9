"""Backend names to lazily imported classes and options, extendable through entry points.

Every backend has two parts, imported separately:

- its ``Camera`` class, which may import a vendor SDK (pyrealsense2, openni);
  it is imported only when a camera of that backend is created;
- its options dataclass, in a module that imports no SDK, so that a
  configuration is checked (``load_backend_options``) and a camera URL is
  parsed (``parse_camera_url``) on a machine without the SDK.

Built-in backends are listed in ``BUILTIN``, each a ``BackendSpec`` naming
both, plus the option a URL's target fills. Other packages add theirs in the
``retrocam.backends`` entry-point group::

    [project.entry-points."retrocam.backends"]
    mycam = "mypackage.camera:MyCamera"

For such a backend the options are the class's ``Options`` attribute, which
imports the class (and its SDK) to check a configuration. A backend whose
class needs an SDK may also name its options dataclass, in an SDK-free module,
under the same name in the optional ``retrocam.backend_options`` group::

    [project.entry-points."retrocam.backend_options"]
    mycam = "mypackage.options:MyOptions"

Then checking a configuration imports only that module. ``load_backend``
checks that the class's ``Options`` is that dataclass. The option a URL target
fills is then the dataclass's ``url_target`` class attribute when it has one
(``url_target: ClassVar[str] = "serial"``), else the class's (imported for it).
An options entry point without a ``retrocam.backends`` entry of the same name,
or for a built-in name, is ignored.

When an import fails because a vendor SDK is missing, ``BackendUnavailableError``
names what to install.

A camera can also be named by URL, ``BACKEND:TARGET?option=value&...``, where
the target fills the backend's ``url_target`` option::

    replay:fakes/d435.mcap?speed=0&loop=true
    synthetic:kinect2?frames=30
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from types import ModuleType
from typing import Any
from urllib.parse import parse_qsl

from ..errors import BackendUnavailableError, ConfigError
from ..schema import parse
from .base import Camera

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "retrocam.backends"
#: Optional: a backend's options dataclass, in a module that imports no SDK.
OPTIONS_ENTRY_POINT_GROUP = "retrocam.backend_options"


@dataclass(frozen=True)
class BackendSpec:
    """Where a backend's parts live.

    Attributes:
        target: ``module:Class`` of its ``Camera`` (may import a vendor SDK).
        options: ``module:Class`` of its options dataclass, in a module that
            imports no SDK; None: the class's ``Options`` (imports the class).
        url_target: the option a camera URL's target fills; None: as the
            options dataclass or the class says (see the module docstring).
    """

    target: str
    options: str | None = None
    url_target: str | None = None


#: The built-in backends. A plain ``module:Class`` string is also accepted
#: (options and URL target then come from the class).
BUILTIN: dict[str, BackendSpec | str] = {
    "replay": BackendSpec(
        "retrocam.backends.replay:ReplayCamera", "retrocam.backends.replay:ReplayOptions", "source"
    ),
    "synthetic": BackendSpec(
        "retrocam.backends.synthetic:SyntheticCamera",
        "retrocam.backends.synthetic:SyntheticOptions",
        "preset",
    ),
    "realsense": BackendSpec(
        "retrocam.backends.realsense.camera:RealSenseCamera",
        "retrocam.backends.realsense.options:RealSenseOptions",
        "serial",
    ),
    "kinect2": BackendSpec(
        "retrocam.backends.kinect2.camera:Kinect2Camera",
        "retrocam.backends.kinect2.options:Kinect2Options",
        "uri",
    ),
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


def _as_spec(value: BackendSpec | str) -> BackendSpec:
    return value if isinstance(value, BackendSpec) else BackendSpec(value)


def backend_specs() -> dict[str, BackendSpec]:
    """Every known backend and where its parts live (built-ins win over entry points)."""
    specs = {name: _as_spec(value) for name, value in BUILTIN.items()}
    plugins: dict[str, str] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in BUILTIN:
            log.warning(
                "entry point %s=%s ignored: %r is a built-in backend", ep.name, ep.value, ep.name
            )
            continue
        plugins.setdefault(ep.name, ep.value)
    options: dict[str, str] = {}
    for ep in entry_points(group=OPTIONS_ENTRY_POINT_GROUP):
        if ep.name not in plugins:
            log.warning(
                "entry point %s=%s in %s ignored: no %s entry point %r",
                ep.name,
                ep.value,
                OPTIONS_ENTRY_POINT_GROUP,
                ENTRY_POINT_GROUP,
                ep.name,
            )
            continue
        options.setdefault(ep.name, ep.value)
    for name, target in plugins.items():
        specs[name] = BackendSpec(target, options.get(name))
    return specs


def backend_targets() -> dict[str, str]:
    """Every known backend name and its ``module:Class`` (built-ins win over entry points)."""
    return {name: spec.target for name, spec in backend_specs().items()}


def _spec(name: str) -> BackendSpec:
    specs = backend_specs()
    if name not in specs:
        msg = f"unknown camera backend {name!r}; known: {', '.join(sorted(specs))}"
        raise ConfigError(msg)
    return specs[name]


def _import(name: str, module_name: str) -> ModuleType:
    """Import a module of backend ``name``; a missing SDK becomes a hint."""
    try:
        return importlib.import_module(module_name)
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


def _resolve(name: str, target: str) -> Any:
    module_name, _, attr = target.partition(":")
    module = _import(name, module_name)
    try:
        return getattr(module, attr)
    except AttributeError:
        msg = f"backend {name!r}: {module_name} has no {attr!r}"
        raise BackendUnavailableError(msg) from None


def load_backend(name: str) -> type[Camera]:
    """Import and return the class of backend ``name``.

    Raises:
        ConfigError: no backend has that name.
        BackendUnavailableError: its SDK is missing, with an install hint; or
            its class does not match its registered options.
    """
    spec = _spec(name)
    cls = _resolve(name, spec.target)
    if not (isinstance(cls, type) and issubclass(cls, Camera)):
        msg = f"backend {name!r}: {spec.target} is not a retrocam Camera"
        raise BackendUnavailableError(msg)
    if spec.options is not None and cls.Options is not load_backend_options(name):
        msg = f"backend {name!r}: {spec.target}.Options is not {spec.options}"
        raise BackendUnavailableError(msg)
    if spec.url_target is not None and cls.url_target != spec.url_target:
        msg = f"backend {name!r}: {spec.target}.url_target is not {spec.url_target!r}"
        raise BackendUnavailableError(msg)
    cls.backend_name = name
    return cls


def load_backend_options(name: str) -> type:
    """The options dataclass of backend ``name``, importing no vendor SDK when the
    backend registers its options separately (every built-in does).

    Raises:
        ConfigError: no backend has that name.
        BackendUnavailableError: the options' module cannot be imported, or
            names no dataclass.
    """
    spec = _spec(name)
    if spec.options is None:
        return load_backend(name).Options
    options = _resolve(name, spec.options)
    if not (isinstance(options, type) and dataclasses.is_dataclass(options)):
        msg = f"backend {name!r}: {spec.options} is not an options dataclass"
        raise BackendUnavailableError(msg)
    return options


def backend_url_target(name: str) -> str | None:
    """The option a camera URL's target fills for backend ``name``; None: it takes none."""
    spec = _spec(name)
    if spec.url_target is not None:
        return spec.url_target
    if spec.options is not None:
        declared = getattr(load_backend_options(name), "url_target", None)
        if isinstance(declared, str):
            return declared
    return load_backend(name).url_target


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

    Imports no vendor SDK for a backend that registers its URL target (every built-in does).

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
        url_target = backend_url_target(backend)
        if url_target is None:
            msg = f"camera URL {url!r}: backend {backend!r} takes no target; use ?option=value"
            raise ConfigError(msg)
        options[url_target] = target
    return backend, options


def open_url(url: str, name: str | None = None, base_dir: Path | None = None) -> Camera:
    """A (closed) camera from a URL; ``name`` defaults to the backend name."""
    backend, options = parse_camera_url(url)
    return create_camera(
        backend, name or backend, options, base_dir=base_dir, from_strings=True, path=url
    )
