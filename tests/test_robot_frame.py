"""The robot frame: mounts in the configuration, the frame tree, poses and covariances moved into it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from retrocam.config import parse_config
from retrocam.errors import ConfigError
from retrocam.frame_ids import CameraFrames, frame_id_problem
from retrocam.geometry import Transform, pose_difference, pose_retract, rotation_angle
from retrocam.robot.config import MountConfig
from retrocam.robot.frames import T_BODY_OPTICAL, CameraPlacement, FrameTree
from retrocam.robot.transform import covariance_to_frame, pose_to_frame


def _config(cameras: dict, robot: dict | None = None):
    data: dict = {"cameras": cameras}
    if robot is not None:
        data["robot"] = robot
    return parse_config(data, "test", Path("."))


def _compose(edges, start: str, end: str) -> Transform:
    """T_start_end by walking the edges from ``start`` down to ``end`` (a path in a tree)."""
    children: dict[str, list] = {}
    for e in edges:
        children.setdefault(e.parent, []).append(e)

    def walk(frame: str, T: Transform) -> Transform | None:
        if frame == end:
            return T
        for e in children.get(frame, []):
            found = walk(e.child, T @ e.transform)
            if found is not None:
                return found
        return None

    found = walk(start, Transform.identity())
    assert found is not None, f"no path {start} -> {end}"
    return found


# -- frame ids ---------------------------------------------------------------------------------


def test_default_prefix_keeps_the_names_of_before() -> None:
    f = CameraFrames.of("front")
    assert f.fixed() == (
        "front_link",
        "front_color_frame",
        "front_color_optical_frame",
        "front_ir_frame",
        "front_ir_optical_frame",
    )
    assert f.marker(7) == "front_marker_7"
    g = CameraFrames.of("front", "robot1/cam_")
    assert g.color_optical == "robot1/cam_color_optical_frame"


@pytest.mark.parametrize("bad", ["", "/base_link", "base link", "9lives", "a\tb"])
def test_invalid_frame_ids_are_named(bad: str) -> None:
    assert frame_id_problem(bad) is not None


# -- configuration -----------------------------------------------------------------------------


def test_a_mount_with_rpy_is_parent_to_link() -> None:
    cfg = _config(
        {"a": {"backend": "synthetic", "mount": {"xyz": [0.2, 0.0, 0.5], "rpy": [0, 0.3, 1.0]}}}
    )
    tree = cfg.frame_tree()
    assert tree.output_frame == "base_link"
    T = tree.T_output_link("a")
    assert T is not None
    # URDF's rpy: R = Rz(yaw) Ry(pitch) Rx(roll), about fixed axes.
    c, s = np.cos(1.0), np.sin(1.0)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    c, s = np.cos(0.3), np.sin(0.3)
    ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    np.testing.assert_allclose(T.R, rz @ ry, atol=1e-12)
    np.testing.assert_allclose(T.t, [0.2, 0.0, 0.5])


def test_a_mount_with_a_quaternion_equals_the_same_rpy() -> None:
    q = Transform.from_euler_xyz((0.1, -0.2, 0.3)).quat
    a = MountConfig(rpy=(0.1, -0.2, 0.3)).transform
    b = MountConfig(q=tuple(float(v) for v in q)).transform
    assert a.almost_equal(b, atol_rad=1e-12)


@pytest.mark.parametrize(
    ("mount", "message"),
    [
        ({"q": [0, 0, 0, 2]}, "cameras.a.mount: q: a rotation is a unit quaternion"),
        ({"rpy": [0, 0, 0], "q": [0, 0, 0, 1]}, "rpy or as q, not both"),
        ({"xyz": [0, ".nan", 0]}, "cameras.a.mount.xyz[1]"),
        ({"xyz": [0, 0]}, "cameras.a.mount.xyz: expected a list of 3 values"),
        ({"parent": "/base_link"}, "no leading slash"),
        ({"parent": "base link"}, "no spaces"),
        ({"pos": [0, 0, 0]}, "cameras.a.mount.pos: unknown key"),
    ],
)
def test_bad_mounts_are_one_line_config_errors(mount: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")) as exc:
        _config({"a": {"backend": "synthetic", "mount": mount}})
    assert "\n" not in str(exc.value)


def test_colliding_frames_are_a_config_error() -> None:
    with pytest.raises(ConfigError, match="cameras.b.frame_prefix: frame 'x_link' is also camera"):
        _config(
            {
                "a": {"backend": "synthetic", "frame_prefix": "x_"},
                "b": {"backend": "synthetic", "frame_prefix": "x_"},
            }
        )
    with pytest.raises(ConfigError, match="cameras.a.frame_prefix: a frame prefix"):
        _config({"a": {"backend": "synthetic", "frame_prefix": "/a_"}})


def test_a_mount_on_another_frame_needs_its_edges() -> None:
    cams = {
        "a": {"backend": "synthetic", "mount": {"xyz": [0.1, 0, 0.3]}},
        "b": {"backend": "synthetic", "mount": {"parent": "mast_link", "xyz": [0, 0, 0.2]}},
    }
    with pytest.raises(ConfigError, match="robot.output_frame: the mounts lead to 2 separate"):
        _config(cams)
    with pytest.raises(ConfigError, match="cameras.b.mount.parent: 'mast_link' is not connected"):
        _config(cams, {"output_frame": "base_link"})
    cfg = _config(
        cams, {"transforms": [{"parent": "base_link", "child": "mast_link", "xyz": [0, 0, 1.0]}]}
    )
    T = cfg.frame_tree().T_output_link("b")
    assert T is not None
    np.testing.assert_allclose(T.t, [0, 0, 1.2])
    with pytest.raises(ConfigError, match="loop"):
        _config(
            cams,
            {
                "output_frame": "base_link",
                "transforms": [
                    {"parent": "mast_link", "child": "base_link"},
                    {"parent": "base_link", "child": "mast_link"},
                ],
            },
        )


def test_without_mounts_poses_stay_in_the_colour_optical_frame() -> None:
    tree = _config({"a": {"backend": "synthetic"}}).frame_tree()
    assert tree.output_frame is None
    assert not tree.mounted("a")
    assert tree.result_frame("a") == "a_color_optical_frame"
    assert tree.T_output_color_optical("a") is None


# -- the frame tree ----------------------------------------------------------------------------


def test_optical_rotation_is_rep103() -> None:
    # Optical z (forward) is body x, optical x (right) is body -y, optical y (down) is body -z.
    np.testing.assert_allclose(T_BODY_OPTICAL.R @ [0, 0, 1], [1, 0, 0])
    np.testing.assert_allclose(T_BODY_OPTICAL.R @ [1, 0, 0], [0, -1, 0])
    np.testing.assert_allclose(T_BODY_OPTICAL.R @ [0, 1, 0], [0, 0, -1])
    np.testing.assert_allclose(T_BODY_OPTICAL.quat, [-0.5, 0.5, -0.5, 0.5], atol=1e-12)


def test_static_edges_compose_to_the_mount_and_the_extrinsics() -> None:
    mount = MountConfig(xyz=(0.3, -0.1, 0.8), rpy=(0.05, 0.4, -0.7))
    tree = FrameTree.build({"a": CameraPlacement(CameraFrames.of("a"), mount)})
    T_color_ir = Transform.from_euler_xyz((0.01, -0.02, 0.005), (-0.052, 0.001, 0.002))
    edges = tree.static_edges("a", T_color_ir)
    assert [(e.parent, e.child) for e in edges] == [
        ("base_link", "a_link"),
        ("a_link", "a_color_frame"),
        ("a_color_frame", "a_color_optical_frame"),
        ("a_link", "a_ir_frame"),
        ("a_ir_frame", "a_ir_optical_frame"),
    ]
    T_co = _compose(edges, "base_link", "a_color_optical_frame")
    T_io = _compose(edges, "base_link", "a_ir_optical_frame")
    assert (T_co.inverse() @ T_io).almost_equal(T_color_ir, atol_m=1e-12, atol_rad=1e-12)
    assert _compose(edges, "base_link", "a_link").almost_equal(mount.transform)
    T_out = tree.T_output_color_optical("a")
    assert T_out is not None and T_out.almost_equal(T_co, atol_m=1e-12, atol_rad=1e-12)


# -- poses and covariances ---------------------------------------------------------------------


def _random_cov(rng: np.random.Generator) -> np.ndarray:
    # Translation sigmas of millimetres to centimetres, rotation of a fraction of a degree,
    # with correlations between all six (as PnP gives: depth couples with tilt).
    a = rng.normal(size=(6, 6)) * np.array([0.004, 0.004, 0.01, 0.004, 0.004, 0.002])[:, None]
    return a @ a.T + np.diag([1e-6] * 3 + [1e-6] * 3)


def test_covariance_transform_matches_monte_carlo() -> None:
    """The adjoint against 40000 sampled poses pushed through a mount.

    Each sample is a pose perturbed in the colour optical frame by N(0, cov) and
    moved into base_link; the sample covariance of their difference from the
    moved mean pose (in base_link's tangent) must match J cov J^T. With n = 40000
    the sample covariance's relative standard error is about sqrt(2/n) = 0.7 %;
    the tolerance of 4 % of each diagonal (and of sqrt(Cii Cjj) off it) also
    covers the small-angle nonlinearity at these sigmas.
    """
    rng = np.random.default_rng(7)
    A = Transform.from_euler_xyz((0.3, -1.1, 2.0), (1.5, -0.4, 0.9)) @ T_BODY_OPTICAL
    T = Transform.from_euler_xyz((2.8, 0.3, -0.4), (0.1, -0.05, 1.8))
    cov = _random_cov(rng)
    T_out, cov_out = pose_to_frame(A, T, cov)
    assert cov_out is not None
    d = rng.multivariate_normal(np.zeros(6), cov, size=40_000)
    diffs = np.array([pose_difference(T_out, A @ pose_retract(T, di)) for di in d])
    sample = np.cov(diffs.T)
    scale = np.sqrt(np.outer(np.diag(cov_out), np.diag(cov_out)))
    assert np.max(np.abs(sample - cov_out) / scale) < 0.04
    # The untransformed covariance is far off (the test can fail).
    assert np.max(np.abs(cov - cov_out) / scale) > 0.2


def test_covariance_none_stays_none_and_rotation_is_exact() -> None:
    A = Transform.from_euler_xyz((0.0, 0.0, np.pi / 2), (1.0, 0, 0))
    assert covariance_to_frame(A, None) is None
    cov = np.diag([1.0, 4.0, 9.0, 0.1, 0.2, 0.3])
    out = covariance_to_frame(A, cov)
    assert out is not None
    # A quarter turn about z swaps the x and y variances, of position and rotation alike.
    np.testing.assert_allclose(np.diag(out), [4.0, 1.0, 9.0, 0.2, 0.1, 0.3], atol=1e-12)
    T, _ = pose_to_frame(A, Transform(t=np.array([1.0, 0, 0])), cov)
    np.testing.assert_allclose(T.t, [1.0, 1.0, 0.0], atol=1e-12)
    assert rotation_angle(T.R, A.R) < 1e-12


# -- the command line --------------------------------------------------------------------------


def test_run_check_names_the_robot_frame(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from retrocam.cli.main import main

    path = tmp_path / "robot.yaml"
    path.write_text(
        "cameras:\n"
        "  left: {backend: synthetic, mount: {xyz: [0, 0.3, 0.4], rpy: [0, 0, -0.2]}}\n"
        "  right: {backend: synthetic, mount: {xyz: [0, -0.3, 0.4], rpy: [0, 0, 0.2]}}\n"
    )
    assert main(["run", "--check", "-c", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.endswith("outputs: stdout; robot frame: base_link (2 mounted))\n")


def test_run_check_reports_a_bad_mount_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from retrocam.cli.main import main

    path = tmp_path / "robot.yaml"
    path.write_text("cameras:\n  left: {backend: synthetic, mount: {parent: /base_link}}\n")
    assert main(["run", "--check", "-c", str(path)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "Traceback" not in err[0]
    assert "cameras.left.mount: parent: '/base_link': a frame id has no leading slash" in err[0]


def test_a_frame_prefix_renames_the_images_frames() -> None:
    """The daemon stamps a camera's images with its configured frames, as its TF tree names them."""
    from retrocam.daemon import Daemon
    from retrocam.outputs.base import Output

    class Collect(Output):
        def __init__(self) -> None:
            self.ids: list[tuple[str, str]] = []

        def write(self, result) -> None:  # type: ignore[no-untyped-def]
            self.ids.append((result.pair.color.frame_id, result.pair.ir.frame_id))

    cam = {"backend": "synthetic", "speed": 0, "frames": 2}
    cfg = _config({"a": {**cam, "frame_prefix": "robot1/cam_"}, "b": cam})
    out = Collect()
    assert Daemon(cfg, outputs=[out]).run() == 0
    assert sorted(set(out.ids)) == [
        ("b_color_optical_frame", "b_ir_optical_frame"),
        ("robot1/cam_color_optical_frame", "robot1/cam_ir_optical_frame"),
    ]
