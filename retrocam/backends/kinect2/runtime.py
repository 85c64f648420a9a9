"""Finding and starting the OpenNI2 runtime, and the libfreenect2 driver inside it.

OpenNI2 is one shared library (``libOpenNI2.so``) that loads device drivers from
``OpenNI2/Drivers/`` next to it. The Kinect V2 needs libfreenect2's driver
(``libfreenect2-openni2.so``, from libfreenect2 built with
``-DBUILD_OPENNI2_DRIVER=ON``) in that directory. Searched, in order:

1. the ``openni2_path`` option;
2. ``$OPENNI2_REDIST64`` / ``$OPENNI2_REDIST`` (what OpenNI2's own installer sets);
3. the system directories: Debian/Ubuntu's multiarch directory (where
   ``libopenni2-0`` installs ``libOpenNI2.so.0``, e.g. ``/usr/lib/x86_64-linux-gnu``),
   ``/usr/lib``, ``/usr/local/lib``, ``/usr/lib/OpenNI2``, ``/opt/OpenNI2/Redist``.

Both the plain and the versioned library name count (Debian ships only
``libOpenNI2.so.0`` unless ``libopenni2-dev`` is installed). OpenNI2 is
process-wide: it is started once and stays up until the process exits.

It is never shut down. The ``openni`` package registers ``openni2.unload``
(``oniShutdown``) to run at exit, and Debian's OpenNI2 2.2.0.33 crashes there
(SIGSEGV in ``pthread_kill``: it asks after a thread of its own that has
already ended) once a daemon has run a Kinect camera: 10 of 10 clean stops of a
daemon on the Dummy device with the Kinect stream stand-ins ended in exit
status 139 instead of 0. ``start`` takes that hook off again. Every camera
closes its streams and device itself, and what the shutdown would release, the
process's exit releases.
"""

from __future__ import annotations

import atexit
import logging
import os
import sysconfig
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from openni import openni2

from ...errors import BackendUnavailableError

log = logging.getLogger(__name__)

LIBRARY_NAMES = ("libOpenNI2.so", "libOpenNI2.so.0")
FREENECT2_DRIVER = "libfreenect2-openni2.so"
INSTALL_OPENNI2 = "install the OpenNI2 runtime (Debian/Ubuntu: apt install libopenni2-0)"
INSTALL_FREENECT2 = (
    "build libfreenect2 with -DBUILD_OPENNI2_DRIVER=ON and copy or link "
    "lib/libfreenect2-openni2.so* into {drivers}"
)

_lock = threading.Lock()
#: The runtime once started (OpenNI2 is process-wide).
_state: dict[str, OpenNI2Runtime] = {}


@dataclass(frozen=True)
class OpenNI2Runtime:
    """A started OpenNI2: where it came from and which drivers it has."""

    library: Path
    drivers_dir: Path
    drivers: tuple[str, ...]
    version: str

    @property
    def has_freenect2(self) -> bool:
        """True when libfreenect2's OpenNI2 driver is installed."""
        return has_freenect2(self.drivers)

    def freenect2_hint(self) -> str:
        """What to do when the Kinect driver is missing."""
        return INSTALL_FREENECT2.format(drivers=self.drivers_dir)


def search_dirs(explicit: Path | None = None, environ: dict[str, str] | None = None) -> list[Path]:
    """The directories searched for ``libOpenNI2``, in order (see the module docstring)."""
    env = os.environ if environ is None else environ
    dirs: list[Path] = []
    if explicit is not None:
        dirs.append(Path(explicit))
    for var in ("OPENNI2_REDIST64", "OPENNI2_REDIST"):
        if env.get(var):
            dirs.append(Path(env[var]))
    multiarch = sysconfig.get_config_var("MULTIARCH") or "x86_64-linux-gnu"
    system = (f"/usr/lib/{multiarch}", "/usr/lib", "/usr/local/lib", "/usr/lib/OpenNI2")
    dirs += [Path(d) for d in (*system, "/opt/OpenNI2/Redist")]
    return list(dict.fromkeys(dirs))


def find_library(dirs: list[Path]) -> Path | None:
    """The first OpenNI2 library in ``dirs``."""
    for d in dirs:
        for name in LIBRARY_NAMES:
            if (d / name).is_file():
                return d / name
    return None


def drivers_of(library: Path) -> tuple[Path, tuple[str, ...]]:
    """The driver directory next to ``library`` and the files in it."""
    drivers_dir = library.parent / "OpenNI2" / "Drivers"
    names = tuple(sorted(p.name for p in drivers_dir.iterdir())) if drivers_dir.is_dir() else ()
    return drivers_dir, names


def has_freenect2(drivers: tuple[str, ...]) -> bool:
    """True when libfreenect2's OpenNI2 driver is among ``drivers``."""
    return any(d.startswith(FREENECT2_DRIVER) for d in drivers)


def _initialize(library: Path) -> None:
    if library.name == "libOpenNI2.so":
        openni2.initialize(str(library.parent))
        return
    # openni's initialize() looks only for the unversioned name; load the versioned
    # library with openni's own loader and tell it where the library came from.
    from openni import _openni2 as c_api

    c_api.load_dll(str(library))
    openni2.loaded_dll_directory = str(library.parent)
    openni2.initialize()


def start(explicit: Path | None = None) -> OpenNI2Runtime:
    """Start OpenNI2 (once per process) and describe it.

    Raises:
        BackendUnavailableError: no OpenNI2 library was found or it failed to start;
            the message lists where it looked and what to install.
    """
    with _lock:
        started = _state.get("runtime")
        if started is not None:
            if explicit is not None and Path(explicit) != started.library.parent:
                log.warning(
                    "OpenNI2 already runs from %s; openni2_path %s is ignored "
                    "(OpenNI2 can be started once per process)",
                    started.library.parent,
                    explicit,
                )
            return started
        dirs = search_dirs(explicit)
        library = find_library(dirs)
        if library is None:
            looked = ", ".join(map(str, dirs))
            msg = f"OpenNI2 not found (looked for libOpenNI2.so in {looked}): {INSTALL_OPENNI2}"
            raise BackendUnavailableError(msg)
        try:
            _initialize(library)
        except Exception as exc:  # openni raises its own InitializationError or OSError
            msg = f"OpenNI2 at {library} failed to start: {exc}"
            raise BackendUnavailableError(msg) from None
        atexit.unregister(openni2.unload)  # see the module's docstring
        drivers_dir, drivers = drivers_of(library)
        v = openni2.get_version()
        version = f"{v.major}.{v.minor}.{v.maintenance}.{v.build}"
        runtime = _state["runtime"] = OpenNI2Runtime(library, drivers_dir, drivers, version)
        log.info("OpenNI2 %s from %s; drivers: %s", version, library, ", ".join(drivers) or "none")
        return runtime


def enumerate_uris() -> list[str]:
    """URIs of the devices OpenNI2's drivers see now."""
    return [u.decode() if isinstance(u, bytes) else str(u) for u in openni2.Device.enumerate_uris()]


def open_device(uri: str) -> Any:
    """``openni2.Device`` for ``uri``."""
    return openni2.Device(uri.encode())


def open_file(path: Path) -> Any:
    """``openni2.Device`` playing an ``.oni`` file."""
    return openni2.Device.open_file(str(path).encode())


def wait_ready(stream: Any, timeout_s: float) -> bool:
    """True when ``stream`` has a frame to read within ``timeout_s`` seconds."""
    return openni2.wait_for_any_stream([stream], timeout_s) is not None
