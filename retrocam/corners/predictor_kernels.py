"""The search's predictor, its per-marker steps compiled: ``search/predict.py``.

``Predictor`` keeps each marker's recent fused poses and, for every pair,
extrapolates them to the pair's stamp (``extrapolate``) and measures how far
each new pose lay from the constant-velocity prediction of the two before it
(``missed``). Both are a few 3x3 and 6x6 operations and a rotation's ``Log``
and ``Exp``; on numpy and Python's per-call costs they came to 90-95 us and
55 us a marker on one thread, in every pair. Here each is one call, which
keeps the interpreter lock in the module built ahead of time
(``retrocam/small_arrays.py`` says why that matters beside busy threads).

The arithmetic is ``predict.py``'s, in the same order of operations, with
SO(3)'s ``Exp`` and ``Log`` of ``tracker_kernels.py`` (the closed forms of
``stages/se3_filter.py``). ``tests/test_predict_kernels.py`` holds both to
the numpy forms they replace.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit
from .tracker_kernels import _exp_into, _log_into, _product


@jit
def _on(x, dt, span, ratio):  # type: ignore[no-untyped-def]
    """``x`` over ``span`` carried over ``dt``: ``x * (dt / span)`` (``ratio``, as
    ``_missed`` has it) or ``x / span * dt`` (as ``_extrapolate`` has it)."""
    return x * (dt / span) if ratio else x / span * dt


@jit
def _stepped(R_ref, t_ref, R_other, t_other, dt, span, ratio, R, t):  # type: ignore[no-untyped-def]
    """``R``, ``t``: the pose ``ref`` carried on over ``dt`` at the constant velocity it
    showed over ``span`` since ``other``: ``ref.t + (ref.t - other.t)`` and
    ``Exp(Log(R_ref R_other^T)) R_ref``, each difference scaled by ``_on``."""
    rel = np.empty((3, 3))
    _product(R_ref, R_other, rel, True)
    w = np.empty(3)
    _log_into(rel, w, 0)
    turn = np.empty((3, 3))
    _exp_into(
        _on(w[0], dt, span, ratio), _on(w[1], dt, span, ratio), _on(w[2], dt, span, ratio), turn
    )
    _product(turn, R_ref, R, False)
    for i in range(3):
        t[i] = t_ref[i] + _on(t_ref[i] - t_other[i], dt, span, ratio)


@jit
def extrapolate(  # type: ignore[no-untyped-def]
    R_ref, t_ref, C_ref, R_other, t_other, C_other, two, dt, span, miss, prior, R, t, C, C_motion
):
    """``Predictor._extrapolate``: the pose ``ref`` (R, t, 6x6 covariance) predicted over
    ``dt`` seconds into ``R``, ``t`` and ``C``.

    With ``two``, at the velocity ``ref`` showed over ``span`` seconds since ``other``,
    its covariance grown by ``(dt / span)^2`` times both observations'; else ``ref`` as
    it is, with the prior speeds ``prior[0]`` (m/s) and ``prior[1]`` (rad/s) over ``dt``.
    Either way the prior accelerations ``prior[2]`` and ``prior[3]`` over ``dt^2 / 2``.
    ``miss`` holds ``ref``'s and ``other``'s misses (linear, angular; NaN where an
    observation has none). Returns True when ``C_motion`` was written: with ``two`` and
    both misses, the covariance before the prior accelerations, with the larger of the
    two misses carried over the step in their place."""
    for i in range(6):
        for j in range(6):
            C[i, j] = C_ref[i, j]
    motion = False
    if two:
        _stepped(R_ref, t_ref, R_other, t_other, dt, span, False, R, t)
        grow = (dt / span) ** 2
        for i in range(6):
            for j in range(6):
                C[i, j] += grow * (C_ref[i, j] + C_other[i, j])
        if not (math.isnan(miss[0]) or math.isnan(miss[2])):
            reach = abs(dt) * (abs(dt) + abs(span)) / 2.0
            lin = max(miss[0], miss[2]) * reach
            ang = max(miss[1], miss[3]) * reach
            for i in range(6):
                for j in range(6):
                    C_motion[i, j] = C[i, j]
            for i in range(3):
                C_motion[i, i] += lin**2
                C_motion[i + 3, i + 3] += ang**2
            motion = True
    else:
        for i in range(3):
            for j in range(3):
                R[i, j] = R_ref[i, j]
            t[i] = t_ref[i]
        for i in range(3):
            C[i, i] += (prior[0] * dt) ** 2
            C[i + 3, i + 3] += (prior[1] * dt) ** 2
    half = dt * dt / 2.0
    for i in range(3):
        C[i, i] += (prior[2] * half) ** 2
        C[i + 3, i + 3] += (prior[3] * half) ** 2
    return motion


@jit
def missed(R_obs, t_obs, R_ref, t_ref, R_other, t_other, dt, span, out):  # type: ignore[no-untyped-def]
    """``predict._missed``: how far ``obs`` lies from ``ref`` carried on over ``dt`` at the
    velocity it showed over ``span`` since ``other``, as the constant accelerations that
    would have made that miss (``out``: m/s^2, rad/s^2)."""
    R = np.empty((3, 3))
    t = np.empty(3)
    _stepped(R_ref, t_ref, R_other, t_other, dt, span, True, R, t)
    scale = 2.0 / (dt * (dt + span))
    gap = 0.0
    for i in range(3):
        gap += (t_obs[i] - t[i]) ** 2
    rel = np.empty((3, 3))
    _product(R_obs, R, rel, True)
    w = np.empty(3)
    _log_into(rel, w, 0)
    out[0] = math.sqrt(gap) * scale
    out[1] = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) * scale
