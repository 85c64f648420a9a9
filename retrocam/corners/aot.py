"""The corner kernel compiled ahead of time: start-up without numba.

Loading ``refine_all`` (edge_kernels.py) from numba's cache costs every process
importing numba (0.2-0.45 s of CPU) and numba setting up its compiler on the
first load (0.35-0.43 s), before anything is detected. The same kernel, built
once with ``numba.pycc`` into an extension module, is imported in well under a
millisecond and needs no numba at run time. Built for the host's processor it
runs a lone marker faster than the JIT-compiled one, and its corners are
bit-identical (tests/test_startup.py compares them on recorded D435 pairs).

Build it once on the computer that runs retrocam (numba and a C compiler are
needed for the build only; about 15 s of CPU)::

    retrocam kernels build

The module's file name carries a key: a hash of the kernels' source, the
numba, numpy and Python versions and the processor (model and instruction-set
flags: code built for the host may use instructions another processor lacks).
A module whose key does not match is not loaded, so an edited kernel, an
upgrade or a copied installation falls back to numba (cached JIT) until it is
built again; ``RETROCAM_AOT=0`` also forces the fallback.

Known limits: ``numba.pycc`` is deprecated by numba (pending removal; still in
0.68); its functions do not release the GIL, so the colour and IR halves of a
pair refine one after the other (0.1-0.2 ms a pair on the D435 bag), and the
D435's YUYV luma (``studio_luma``, 0.35 ms a 1280x720 frame) holds the lock
where OpenCV's three calls before it let it go: the other threads' Python
waits for it that long, once a colour frame. Its numba fallback releases it.
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import sys
import tempfile
import threading
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)
#: What ``_kernel`` returns (made once: ``cast`` of a subscripted type builds it anew).
_Kernel = Callable[..., Any]

HERE = Path(__file__).resolve().parent
#: What the compiled code is made from: a change to any of them needs a new build.
SOURCES = (
    "aot.py",
    "jit.py",
    "lens.py",
    "imaging_kernels.py",
    "shift_kernels.py",
    "edge_kernels.py",
    "ippe_kernels.py",
    "pose_kernels.py",
    "pose_layout.py",
    "projection_kernels.py",
    "fusion_kernels.py",
    "tracker_kernels.py",
    "tone_kernels.py",
    "cell_kernels.py",
    "predictor_kernels.py",
)
#: Image type to the exported function's name.
EXPORTS: dict[np.dtype[Any], str] = {np.dtype(np.uint8): "refine_all_u1"}
EXPORTS[np.dtype(np.uint16)] = "refine_all_u2"
EXPORTS[np.dtype(np.float32)] = "refine_all_f4"
#: The per-detection pose kernel (pose_kernels.py); its image is always 8-bit.
POSE_EXPORT = "solve_detection"
#: Whether a detection's corners reach the sensor's clip (pose_kernels.py), per image type.
CLIPPED_EXPORTS: dict[np.dtype[Any], str] = {np.dtype(np.uint8): "clipped_near_u1"}
CLIPPED_EXPORTS[np.dtype(np.uint16)] = "clipped_near_u2"
#: The predicted markers' projection (projection_kernels.py).
PROJECTION_EXPORT = "project_markers"
#: The fusion of a marker's two stream poses (fusion_kernels.py).
FUSION_EXPORTS = ("fuse_two", "pose_mahalanobis2")
#: The tracker's filter steps (tracker_kernels.py).
TRACKER_EXPORTS = ("imm_predict", "imm_innovation", "imm_update", "imm_combine")
#: The 16-bit IR tone map (tone_kernels.py).
TONE_EXPORT = "percentile_u16"
#: The D435's YUYV colour as grey (tone_kernels.py).
LUMA_EXPORT = "studio_luma"
#: A tracked marker's cells read and checked (cell_kernels.py).
CELLS_EXPORTS = ("cell_means", "cells_match")
#: The search predictor's extrapolation and miss (predictor_kernels.py).
PREDICTOR_EXPORTS = ("extrapolate", "missed")
#: /proc/cpuinfo fields that say which instructions the processor has.
_CPU_FIELDS = (
    "vendor_id",
    "cpu family",
    "model",
    "model name",
    "flags",
    "Features",
    "CPU implementer",
    "CPU architecture",
    "CPU variant",
    "CPU part",
)


def _processor() -> str:
    """The processor's model and instruction-set flags (first processor of /proc/cpuinfo)."""
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        import platform

        return f"{platform.machine()} {platform.processor()}"
    first = text.split("\n\n", 1)[0]
    fields = (line.split(":", 1) for line in first.splitlines() if ":" in line)
    return "\n".join(f"{k.strip()}={v.strip()}" for k, v in fields if k.strip() in _CPU_FIELDS)


