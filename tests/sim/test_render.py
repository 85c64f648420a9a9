"""The ray-casting renderer puts markers exactly where the geometry says."""

from __future__ import annotations

import numpy as np
import pytest

from retrocam.camera_model import CameraModel
from retrocam.detect import marker_object_points
from retrocam.frames import MarkerTruth
from retrocam.geometry import Transform
from retrocam.sim.render import MarkerTexture, RayCaster, composite
from retrocam.sim.scene import default_scene, facing
from retrocam.sim.sensors import PRESETS, preset


def square_texture(size_m: float, texels: int = 16) -> MarkerTexture:
    """A black square of ``4 * texels`` texels with a white quiet zone of ``texels`` each way."""
    n = 6 * texels
    bits = np.ones((n, n), np.float32)
    bits[texels : 5 * texels, texels : 5 * texels] = 0.0
    return MarkerTexture(bits, size_m, size_m * 6 / 4)


@pytest.mark.parametrize(("z", "texels"), [(0.6, 16), (1.5, 8), (3.0, 4)])
def test_area_and_centroid_are_exact(z: float, texels: int) -> None:
    # Texel sizes are at most the pixel size here (texture magnified), as the imaging
    # code chooses them; minified textures alias (see imaging.texels_per_module).
    cam = CameraModel.pinhole(640, 480, 500.0)
    canvas = np.ones((480, 640), np.float32)
    T = facing((0.0123, 0.0077, z))
    box, bits, mask, _ = RayCaster(cam).marker_coverage(T, square_texture(0.15, texels))
    composite(canvas, box, bits, mask)
    dark = 1.0 - canvas
    side = 500.0 * 0.15 / z
    # Antialiased coverage integrates to the projected area within 0.1%. The dark
    # centroid sits on the projected centre within 0.1 px: a bilinear edge ramp one
    # texel wide, sampled at pixel centres, shifts it by up to 0.06 px (measured on a
    # 25 px square), a fraction of OpenCV's own 0.15-0.3 px corner bias on these
    # images; a half-pixel convention error or a mirrored texture would still fail.
    assert dark.sum() == pytest.approx(side**2, rel=1e-3)
    ys, xs = np.mgrid[0:480, 0:640]
    centre = cam.project(T.t[None])[0]
    assert (dark * xs).sum() / dark.sum() == pytest.approx(centre[0], abs=0.1)
    assert (dark * ys).sum() / dark.sum() == pytest.approx(centre[1], abs=0.1)


def test_distorted_cameras_place_corners_where_the_model_projects_them() -> None:
    cam = preset("kinect2").ir  # strong radial distortion
    T = facing((0.25, 0.15, 0.9), yaw_deg=20)
    caster = RayCaster(cam)
    corners = cam.project(T @ marker_object_points(0.15))
    box, _, _, depth = caster.marker_coverage(T, square_texture(0.15))
    x0, y0, x1, y1 = box
    assert np.all((corners >= [x0, y0]) & (corners <= [x1, y1]))
    # Depth at the pixel nearest the centre equals the centre's distance along z.
    c = cam.project(T.t[None])[0]
    assert depth[round(c[1]) - y0, round(c[0]) - x0] == pytest.approx(T.t[2], rel=2e-3)


def test_back_facing_and_outside_markers_are_not_drawn() -> None:
    cam = CameraModel.pinhole(320, 240, 300.0)
    caster = RayCaster(cam)
    away = Transform(np.eye(3), np.array([0.0, 0.0, 1.0]))  # its face points along +z, away
    assert caster.marker_coverage(away, square_texture(0.1)) is None
    outside = facing((5.0, 0.0, 1.0))
    assert caster.marker_coverage(outside, square_texture(0.1)) is None


@pytest.mark.parametrize("name", PRESETS)
def test_presets_are_consistent(name: str) -> None:
    p = preset(name)
    # The colour and IR cameras look the same way and sit a few centimetres apart.
    assert np.linalg.norm(p.T_color_ir.t) < 0.1
    assert np.degrees(np.arccos((np.trace(p.T_color_ir.R) - 1) / 2)) < 1.0
    with pytest.raises(ValueError, match="unknown sensor preset"):
        preset("kinect1")


def test_scene_moves_the_marker_between_its_poses() -> None:
    scene = default_scene()
    start = {m.id: m for m in scene.truth_at(0.0)}
    middle = {m.id: m for m in scene.truth_at(1.0)}
    assert isinstance(start[7], MarkerTruth)
    assert start[7].distance_m == pytest.approx(np.linalg.norm([0.06, 0.03, 0.6]))
    assert middle[7].distance_m == pytest.approx(np.linalg.norm([0.12, 0.06, 1.8]))
    assert start[23].T_color_marker.almost_equal(middle[23].T_color_marker)
