"""The simulator's material, lighting and sensor models behave as specified."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from retrocam.ir_preprocess import dot_fraction
from retrocam.sim.experiment import Setup, marker_truth, render_pair
from retrocam.sim.materials import MATERIALS, spot_texture
from retrocam.sim.render import marker_texture
from retrocam.sim.sensors import preset


def marker_pixels(setup: Setup, distance: float, stream: str = "ir") -> np.ndarray:
    """The IR (or colour) pixels inside the marker's black square."""
    pair = render_pair(setup, distance)
    frame = pair.ir if stream == "ir" else pair.color
    truth = marker_truth(setup, distance)
    T = pair.T_color_ir.inverse() @ truth.T_color_marker if stream == "ir" else truth.T_color_marker
    h = truth.size_m / 2 * 0.9
    corners = T @ np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], float)
    px = frame.model.project(corners)
    x0, y0 = np.floor(px.min(axis=0)).astype(int)
    x1, y1 = np.ceil(px.max(axis=0)).astype(int)
    img = frame.image if frame.image.ndim == 2 else frame.image.mean(axis=2)
    return np.asarray(img[y0:y1, x0:x1], dtype=np.float64)


def test_retroreflection_falls_with_entrance_and_observation_angle() -> None:
    assert MATERIALS["paper"].retro(0, 0) == 0.0
    r1 = MATERIALS["retro1"]
    by_entrance = [r1.retro(e, 0.5) for e in (0, 10, 20, 30, 40, 45, 60)]
    assert all(a > b for a, b in itertools.pairwise(by_entrance[:-1]))
    assert by_entrance[-2] == 0.0 and by_entrance[-1] == 0.0  # past the prisms' acceptance
    by_observation = [r1.retro(0, o) for o in (0.0, 1.0, 2.0, 4.0)]
    assert all(a > b for a, b in itertools.pairwise(by_observation))
    # Glass beads accept wider angles than microprisms.
    assert MATERIALS["retro2"].retro(50, 0) > 0 == r1.retro(50, 0)


def test_glass_beads_fail_in_blotches_that_darken_the_white_bits() -> None:
    tex = marker_texture("DICT_4X4_50", 7, 0.15, 12)
    spot = spot_texture(tex, MATERIALS["retro2"].spot_fraction).bits == 0
    # Blotches, not salt and pepper: a spot texel's right neighbour is a spot far more
    # often than the 30% that independent texels would give.
    assert (spot[:, :-1] & spot[:, 1:]).sum() / spot[:, :-1].sum() > 0.6
    # In the Kinect's IR image they take a share of the white bits out of the bright class
    # (white bits cover about a quarter of the black square of marker 7).
    for z in (1.5, 2.0):
        bright = {}
        for name in ("retro1", "retro2"):
            px = marker_pixels(Setup("kinect2", name, "daylight"), z)
            bright[name] = float((px > 0.5 * np.percentile(px, 99)).mean())
        assert bright["retro2"] < 0.8 * bright["retro1"], (z, bright)


def test_kinect_ir_falls_with_distance_squared_and_saturates_on_foil_up_close() -> None:
    paper = Setup("kinect2", "paper", "daylight")
    peaks = [np.percentile(marker_pixels(paper, z), 95) for z in (0.8, 1.2, 1.8, 2.4)]
    assert all(a > b for a, b in itertools.pairwise(peaks))
    # Inverse square within 25% (blur and noise widen it at 2.4 m, where a module is 4 px).
    assert peaks[0] / peaks[2] == pytest.approx((1.8 / 0.8) ** 2, rel=0.25)
    foil = Setup("kinect2", "retro1", "daylight")
    assert marker_pixels(foil, 0.5).max() == 65535
    assert marker_pixels(paper, 2.0).max() < 65535


def test_the_kinect_ir_is_blind_to_ambient_light_and_the_d435_is_not() -> None:
    day = render_pair(Setup("kinect2", "paper", "daylight"), 1.0)
    room = render_pair(Setup("kinect2", "paper", "room"), 1.0)
    assert np.array_equal(day.ir.image, room.ir.image)
    d_day = render_pair(Setup("d435", "paper", "daylight", emitter=False), 1.0)
    d_room = render_pair(Setup("d435", "paper", "room", emitter=False), 1.0)
    # Auto exposure lifts the dark room by at most 8x gain, which is not enough.
    assert np.median(d_day.ir.image) > 3 * np.median(d_room.ir.image)


def test_the_projector_dots_appear_only_with_the_emitter_on() -> None:
    # In the dark room the dots dominate; in daylight the sun washes them out on the
    # background 3 m away, and without the emitter there are none in either light.
    on = render_pair(Setup("d435", "paper", "room", emitter=True), 1.0)
    assert dot_fraction(on.ir.image) > 0.01
    assert on.ir.metadata["emitter_on"] is True
    for light in ("room", "daylight"):
        off = render_pair(Setup("d435", "paper", light, emitter=False), 1.0)
        assert dot_fraction(off.ir.image) < 0.002
        assert off.ir.metadata["emitter_on"] is False
    day_on = render_pair(Setup("d435", "paper", "daylight", emitter=True), 1.0)
    assert dot_fraction(day_on.ir.image) < dot_fraction(on.ir.image)


def test_colour_in_the_dark_room_is_noisier() -> None:
    # Auto exposure brings both to about the same brightness; the dark room pays in gain.
    day = render_pair(Setup("kinect2", "paper", "daylight"), 1.0)
    room = render_pair(Setup("kinect2", "paper", "room"), 1.0)
    # A flat patch of background (top-left corner) shows the noise.
    patch_day = day.color.image[5:45, 5:45].astype(float)
    patch_room = room.color.image[5:45, 5:45].astype(float)
    assert patch_room.std() > 1.5 * patch_day.std()


def test_pairs_carry_ground_truth_on_the_rail() -> None:
    s = Setup("d435", "retro1", "daylight", tilt_deg=15)
    pair = render_pair(s, 1.25, 3)
    (truth,) = pair.truth
    assert truth.distance_m == pytest.approx(1.25)
    normal = truth.T_color_marker.R[:, 2]
    # The marker faces the camera, 15 degrees off the line of sight (pitch 30 - tilt 15).
    assert np.degrees(np.arccos(-normal[2])) == pytest.approx(15.0, abs=1e-6)
    assert pair.color.model.almost_equal(preset("d435").color)
