"""Tone mapping of 16-bit IR, saturation, and projector-dot suppression."""

from __future__ import annotations

import numpy as np
import pytest

from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig, StreamDetectorConfig
from retrocam.dictionary import load_dictionary
from retrocam.frames import MarkerTruth
from retrocam.ir_preprocess import (
    ToneMapConfig,
    dot_fraction,
    histogram_percentiles,
    suppress_dots,
    tone_map,
)
from retrocam.sim.imaging import render_ir
from retrocam.sim.scene import facing
from retrocam.sim.sensors import preset


def test_auto_passes_8_bit_through_and_stretches_16_bit() -> None:
    img8 = np.arange(256, dtype=np.uint8).reshape(16, 16)
    assert tone_map(img8) is img8
    img16 = np.linspace(1000, 3000, 100 * 100).astype(np.uint16).reshape(100, 100)
    out = tone_map(img16)
    assert out.dtype == np.uint8
    assert out.min() == 0
    assert out.max() == 255


def test_saturated_pixels_are_white_and_set_the_range() -> None:
    img = np.full((100, 100), 800, np.uint16)
    img[40:60, 40:60] = 65535  # saturated retroreflective bits
    img[45:55, 45:55] = 1300  # diffuse black bits, brighter than the background
    out = tone_map(img, ToneMapConfig(method="percentile"))
    assert np.all(out[40:45, 40:60] == 255)
    # The black bits stay dark next to the saturated white ones: contrast survives.
    assert int(out[50, 50]) < 20


def test_kinect_sdk_mapping_matches_its_formula() -> None:
    values = np.array([[0, 655, 15728, 30000, 65535]], np.uint16)
    out = tone_map(values, ToneMapConfig(method="kinect_sdk"))
    expected = np.clip(values / (65535 * 0.24), 0.01, 1.0) * 255
    assert np.abs(out.astype(float) - expected).max() <= 0.5 + 1e-9


def test_linear_and_gamma() -> None:
    values = np.array([[0, 16384, 32768, 65535]], np.uint16)
    lin = tone_map(values, ToneMapConfig(method="linear", max_value=32768))
    assert lin.tolist() == [[0, 128, 255, 255]]
    g = tone_map(values, ToneMapConfig(method="linear", max_value=65535, gamma=2.0))
    assert int(g[0, 1]) == round(np.sqrt(16384 / 65535) * 255)


def test_tone_map_config_rejects_a_reversed_range() -> None:
    with pytest.raises(ValueError, match="below"):
        ToneMapConfig(low_percentile=90, high_percentile=10)


def test_histogram_percentiles_agree_with_numpy(rng: np.random.Generator) -> None:
    img = rng.integers(0, 65535, (120, 90)).astype(np.uint16)
    got = histogram_percentiles(img, (1.0, 50.0, 99.99))
    want = np.percentile(img, [1.0, 50.0, 99.99], method="inverted_cdf")
    assert got == pytest.approx(tuple(float(w) for w in want))


@pytest.mark.parametrize("z", [0.45, 1.0, 2.0, 2.5])
def test_kinect_ir_markers_are_found_from_saturation_to_far(z: float) -> None:
    # 20000 * (1 m / z)^2 saturates below 0.55 m; at 2.5 m the marker is 22 px wide.
    p = preset("kinect2")
    truth = (MarkerTruth(7, facing((0.05, 0.02, z), yaw_deg=20), 0.15),)
    img = render_ir(p, truth, "DICT_4X4_50", np.random.default_rng(7))
    assert (img == 65535).any() == (z < 0.55)
    det = MarkerDetector(
        load_dictionary("DICT_4X4_50"), MarkersConfig(), StreamDetectorConfig(), "ir"
    )
    assert [d.id for d in det.detect_image(img, p.ir)] == [7]


def test_dots_are_removed_and_the_marker_kept() -> None:
    p = preset("d435")
    truth = (MarkerTruth(7, facing((0.0, 0.0, 1.0), yaw_deg=25), 0.15),)
    clean = render_ir(p, truth, "DICT_4X4_50", np.random.default_rng(0), emitter_on=False)
    dotted = render_ir(p, truth, "DICT_4X4_50", np.random.default_rng(0), emitter_on=True)
    # The dot statistic separates projector-on from projector-off frames by a wide margin.
    assert dot_fraction(clean) < 0.002
    assert dot_fraction(dotted) > 0.02
    assert dot_fraction(suppress_dots(dotted, 3)) < 0.002
    # Any memory layout of the same pixels gives the same statistic.
    for layout in (
        np.asfortranarray(dotted),
        dotted[:, ::-1][:, ::-1],
        np.pad(dotted, 2)[2:-2, 2:-2],
    ):
        assert dot_fraction(layout) == dot_fraction(dotted)
    det = MarkerDetector(
        load_dictionary("DICT_4X4_50"),
        MarkersConfig(),
        StreamDetectorConfig(suppress_dots=True),
        "ir",
    )
    assert [d.id for d in det.detect_image(dotted, p.ir, emitter_on=True)] == [7]


