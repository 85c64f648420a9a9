"""The frame-id rule: realsense-ros's names with the camera's name as the prefix."""

from __future__ import annotations

import pytest

from retrocam.frame_ids import STREAMS, body_frame, link_frame, optical_frame


def test_frame_ids_follow_the_realsense_ros_pattern() -> None:
    assert STREAMS == ("color", "ir")
    assert optical_frame("front", "color") == "front_color_optical_frame"
    assert optical_frame("kinect", "ir") == "kinect_ir_optical_frame"
    assert body_frame("front", "ir") == "front_ir_frame"
    assert link_frame("front") == "front_link"


def test_a_stream_outside_the_vocabulary_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown stream 'infra1'"):
        optical_frame("front", "infra1")
    with pytest.raises(ValueError, match="unknown stream 'rgb'"):
        body_frame("front", "rgb")