def _version(dist: str) -> str:
    try:
        return version(dist)
    except PackageNotFoundError:
        return "none"


def key() -> str:
    """The key a module built now, here, carries (see the module docstring)."""
    h = hashlib.sha256()
    for name in SOURCES:
        h.update((HERE / name).read_bytes())
    for part in (_version("numba"), np.__version__, sys.implementation.cache_tag, _processor()):
        h.update(b"\0" + part.encode())
    return h.hexdigest()[:16]


def module_name(k: str | None = None) -> str:
    return f"retrocam_kernels_{k or key()}"


def directory() -> Path:
    """Where the module is kept: beside this package if writable, else a cache directory.

    The same places numba's cache uses (jit.py): ``$CACHE_DIRECTORY``,
    ``$XDG_CACHE_HOME``, ``~/.cache``, else the temporary directory.
    """
    beside = HERE / "__pycache__"
    if os.access(beside if beside.is_dir() else HERE, os.W_OK):
        return beside
    candidates = [os.environ.get("CACHE_DIRECTORY", "").split(":")[0]]
    candidates.append(os.environ.get("XDG_CACHE_HOME", ""))
    candidates.append(str(Path.home() / ".cache") if Path.home().is_dir() else "")
    for base in filter(None, candidates):
        if os.access(base, os.W_OK):
            return Path(base) / "retrocam-numba"
    return Path(tempfile.gettempdir()) / f"retrocam-numba-{os.getuid()}"


def _module_path(where: Path, name: str) -> Path | None:
    found = sorted(where.glob(f"{name}.*.so")) + sorted(where.glob(f"{name}.so"))
    return found[0] if found else None


def load() -> Any | None:
    """The built module for this key, imported once; None without one (or with RETROCAM_AOT=0)."""
    global _loaded  # noqa: PLW0603 - once per process
    if _loaded is not _UNTRIED:  # every kernel call asks: no lock once it is settled
        return _loaded
    with _LOCK:
        if _loaded is not _UNTRIED:
            return _loaded
        found = None
        if os.environ.get("RETROCAM_AOT", "1") != "0":
            # Beside the package first: a build by the installation's owner lands there
            # and a service user who may not write there still reads it.
            for where in dict.fromkeys((HERE / "__pycache__", directory())):
                found = import_from(where)
                if found is not None:
                    break
        # Set once the search is over: a caller reading it without the lock meanwhile
        # still sees it untried and waits here.
        _loaded = found
        return found


def import_from(where: Path) -> Any | None:
    """The module built for this key in ``where``, imported; None if there is none."""
    name = module_name()
    path = _module_path(where, name)
    if path is None:
        return None
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        return None
    try:
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except ImportError as exc:
        log.warning("corner kernel %s not loaded (%s); using numba", path, exc)
        return None
    return module


def refine_all_for(dtype: np.dtype[Any]) -> Callable[..., Any]:
    """``refine_all`` for images of ``dtype``: the built module's, else numba's."""
    module = load()
    if module is not None:
        return getattr(module, EXPORTS[np.dtype(dtype)])
    from .edge_kernels import refine_all

    return refine_all


def _kernel(source: str, name: str) -> Callable[..., Any]:
    """The kernel exported as ``name``: the built module's, else numba's (``name`` in
    ``source``, a module of this package)."""
    module = load()
    if module is None:
        module = importlib.import_module(f"{__package__}.{source}")
    return cast(_Kernel, getattr(module, name))


def pose_kernel() -> Callable[..., Any]:
    """``solve_detection`` (pose_kernels.py)."""
    return _kernel("pose_kernels", POSE_EXPORT)


def clipped_kernel(dtype: np.dtype[Any]) -> Callable[..., Any]:
    """``clipped_near`` (pose_kernels.py) for images of ``dtype`` (uint8 or uint16): the
    built module's, else numba's."""
    name = CLIPPED_EXPORTS[np.dtype(dtype)]
    module = load()
    if module is not None:
        return cast(_Kernel, getattr(module, name))
    from .pose_kernels import clipped_near

    return cast(_Kernel, clipped_near)


def read_only(a: Any, dtype: Any) -> NDArray[Any]:
    """``a`` as the built module takes an array: a read-only, C-ordered view of ``dtype``
    (a copy only where ``a`` is not already that). The module reads whatever it is given
    as its signature's type and layout, so every wrapper passes its arrays through this
    (or ``kernel_input``)."""
    out = np.ascontiguousarray(a, dtype=dtype).view()
    out.setflags(write=False)
    return out