def _per_pixel(img: np.ndarray, cfg: ToneMapConfig) -> np.ndarray:
    """The documented mapping, pixel by pixel in float32."""
    data = img.astype(np.float32)
    full = 65535 if img.dtype == np.uint16 else 255
    if cfg.method == "kinect_sdk":
        unit = np.clip(data / (full * 0.24), 0.01, 1.0)
    elif cfg.method == "linear":
        unit = np.clip(data / float(cfg.max_value), 0.0, 1.0)
    else:
        lo, hi = histogram_percentiles(img, (cfg.low_percentile, cfg.high_percentile))
        hi = max(hi, lo + 1.0)
        unit = np.clip((data - lo) / (hi - lo), 0.0, 1.0)
        unit[img >= (cfg.saturation_value if full == 65535 else 255)] = 1.0
    if cfg.method != "kinect_sdk" and cfg.gamma != 1.0:
        unit = np.power(unit, 1.0 / cfg.gamma, dtype=np.float32)
    return (unit * 255.0 + 0.5).astype(np.uint8)


@pytest.mark.parametrize(
    "cfg",
    [
        ToneMapConfig(method="percentile"),
        ToneMapConfig(method="percentile", gamma=2.2, saturation_value=40000),
        ToneMapConfig(method="linear", max_value=30000, gamma=0.7),
        ToneMapConfig(method="kinect_sdk"),
    ],
    ids=["percentile", "percentile-gamma-saturation", "linear-gamma", "kinect_sdk"],
)
def test_each_method_maps_every_pixel_as_its_formula_says(
    cfg: ToneMapConfig, rng: np.random.Generator
) -> None:
    # The module docstring's formulas, in float32, at three ranges of 16-bit values
    # (saturated pixels included) and on 8-bit images: the same to the bit.
    for scale in (150.0, 3000.0, 9000.0):
        img16 = rng.gamma(2.0, scale, (60, 80)).clip(0, 65535).astype(np.uint16)
        img16[:4, :4] = 65535
        img8 = rng.integers(0, 256, (60, 80), dtype=np.uint8)
        for img in (img16, img8):
            got = tone_map(img, cfg)
            assert got.dtype == np.uint8
            assert np.array_equal(got, _per_pixel(img, cfg))


def test_the_compiled_16_bit_percentile_map_is_the_numpy_forms_to_the_bit(
    rng: np.random.Generator,
) -> None:
    from retrocam.ir_preprocess import _percentile

    truth = (MarkerTruth(7, facing((0.05, 0.0, 1.2), yaw_deg=20), 0.15),)
    ir = render_ir(preset("kinect2"), truth, "DICT_4X4_50", rng)
    assert ir.dtype == np.uint16 and ir.ndim == 2
    images = [
        ir,
        ir[::2, 1::3],  # a strided view: read as the values it shows
        rng.gamma(2.0, 3000.0, (97, 131)).clip(0, 65535).astype(np.uint16),
        np.full((20, 30), 1234, np.uint16),  # one value: a range of one level
        np.zeros((5, 7), np.uint16),
        np.full((4, 4), 65535, np.uint16),
    ]
    configs = [
        ToneMapConfig(method="percentile"),
        ToneMapConfig(method="auto", low_percentile=0.0, high_percentile=100.0),
        ToneMapConfig(method="percentile", low_percentile=37.5, high_percentile=38.0),
        ToneMapConfig(method="percentile", saturation_value=2000),
        ToneMapConfig(method="percentile", saturation_value=70000),
    ]
    for cfg in configs:
        for img in images:
            got = tone_map(img, cfg)
            want = _percentile(img, img.astype(np.float32), cfg)
            assert got.shape == img.shape and got.dtype == np.uint8
            assert np.array_equal(got, want), (cfg, img.shape)
    assert tone_map(ir).max() == 255 and tone_map(ir).min() == 0


def test_a_saturation_value_beyond_16_bits_saturates_nothing() -> None:
    from retrocam.ir_preprocess import _percentile

    img = np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000
    for value in (65536, 2**40, 2**63):
        cfg = ToneMapConfig(method="percentile", saturation_value=value)
        assert np.array_equal(tone_map(img, cfg), _percentile(img, img.astype(np.float32), cfg))
