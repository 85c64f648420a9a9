"""Pairing free-running streams by timestamp: skew, drops, jitter, bounded memory."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from retrocam.backends.pairing import FramePairer
from retrocam.camera_model import CameraModel
from retrocam.frames import Frame

CAM = CameraModel.pinhole(8, 6, 5.0)
PERIOD = 33_369_000  # the libfreenect2 OpenNI2 driver's frame step, in ns
COLOR_IMG = np.zeros((6, 8, 3), np.uint8)
IR_IMG = np.zeros((6, 8), np.uint16)


def color(stamp: int, seq: int) -> Frame:
    return Frame(COLOR_IMG, stamp, 0, seq, CAM)


def ir(stamp: int, seq: int) -> Frame:
    return Frame(IR_IMG, stamp, 0, seq, CAM)


def run(frames: list[tuple[int, str, Frame]], pairer: FramePairer) -> list[tuple[int, int]]:
    out = []
    for _, stream, frame in sorted(frames, key=lambda f: (f[0], f[1])):
        got = pairer.push(stream, frame)  # type: ignore[arg-type]
        if got:
            out.append((got[0].seq, got[1].seq))
    return out


@settings(max_examples=150)
@given(
    n=st.integers(5, 60),
    skew=st.floats(-0.4, 0.4),
    jitter=st.floats(0.0, 0.05),
    drop_color=st.sets(st.integers(0, 59), max_size=15),
    drop_ir=st.sets(st.integers(0, 59), max_size=15),
    seed=st.integers(0, 2**16),
)
def test_pairs_are_exactly_the_frames_both_streams_delivered(
    n: int, skew: float, jitter: float, drop_color: set[int], drop_ir: set[int], seed: int
) -> None:
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(n):
        t = k * PERIOD
        if k not in drop_color:
            frames.append((t, "color", color(t, k)))
        if k not in drop_ir:
            s = t + int((skew + rng.uniform(-jitter, jitter)) * PERIOD)
            frames.append((s, "ir", ir(s, k)))
    pairer = FramePairer(FramePairer.half_period_ns(1e9 / PERIOD))
    pairs = run(frames, pairer)
    both = [k for k in range(n) if k not in drop_color and k not in drop_ir]
    assert pairs == [(k, k) for k in both]
    st_ = pairer.stats
    assert st_.pairs == len(both)
    # Every frame is accounted for: paired, unpaired, or still waiting for a partner.
    assert len(both) + st_.unpaired_color + pairer.pending("color") == n - len(
        drop_color & set(range(n))
    )
    assert len(both) + st_.unpaired_ir + pairer.pending("ir") == n - len(drop_ir & set(range(n)))
    assert st_.max_abs_skew_ns <= pairer.tolerance_ns


def test_skew_beyond_tolerance_pairs_nothing_and_memory_stays_bounded() -> None:
    pairer = FramePairer(tolerance_ns=1_000_000, max_pending=4)
    for k in range(100):
        assert pairer.push("color", color(k * PERIOD, k)) is None
    assert pairer.pending("color") == 4
    assert pairer.stats.unpaired_color == 96
    # IR 10 ms late: beyond the 1 ms tolerance; waiting colour frames expire as IR moves on.
    for k in range(100):
        pairer.push("ir", ir(k * PERIOD + 10_000_000, k))
    assert pairer.stats.pairs == 0
    assert pairer.pending("color") + pairer.pending("ir") <= 8


def test_out_of_order_frames_are_dropped() -> None:
    pairer = FramePairer(tolerance_ns=PERIOD // 2)
    pairer.push("color", color(2 * PERIOD, 2))
    assert pairer.push("color", color(PERIOD, 1)) is None
    assert pairer.stats.unpaired_color == 1
    assert pairer.push("ir", ir(2 * PERIOD + 100, 2)) is not None


def test_reset_forgets_waiting_frames() -> None:
    pairer = FramePairer(tolerance_ns=PERIOD // 2)
    pairer.push("color", color(0, 0))
    pairer.reset()
    assert pairer.pending("color") == 0
    assert pairer.push("ir", ir(0, 0)) is None


def test_invalid_settings() -> None:
    with pytest.raises(ValueError, match="tolerance"):
        FramePairer(-1)