def kernel_input(a: Any, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """``a`` as the compiled kernels take an input: a read-only, C-ordered float64 view of
    exactly ``shape``. The built module reads whatever it is given as that (a Fortran-
    ordered or float32 array would be read wrong, not refused), so every wrapper passes
    what comes from outside through this.

    Raises:
        ValueError: ``a`` is not of ``shape``.
    """
    out = read_only(a, np.float64)
    if out.shape != shape:
        msg = f"expected an array of shape {shape}, got {out.shape}"
        raise ValueError(msg)
    return out


def projection_kernel() -> Callable[..., Any]:
    """``project_markers`` (projection_kernels.py)."""
    return _kernel("projection_kernels", PROJECTION_EXPORT)


def fusion_kernels() -> tuple[Callable[..., Any], ...]:
    """``fuse_two`` and ``pose_mahalanobis2`` (fusion_kernels.py)."""
    return tuple(_kernel("fusion_kernels", name) for name in FUSION_EXPORTS)


def tone_kernel() -> Callable[..., Any]:
    """``percentile_u16`` (tone_kernels.py)."""
    return _kernel("tone_kernels", TONE_EXPORT)


def luma_kernel() -> Callable[..., Any]:
    """``studio_luma`` (tone_kernels.py)."""
    return _kernel("tone_kernels", LUMA_EXPORT)


def cell_kernel() -> Callable[..., Any]:
    """``cell_means`` (cell_kernels.py)."""
    return _kernel("cell_kernels", CELLS_EXPORTS[0])


def cells_match_kernel() -> Callable[..., Any]:
    """``cells_match`` (cell_kernels.py)."""
    return _kernel("cell_kernels", CELLS_EXPORTS[1])


def predictor_kernels() -> tuple[Callable[..., Any], ...]:
    """``extrapolate`` and ``missed`` (predictor_kernels.py)."""
    return tuple(_kernel("predictor_kernels", name) for name in PREDICTOR_EXPORTS)


def tracker_kernels() -> tuple[Callable[..., Any], ...]:
    """The tracker filter's steps (tracker_kernels.py), in ``TRACKER_EXPORTS``' order."""
    return tuple(_kernel("tracker_kernels", name) for name in TRACKER_EXPORTS)


def build(where: Path | None = None) -> Path:
    """Compile the kernel for this processor into ``where`` (default ``directory()``).

    Written under a temporary name and renamed, so a process starting meanwhile
    sees either no module or a whole one; modules of other keys there are removed.
    Returns the module's path.
    """
    from numba import from_dtype, types
    from numba.pycc import CC

    from .cell_kernels import cell_means, cells_match
    from .edge_kernels import refine_all
    from .fusion_kernels import fuse_two, pose_mahalanobis2
    from .pose_kernels import clipped_near, solve_detection
    from .predictor_kernels import extrapolate, missed
    from .projection_kernels import project_markers
    from .tone_kernels import percentile_u16, studio_luma
    from .tracker_kernels import imm_combine, imm_innovation, imm_predict, imm_update

    where = where or directory()
    where.mkdir(parents=True, exist_ok=True)
    name = module_name()
    ro = lambda dt, nd: types.Array(dt, nd, "C", readonly=True)  # noqa: E731
    rw = lambda dt, nd: types.Array(dt, nd, "C")  # noqa: E731
    f8, i8 = types.float64, types.int64
    cc = CC(name)
    cc.target_cpu = "host"
    cc.verbose = False
    with tempfile.TemporaryDirectory(dir=where) as tmp:
        cc.output_dir = tmp
        for dtype, export in EXPORTS.items():
            # The signature refine.py calls with: read-only image and matrix (refine.py,
            # lens.py), everything else as the caller makes it.
            img = ro(from_dtype(dtype), 2)
            args: list[Any] = [img, rw(f8, 1), f8, rw(f8, 3), i8, i8, ro(f8, 2), ro(f8, 1), i8]
            args += [rw(f8, 1), rw(f8, 1), rw(f8, 1), i8, f8, rw(i8, 1)]
            args += [rw(f8, 1)] * 4 + [i8, i8, f8, f8, f8]
            cc.export(export, rw(f8, 3)(*args))(refine_all.py_func)
        # The signature pose_solutions.py calls with: inputs read-only, outputs fresh.
        pose: list[Any] = [ro(types.uint8, 2)] + [ro(f8, 2)] * 3 + [ro(f8, 1), i8]
        pose += [ro(f8, 1)] * 3 + [rw(f8, 2), i8, rw(f8, 3), rw(f8, 2), rw(f8, 1), rw(f8, 3)]
        cc.export(POSE_EXPORT, i8(*pose))(solve_detection.py_func)
        # The signature pose_covariance.py calls with: the sensor's image, the corners.
        for dtype, export in CLIPPED_EXPORTS.items():
            clip = [ro(from_dtype(dtype), 2), ro(f8, 2), f8]
            cc.export(export, i8(*clip))(clipped_near.py_func)
        # The signature search/roi.py calls with: inputs read-only, outputs fresh.
        proj: list[Any] = [ro(f8, 3), ro(f8, 3), ro(f8, 2), ro(f8, 2), ro(f8, 1)]
        proj += [ro(f8, 3), ro(f8, 1), ro(f8, 3), ro(f8, 2), ro(f8, 1), i8, f8]
        proj += [rw(f8, 3), rw(f8, 4), rw(i8, 1)]
        cc.export(PROJECTION_EXPORT, types.void(*proj))(project_markers.py_func)
        # The signatures pose_fusion.py calls with: each pose's R, t, covariance read-only.
        two = [ro(f8, 2), ro(f8, 1), ro(f8, 2)] * 2
        fused = [rw(f8, 2), rw(f8, 1), rw(f8, 2), rw(f8, 1)]
        cc.export(FUSION_EXPORTS[0], types.boolean(*two, *fused))(fuse_two.py_func)
        cc.export(FUSION_EXPORTS[1], f8(*two))(pose_mahalanobis2.py_func)
        # The signatures se3_filter.py calls with: the filter's own arrays, the
        # measurement read-only, the results fresh.
        state = [rw(f8, 3), rw(f8, 2), rw(f8, 3)]
        step = [rw(f8, 1), rw(f8, 1), rw(f8, 1), f8, rw(f8, 3), rw(f8, 3), rw(f8, 3)]
        cc.export(TRACKER_EXPORTS[0], types.void(*state, *step))(imm_predict.py_func)
        measured = [ro(f8, 2), ro(f8, 1), ro(f8, 2), rw(f8, 2), rw(f8, 3), rw(f8, 1), rw(f8, 1)]
        cc.export(TRACKER_EXPORTS[1], types.boolean(*state, *measured))(imm_innovation.py_func)
        update = [ro(f8, 2), ro(f8, 2), ro(f8, 3)]
        cc.export(TRACKER_EXPORTS[2], types.void(*state, *update))(imm_update.py_func)
        combined = [f8, f8, rw(f8, 1), rw(f8, 1), rw(f8, 2), rw(f8, 2)]
        cc.export(TRACKER_EXPORTS[3], types.void(*state, *combined))(imm_combine.py_func)
        # The signature ir_preprocess.py calls with: the image read-only, the result fresh.
        tone = [ro(types.uint16, 2), f8, f8, i8, rw(types.uint8, 2)]
        cc.export(TONE_EXPORT, types.void(*tone))(percentile_u16.py_func)
        # The signature backends/realsense/camera.py calls with: YUYV and table read-only.
        luma = [ro(types.uint8, 3), ro(types.uint8, 1), rw(types.uint8, 2)]
        cc.export(LUMA_EXPORT, types.void(*luma))(studio_luma.py_func)
        # The signature search/track.py calls with: image and quad read-only, means fresh.
        cells = [ro(types.uint8, 2), ro(f8, 2), i8, rw(f8, 2)]
        cc.export(CELLS_EXPORTS[0], types.boolean(*cells))(cell_means.py_func)
        match = [ro(f8, 2), ro(types.boolean, 2), f8]
        cc.export(CELLS_EXPORTS[1], types.boolean(*match))(cells_match.py_func)
        # The signatures search/predict.py calls with: the observations read-only.
        pose = [ro(f8, 2), ro(f8, 1)]
        ahead = [*pose, ro(f8, 2), *pose, ro(f8, 2), types.boolean, f8, f8, ro(f8, 1)]
        ahead += [ro(f8, 1), rw(f8, 2), rw(f8, 1), rw(f8, 2), rw(f8, 2)]
        cc.export(PREDICTOR_EXPORTS[0], types.boolean(*ahead))(extrapolate.py_func)
        miss = [*pose, *pose, *pose, f8, f8, rw(f8, 1)]
        cc.export(PREDICTOR_EXPORTS[1], types.void(*miss))(missed.py_func)
        cc.compile()
        built = _module_path(Path(tmp), name)
        if built is None:
            raise RuntimeError(f"numba.pycc wrote no module into {tmp}")
        target = where / built.name
        os.replace(built, target)
    for old in where.glob("retrocam_kernels_*.so"):
        if old != target:  # built for another key: never loaded again
            old.unlink(missing_ok=True)
    return target


_UNTRIED: Any = object()
_loaded: Any = _UNTRIED
_LOCK = threading.Lock()
