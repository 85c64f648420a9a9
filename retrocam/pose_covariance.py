"""Covariance of a marker pose from its four corners: a corner-noise model and the PnP Jacobian.

The pose ``(R, t)`` of a square marker is fitted to its four detected corners
(8 numbers, 6 unknowns). Its covariance follows from two things:

- **How the corners err** (``CornerNoise``, measured in the image around each corner):

  - *Random* error, independent per corner and coordinate. An edge of contrast
    ``C`` (grey levels between the black and white sides) blurred to a Gaussian
    profile of width ``s`` px has its steepest slope ``C / (sqrt(2 pi) s)``, so
    a crossing read off that slope in pixel noise ``sigma_n`` errs by
    ``sqrt(2 pi) s sigma_n / C``. A corner ends two edges, each located from
    ``N`` samples (``edge_samples``: the profiles per edge of the ``edges``
    refinement, else the corner patch's width), and the end of a fitted line
    errs twice as much as its middle. So per coordinate::

        sigma_img = 2 sqrt(2 pi) s sigma_n / (C sqrt(N))

    ``sigma_n`` is the MAD of a second-difference high-pass over the corner
    patches (robust to the edges in them), ``C`` the 95th minus the 5th
    percentile of each patch, and ``s`` the width whose steepest two-pixel
    difference is the patch's 95th-percentile gradient ``g`` (``_edge_width``;
    ``C / (sqrt(2 pi) g)`` reads sharp edges half again too wide). In
    quadrature come what the image noise does not show: an edge position error
    per pixel of edge (``edge_px_error_px``: sampling, aliasing, compression),
    independent along the edge, which a corner inherits as
    ``2 edge_px_error_px / sqrt(side_px)``, and a floor (``random_floor_px``).
  - *Common* error: blur, thresholding and sub-pixel refinement move all four
    corners in or out together (OpenCV's corners sit a few tenths of a pixel
    inside a blurred square). This is not noise that averages out, and it is
    what makes a pose read long or short along the viewing ray. For OpenCV's
    refinements it scales with the edge width (``common_per_blur``). The
    ``edges`` refinement is unbiased under blur but moves every edge by the
    shift it measures on the marker's own bit boundaries (edge_shift.py); that
    measurement is made of the same halfway crossings as the corners, so its
    error is a fixed fraction of theirs (``common_per_random``), plus a floor.

- **What the fit's residuals say.** The summed squared reprojection residuals
  ``SSR`` (8 coordinates, 8 - 6 = 2 degrees of freedom) measure what the image
  prior missed, but two degrees of freedom alone say little. With the prior
  counted as ``nu0`` (``prior_dof``) degrees of freedom, the variance ``sigma^2``
  of the corners is unknown with a scaled inverse-chi-square distribution, and
  the pose error is Student-t with ``nu0 + 2`` dofs; the covariance of that
  predictive distribution scales the prior by::

      sigma^2 = sigma_prior^2 + SSR / nu0      (per coordinate, RMS over corners)

  which never goes below the image prior (a small residual by chance cannot
  make a pose look better than its image allows) and grows with a large one.
  The scale applies to the random and the common terms alike.

- **How the pose responds** (the Jacobian ``J``, 8x6, of the corner pixels with
  respect to ``(dt, dtheta)`` in the ``POSE_COVARIANCE`` convention,
  ``t = t_hat + dt``, ``R = Exp(dtheta) R_hat``). For a corner ``p = R X + t``
  in the camera frame, ``dp/d(dt) = I`` and ``dp/d(dtheta) = -[p - t]x``; the
  pinhole and the lens's local distortion Jacobian carry it into pixels. For a
  small square the columns for depth and tilt are nearly dependent, so those
  directions come out weak, as they are.

The fit is least squares on the corners, so its error is ``J+ e`` with
``J+ = (J^T J)^-1 J^T`` and the covariance is the sandwich::

    cov = k (J+ diag(sigma_i^2) J+^T + sigma_common^2 (J+ d)(J+ d)^T)

where ``d`` (8) moves every corner one pixel away from the marker's centre and
``k = sigma^2 / sigma_prior^2`` is the residuals' scale.

The constants (``MODELS``) are calibrated on simulated sequences with ground
truth: the mean normalised estimation error squared (NEES, 6 for a right
covariance) lies within [3, 12] per stream and per half-metre distance bin
from 0.5 m to 2.5 m for both sensor presets (tests/test_covariance.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from .camera_model import CameraModel
from .corners import PROFILES_PER_EDGE
from .corners.aot import clipped_kernel, kernel_input, read_only
from .geometry import FloatArray, Transform

_SQRT_2PI = math.sqrt(2.0 * math.pi)


@dataclass(frozen=True)
class CornerNoiseModel:
    """Constants of the corner-noise model (see the module docstring); calibrated in simulation.

    Attributes:
        edge_samples: pixels (or profiles) each edge is located from; None: the
            corner patch's width (OpenCV's window refinements).
        edge_px_error_px: an edge position error per pixel of edge length
            (sampling, aliasing, compression), independent along the edge, so
            that a corner inherits ``2 edge_px_error_px / sqrt(side_px)``.
        random_floor_px: added in quadrature to the random error.
        prior_dof: degrees of freedom the image prior counts for against the
            fit's 2 residual ones (``nu0``).
        common_per_blur: common in/out error per pixel of edge width.
        common_floor_px: added to the common error.
        common_per_random: common error per unit of the corners' random error
            (RMS over the four), for refinements that measure a common shift
            with the same kind of crossings as the corners themselves.
        min_noise_dn: floor of the measured image noise (8-bit quantisation).
        min_blur_px: floor of the measured edge width.
        clipped_px: where the sensor clips next to a corner (a retroreflective
            margin close to an IR camera), added in quadrature to the random
            error and to the common one: the edge is then read off the ramp below
            the clip, which on clipped test squares errs by 0.25-0.4 px and on
            renders of a saturated Kinect IR marker by up to 0.8 px, mostly
            towards black; the image's noise and contrast do not show it.
    """

    edge_samples: int | None = None
    edge_px_error_px: float = 0.3
    random_floor_px: float = 0.06
    prior_dof: float = 4.0
    common_per_blur: float = 0.25
    common_floor_px: float = 0.03
    min_noise_dn: float = 0.3
    min_blur_px: float = 0.4
    common_per_random: float = 0.0
    clipped_px: float = 0.5


#: The model for each corner refinement: OpenCV's move all corners in under blur, so
#: their common error grows with the edge width; ``edges`` (corners/) is unbiased
#: under blur, locates each edge from its profiles and moves all edges by a shift it
#: measures with the same crossings.
MODELS: dict[str, CornerNoiseModel] = {
    "edges": CornerNoiseModel(
        edge_samples=PROFILES_PER_EDGE,
        edge_px_error_px=0.09,
        random_floor_px=0.005,
        prior_dof=6.0,
        common_per_blur=0.0,
        common_floor_px=0.005,
        common_per_random=0.35,
    ),
}
DEFAULT_MODEL = CornerNoiseModel()


def model_for(refinement: str) -> CornerNoiseModel:
    """The corner-noise model of a corner refinement (``StreamDetectorConfig.refinement``)."""
    return MODELS.get(refinement, DEFAULT_MODEL)


@dataclass(frozen=True)
class CornerNoise:
    """Measured noise of one detection's four corners.

    Attributes:
        sigma_px: (4,) random error per corner and coordinate (the image prior).
        common_px: the common in/out error of all four corners.
        noise_dn: the image noise around the corners, grey levels.
        contrast_dn: (4,) white minus black level around each corner.
        blur_px: (4,) Gaussian width of the edges at each corner.
    """

    sigma_px: FloatArray
    common_px: float
    noise_dn: float
    contrast_dn: FloatArray
    blur_px: FloatArray


def _side_and_radius(corners: FloatArray) -> tuple[float, int]:
    """Mean side (px) of the quad ``corners`` (4, 2) and the corner patches' half-width.

    Plain floats: on four corners numpy's per-call cost is most of the work.
    """
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = corners.tolist()
    side = (
        math.sqrt((x1 - x0) ** 2 + (y1 - y0) ** 2)
        + math.sqrt((x2 - x1) ** 2 + (y2 - y1) ** 2)
        + math.sqrt((x3 - x2) ** 2 + (y3 - y2) ** 2)
        + math.sqrt((x0 - x3) ** 2 + (y0 - y3) ** 2)
    ) / 4.0
    return side, min(max(round(side / 10.0), 3), 8)


def _windows(shape: tuple[int, ...], corners: FloatArray, r: int) -> list[tuple[int, int]] | None:
    """Top-left ``(x, y)`` of the ``2r+1`` windows centred on the (rounded) corners,
    shifted inside the image at its border; None when the image is smaller than one."""
    h, w = shape[:2]
    n = 2 * r + 1
    if h < n or w < n:
        return None
    # round() and np.rint both round halves to even.
    return [
        (min(max(round(x) - r, 0), w - n), min(max(round(y) - r, 0), h - n))
        for x, y in corners.tolist()
    ]


def _patches(gray: NDArray[np.uint8], corners: FloatArray, r: int) -> NDArray[np.float32] | None:
    """(4, 2r+1, 2r+1) patches centred on the corners, shifted inside the image at its border."""
    at = _windows(gray.shape, corners, r)
    if at is None:
        return None
    n = 2 * r + 1
    return np.array([gray[y : y + n, x : x + n] for x, y in at], dtype=np.float32)


def _rank_index(count: int, fraction: float) -> int:
    """Where the element at ``fraction`` of ``count`` sorted ones sits."""
    return round(fraction * (count - 1))


def _rank(values: NDArray[np.float32], fraction: float) -> NDArray[np.float32]:
    """Per row of ``values`` (4, N), the element at ``fraction`` of the sorted row."""
    k = _rank_index(values.shape[1], fraction)
    return np.partition(values, k, axis=1)[:, k]


#: The steepest central difference ``(v[k+1] - v[k-1]) / 2`` across a step of contrast 1
#: blurred to a Gaussian profile of width ``s``, ``erf(1 / (s sqrt 2)) / 2``, tabulated for
#: ``s`` from 0.2 to 8 px; ``_edge_width`` inverts it.
_WIDTHS = np.geomspace(8.0, 0.2, 200)
_STEEPEST = np.array([0.5 * math.erf(1.0 / (w * math.sqrt(2.0))) for w in _WIDTHS])


def _edge_width(steepest: FloatArray) -> FloatArray:
    """Gaussian edge widths (px) from the steepest central differences per unit contrast.

    A difference over two pixels flattens a sharp edge's slope, so ``C / (sqrt(2 pi) g)``
    would read a 0.6 px edge as 0.9 px; this inverts the two-pixel difference exactly.
    """
    return np.asarray(np.interp(steepest, _STEEPEST, _WIDTHS), dtype=np.float64)


def corner_noise(
    gray: NDArray[np.uint8],
    corners_px: FloatArray,
    model: CornerNoiseModel = DEFAULT_MODEL,
    clipped: bool = False,
) -> CornerNoise:
    """The corner-noise prior of one detection, from the 8-bit image detection ran on.

    ``clipped``: the sensor's image clips next to the corners (``clipped_near``).
    """
    c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    side, r = _side_and_radius(c)
    p = _patches(gray, c, r)
    if p is None:
        contrast, blur, noise = np.ones(4), np.full(4, model.min_blur_px), model.min_noise_dn
    else:
        flat = p.reshape(4, -1)
        # Both ranks from one partition: each k-th element lands where sorting puts it.
        k05, k95 = _rank_index(flat.shape[1], 0.05), _rank_index(flat.shape[1], 0.95)
        ranked = np.partition(flat, (k05, k95), axis=1)
        contrast = np.maximum(ranked[:, k95] - ranked[:, k05], 1.0).astype(np.float64)
        gx = 0.5 * (p[:, 1:-1, 2:] - p[:, 1:-1, :-2])
        gy = 0.5 * (p[:, 2:, 1:-1] - p[:, :-2, 1:-1])
        g = _rank(np.hypot(gx, gy).reshape(4, -1), 0.95).astype(np.float64)
        blur = np.maximum(_edge_width(g / contrast), model.min_blur_px)
        # Separable [1 -2 1] x [1 -2 1]: zero on flat and linearly shaded patches.
        dx = p[:, :, 2:] - 2.0 * p[:, :, 1:-1] + p[:, :, :-2]
        hp = np.abs(dx[:, 2:] - 2.0 * dx[:, 1:-1] + dx[:, :-2]).reshape(-1)
        k = _rank_index(hp.shape[0], 0.5)
        mad = float(np.partition(hp, k)[k])
        noise = max(1.4826 * mad / 6.0, model.min_noise_dn)
    samples = model.edge_samples or 2 * r + 1
    sampling = 2.0 * model.edge_px_error_px / math.sqrt(max(side, 1.0))
    clip = model.clipped_px if clipped else 0.0
    # Per corner in plain floats (four values: numpy's per-call cost would be most of it),
    # in the order of the array expressions they replace, so rounding is the same.
    gain = 2.0 * noise * _SQRT_2PI
    root = math.sqrt(samples)
    sampling2, floor2, clip2 = sampling**2, model.random_floor_px**2, clip**2
    sigmas = []
    for b, con in zip(blur.tolist(), contrast.tolist(), strict=True):
        img = gain * b / (con * root)
        sigmas.append(math.sqrt(img * img + sampling2 + floor2 + clip2))
    sigma = np.array(sigmas)
    blurs = blur.tolist()
    mean_blur = (blurs[0] + blurs[1] + blurs[2] + blurs[3]) / 4.0
    sq = [v * v for v in sigmas]
    common = (
        model.common_per_blur * mean_blur
        + model.common_floor_px
        + model.common_per_random * math.sqrt((sq[0] + sq[1] + sq[2] + sq[3]) / 4.0)
    )
    common = math.hypot(common, clip)
    return CornerNoise(sigma, common, noise, contrast, blur)


#: What "clipped" is for each image type a sensor delivers: 99 % of its largest value.
_CLIP_LEVEL = {np.dtype(t): 0.99 * float(np.iinfo(t).max) for t in (np.uint8, np.uint16)}


def clipped_near(image: NDArray[np.generic], corners_px: FloatArray) -> bool:
    """Whether the sensor's image (8- or 16-bit) reaches its largest value by the corners.

    The patches are those ``corner_noise`` reads, in the image as delivered (before
    any tone map): a clipped margin is what makes the refinement read an edge off
    the ramp below the clip. Compiled (``corners/pose_kernels.clipped_near``, 18 -> 3.6
    us a detection); ``clipped_near_numpy`` is the same check in numpy, which also
    answers (raising, as Python's ``round`` does) for corners that are not finite.
    """
    img = np.asarray(image)
    top = _CLIP_LEVEL.get(img.dtype)
    if top is None or img.ndim != 2:
        return False
    if not img.flags.c_contiguous:  # the kernel would read a copy of the whole image
        return clipped_near_numpy(img, corners_px)
    c = kernel_input(np.asarray(corners_px, dtype=np.float64).reshape(4, 2), (4, 2))
    got = clipped_kernel(img.dtype)(read_only(img, img.dtype), c, top)
    return bool(got) if got >= 0 else clipped_near_numpy(img, c)


def clipped_near_numpy(image: NDArray[np.generic], corners_px: FloatArray) -> bool:
    """``clipped_near`` in numpy (its reference form)."""
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16) or img.ndim != 2:
        return False
    c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    _, r = _side_and_radius(c)
    at = _windows(img.shape, c, r)
    if at is None:
        return False
    n = 2 * r + 1
    top = 0.99 * float(np.iinfo(img.dtype).max)
    return any(float(img[y : y + n, x : x + n].max()) >= top for x, y in at)


def pixel_jacobian(
    T_cam_marker: Transform, object_points: FloatArray, camera: CameraModel
) -> FloatArray:
    """(8, 6) Jacobian of the corner pixels w.r.t. ``(dt, dtheta)`` (``POSE_COVARIANCE``)."""
    return pixel_jacobians((T_cam_marker,), object_points, camera)[0]


def pixel_jacobians(
    poses: tuple[Transform, ...] | list[Transform], object_points: FloatArray, camera: CameraModel
) -> FloatArray:
    """(n, 8, 6) Jacobians of ``pixel_jacobian`` for n poses of one marker at once.

    One detection has two pose solutions; computing their Jacobians together halves
    the numpy and OpenCV calls, which on 4x2 arrays are most of the cost.
    """
    n = len(poses)
    R = np.array([T.R for T in poses])  # (n, 3, 3)
    t = np.array([T.t for T in poses])  # (n, 3)
    a = np.matmul(object_points, R.transpose(0, 2, 1))  # R X: corners about the centre
    p = a + t[:, None, :]  # (n, 4, 3)
    z = p[:, :, 2]
    iz = 1.0 / z
    # Divided, not times 1/z: the lens's forward differences below amplify the last bit
    # of the rays by 1/eps.
    xz, yz = p[:, :, 0] / z, p[:, :, 1] / z
    if camera.is_rectified:
        lens = np.broadcast_to(camera.K[:2, :2], (n, 4, 2, 2))
    else:
        # The lens's local 2x2 Jacobian at each corner, by forward differences.
        eps = 1e-6
        rays = np.ones((n, 3, 4, 3))
        rays[:, :, :, 0] = xz[:, None, :]
        rays[:, :, :, 1] = yz[:, None, :]
        rays[:, 1, :, 0] += eps
        rays[:, 2, :, 1] += eps
        px = camera.project(rays.reshape(-1, 3)).reshape(n, 3, 4, 2)
        lens = (px[:, 1:] - px[:, :1]).transpose(0, 2, 3, 1) / eps  # (n, 4, 2, 2)
    # d pixel / d point: the lens times d(x/z, y/z)/dp = [[1, 0, -x/z], [0, 1, -y/z]] / z.
    J = np.empty((n, 4, 2, 6))
    B = J[..., :3]
    B[..., :2] = lens * iz[:, :, None, None]
    B[..., 2] = -(lens[..., 0] * xz[:, :, None] + lens[..., 1] * yz[:, :, None]) * iz[:, :, None]
    # d(Exp(w) a)/dw at w = 0 is -[a]x (a = R X, the corner relative to the centre), and
    # a row b of B times -[a]x is a x b.
    a0, a1, a2 = a[:, :, None, 0], a[:, :, None, 1], a[:, :, None, 2]
    b0, b1, b2 = B[..., 0], B[..., 1], B[..., 2]
    J[..., 3] = a1 * b2 - a2 * b1
    J[..., 4] = a2 * b0 - a0 * b2
    J[..., 5] = a0 * b1 - a1 * b0
    return J.reshape(n, 8, 6)


def pose_covariance(
    T_cam_marker: Transform,
    object_points: FloatArray,
    corners_px: FloatArray,
    camera: CameraModel,
    noise: CornerNoise,
    reproj_px: float,
    model: CornerNoiseModel = DEFAULT_MODEL,
) -> FloatArray | None:
    """6x6 covariance (``POSE_COVARIANCE``) of one pose solution; None when degenerate."""
    return pose_covariances(
        (T_cam_marker,), (reproj_px,), object_points, corners_px, camera, noise, model
    )[0]


def pose_covariances(
    poses: tuple[Transform, ...] | list[Transform],
    reprojs_px: tuple[float, ...] | list[float],
    object_points: FloatArray,
    corners_px: FloatArray,
    camera: CameraModel,
    noise: CornerNoise,
    model: CornerNoiseModel = DEFAULT_MODEL,
) -> list[FloatArray | None]:
    """``pose_covariance`` of several pose solutions of one detection, computed together."""
    J = pixel_jacobians(poses, object_points, camera)
    Jt = J.transpose(0, 2, 1)
    try:
        pinv = np.linalg.solve(np.matmul(Jt, J), Jt)  # (n, 6, 8)
    except np.linalg.LinAlgError:
        if len(poses) == 1:
            return [None]
        # One of them is degenerate: each on its own, so that the others still get theirs.
        return [
            pose_covariances((T,), (e,), object_points, corners_px, camera, noise, model)[0]
            for T, e in zip(poses, reprojs_px, strict=True)
        ]
    # The per-corner and per-solution numbers in plain floats, in the order numpy's
    # array expressions would take them (the same rounding).
    sq = [v * v for v in noise.sigma_px.tolist()]
    prior = (sq[0] + sq[1] + sq[2] + sq[3]) / 4.0
    if not prior > 0.0:  # no image prior (a model without floors on a flawless image)
        return [None] * len(poses)
    # Summed squared residuals of 8 coordinates, 4 reproj^2.
    scale = [(prior + 4.0 * e**2 / model.prior_dof) / prior for e in reprojs_px]
    var = np.array([[v * k for v in sq for _ in (0, 1)] for k in scale])  # (n, 8)
    # Unit vectors from the marker's centre to its corners.
    pts = np.asarray(corners_px, dtype=np.float64).reshape(4, 2).tolist()
    cx = (pts[0][0] + pts[1][0] + pts[2][0] + pts[3][0]) / 4.0
    cy = (pts[0][1] + pts[1][1] + pts[2][1] + pts[3][1]) / 4.0
    out: list[float] = []
    for x, y in pts:
        dx, dy = x - cx, y - cy
        length = math.sqrt(dx * dx + dy * dy)
        if length == 0.0:  # a corner on the centre: no quad, no in/out direction
            return [None] * len(poses)
        out += (dx / length, dy / length)
    v = np.matmul(pinv, np.array(out))  # (n, 6)
    common = np.array([k * noise.common_px**2 for k in scale])
    cov = np.matmul(pinv * var[:, None, :], pinv.transpose(0, 2, 1))
    cov += common[:, None, None] * (v[:, :, None] * v[:, None, :])
    cov = 0.5 * (cov + cov.transpose(0, 2, 1))
    finite = np.isfinite(cov).all(axis=(1, 2)).tolist()
    return [cov[i] if ok else None for i, ok in enumerate(finite)]


def rotate_covariance(cov: FloatArray, R_ab: FloatArray) -> FloatArray:
    """``cov`` of a pose moved into another frame by the rotation ``R_ab``: blockdiag(R, R)."""
    B = np.zeros((6, 6))
    B[:3, :3] = R_ab
    B[3:, 3:] = R_ab
    return B @ cov @ B.T


class _Solution(Protocol):
    """What ``with_covariances`` needs of a pose solution (``detect.PoseCandidate``)."""

    @property
    def T_cam_marker(self) -> Transform: ...  # noqa: N802
    @property
    def reproj_px(self) -> float: ...
    @property
    def cov(self) -> FloatArray | None: ...


S = TypeVar("S", bound=_Solution)


def with_covariances(
    solutions: tuple[S, ...],
    gray: NDArray[np.uint8],
    corners_px: FloatArray,
    object_points: FloatArray,
    camera: CameraModel,
    model: CornerNoiseModel = DEFAULT_MODEL,
    clipped: bool = False,
) -> tuple[S, ...]:
    """``solutions`` (pose candidates of one detection), each with its covariance attached.

    ``clipped``: the sensor's image clips next to the corners (``clipped_near``).
    """
    if not solutions:
        return solutions
    noise = corner_noise(gray, corners_px, model, clipped)
    covs = pose_covariances(
        [s.T_cam_marker for s in solutions],
        [s.reproj_px for s in solutions],
        object_points,
        corners_px,
        camera,
        noise,
        model,
    )
    return tuple(
        replace(s, cov=cov)  # type: ignore[type-var]
        for s, cov in zip(solutions, covs, strict=True)
    )
