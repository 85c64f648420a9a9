"""The robot's frame tree: each camera's static edges, and where its poses go in the output frame.

Per camera (frames from ``frame_ids.CameraFrames``) the tree has these edges,
parent -> child, each a ``T_parent_child``:

- ``<mount.parent> -> <prefix>link``: the camera's ``mount`` (REP 103 body axes);
- ``<prefix>link -> <prefix>color_frame``: the identity. retrocam's camera link
  sits *at the colour sensor*, with body axes (x forward, y left, z up), because
  the colour optical frame is where every pose is computed and the only sensor
  every backend reports a calibration for. (realsense-ros puts ``camera_link``
  at the depth sensor instead; a user mounting a D435 by its screw hole measures
  to the colour sensor, 15 mm to the right of the hole on a D435 seen from behind.)
- ``<prefix>color_frame -> <prefix>color_optical_frame``: ``T_BODY_OPTICAL``, the fixed
  REP 103 rotation from body axes to optical axes (x right, y down, z forward);
- ``<prefix>link -> <prefix>ir_frame``: the IR sensor in body axes,
  ``T_BODY_OPTICAL @ T_color_ir @ T_BODY_OPTICAL^-1`` (the pair's extrinsics);
- ``<prefix>ir_frame -> <prefix>ir_optical_frame``: ``T_BODY_OPTICAL`` again.

``robot.transforms`` adds edges between robot frames. Every frame has at most
one parent; the tree's root of a mounted camera is found by walking up. The
*output frame* is ``robot.output_frame`` or, when unset, the one root all the
mounts lead to (``base_link`` for the default parent). Every mounted camera
must be connected to the output frame; a camera without a mount is not in the
tree, and its robot-frame poses stay in its own colour optical frame.

Which of these a consumer publishes: ``static_edges(camera, T_color_ir)`` gives
one camera's five edges (for ``/tf_static``), ``robot_edges()`` the configured
extra ones, and ``T_output_color_optical(camera)`` the composed transform that
``transform.py`` applies to poses.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..frame_ids import CameraFrames
from ..geometry import Transform
from .config import MountConfig, RobotConfig

#: ``T_body_optical``: optical axes (x right, y down, z forward) in body axes (x forward,
#: y left, z up). Its columns are the optical axes: x_opt = -y_body, y_opt = -z_body,
#: z_opt = x_body. As a quaternion (x, y, z, w): (-0.5, 0.5, -0.5, 0.5).
T_BODY_OPTICAL = Transform(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))


@dataclass(frozen=True, eq=False)
class StaticEdge:
    """One static edge of the frame tree: ``transform`` is ``T_parent_child``."""

    parent: str
    child: str
    transform: Transform


@dataclass(frozen=True)
class CameraPlacement:
    """A camera as the frame tree sees it: its frames and its mount (None: not mounted)."""

    frames: CameraFrames
    mount: MountConfig | None = None


def camera_edges(frames: CameraFrames, T_color_ir: Transform) -> list[StaticEdge]:
    """The four edges inside a camera, from its link to both optical frames (see the docstring)."""
    T_link_ir = T_BODY_OPTICAL @ T_color_ir @ T_BODY_OPTICAL.inverse()
    return [
        StaticEdge(frames.link, frames.color_frame, Transform.identity()),
        StaticEdge(frames.color_frame, frames.color_optical, T_BODY_OPTICAL),
        StaticEdge(frames.link, frames.ir_frame, T_link_ir),
        StaticEdge(frames.ir_frame, frames.ir_optical, T_BODY_OPTICAL),
    ]


class FrameTree:
    """The static frames of the robot and its cameras; see the module docstring.

    Build it with ``FrameTree.build`` (which checks it, raising ``ConfigError``);
    it is immutable afterwards and safe to share between threads.
    """

    def __init__(
        self,
        cameras: dict[str, CameraPlacement],
        parents: dict[str, tuple[str, Transform]],
        extra: tuple[StaticEdge, ...],
        output_frame: str | None,
    ) -> None:
        self._cameras = cameras
        self._parents = parents
        self._extra = extra
        #: The frame robot-frame poses are given in; None when no camera is mounted.
        self.output_frame = output_frame
        self._T_out_link: dict[str, Transform] = {}
        if output_frame is not None:
            T_root_out = self._to_root(output_frame)[1]
            for name, cam in cameras.items():
                if cam.mount is not None:
                    T_root_link = self._to_root(cam.frames.link)[1]
                    self._T_out_link[name] = T_root_out.inverse() @ T_root_link

    # -- building -----------------------------------------------------------------------------

    @classmethod
    def build(
        cls, cameras: dict[str, CameraPlacement], robot: RobotConfig | None = None
    ) -> FrameTree:
        """Check and build the tree of ``cameras`` (by name) and ``robot``'s extra transforms.

        Raises:
            ConfigError: two cameras' frames collide, a frame has two parents, the
                edges form a loop, or a mounted camera is not connected to the output frame.
        """
        robot = robot or RobotConfig()
        owner: dict[str, str] = {}
        for name, cam in cameras.items():
            for frame in cam.frames.fixed():
                if frame in owner:
                    msg = (
                        f"cameras.{name}.frame_prefix: frame {frame!r} is also camera "
                        f"{owner[frame]!r}'s; give one of them another frame_prefix"
                    )
                    raise ConfigError(msg)
                owner[frame] = name
        parents: dict[str, tuple[str, Transform]] = {}
        for name, cam in cameras.items():
            if cam.mount is not None:
                parent = cam.mount.parent
                if parent in owner and owner[parent] == name:
                    msg = f"cameras.{name}.mount.parent: {parent!r} is this camera's own frame"
                    raise ConfigError(msg)
                if parent in owner and parent != cameras[owner[parent]].frames.link:
                    # Only a camera's link has a configured place; its other frames hang
                    # off the link by the sensor's own geometry.
                    other = cameras[owner[parent]].frames.link
                    msg = (
                        f"cameras.{name}.mount.parent: {parent!r} is inside camera "
                        f"{owner[parent]!r}; mount on its link, {other!r}, or on a robot frame"
                    )
                    raise ConfigError(msg)
                parents[cam.frames.link] = (parent, cam.mount.transform)
        extra = []
        for i, edge in enumerate(robot.transforms):
            where = f"robot.transforms[{i}].child"
            if edge.child in owner:
                msg = (
                    f"{where}: {edge.child!r} is camera {owner[edge.child]!r}'s frame; "
                    "place a camera with its mount"
                )
                raise ConfigError(msg)
            if edge.child in parents:
                msg = f"{where}: {edge.child!r} has a parent already ({parents[edge.child][0]!r})"
                raise ConfigError(msg)
            parents[edge.child] = (edge.parent, edge.transform)
            extra.append(StaticEdge(edge.parent, edge.child, edge.transform))
        tree = cls(cameras, parents, tuple(extra), None)
        mounted = [n for n, c in cameras.items() if c.mount is not None]
        for i, edge in enumerate(robot.transforms):
            try:
                tree._to_root(edge.child)
            except ConfigError as e:
                raise ConfigError(f"robot.transforms[{i}]: {e}") from None
        roots = {}
        for n in mounted:
            try:
                roots[n] = tree._to_root(cameras[n].frames.link)[0]
            except ConfigError as e:
                raise ConfigError(f"cameras.{n}.mount.parent: {e}") from None
        output = robot.output_frame
        if output is not None and output in owner:
            msg = (
                f"robot.output_frame: {output!r} is camera {owner[output]!r}'s frame; poses "
                "in the robot frame are given in a robot frame (base_link, or one of "
                "robot.transforms), and an unmounted camera's stay in its optical frame"
            )
            raise ConfigError(msg)
        if output is not None and not mounted and robot.enabled:
            msg = (
                f"robot.output_frame: {output!r} is set but no enabled camera has a mount, so "
                "no pose could be given in it; give the cameras a mount"
            )
            raise ConfigError(msg)
        if output is None and mounted:
            distinct = sorted(set(roots.values()))
            if len(distinct) > 1:
                msg = (
                    f"robot.output_frame: the mounts lead to {len(distinct)} separate frames "
                    f"({', '.join(distinct)}); connect them with robot.transforms or set "
                    "robot.output_frame"
                )
                raise ConfigError(msg)
            output = distinct[0]
        if output is not None and mounted:
            out_root = tree._to_root(output)[0]
            for name in mounted:
                if roots[name] != out_root:
                    msg = (
                        f"cameras.{name}.mount.parent: {cameras[name].mount.parent!r} "  # type: ignore[union-attr]
                        f"is not connected to the output frame {output!r}; add the edges "
                        "between them to robot.transforms"
                    )
                    raise ConfigError(msg)
        return cls(cameras, parents, tuple(extra), output if mounted else None)

    def _to_root(self, frame: str) -> tuple[str, Transform]:
        """The root above ``frame`` and ``T_root_frame``; a loop is a ``ConfigError``."""
        T = Transform.identity()
        seen = [frame]
        while frame in self._parents:
            parent, T_parent_child = self._parents[frame]
            T = T_parent_child @ T
            if parent in seen:
                msg = (
                    f"the mounts and robot.transforms form a loop ({' -> '.join([*seen, parent])})"
                )
                raise ConfigError(msg)
            seen.append(parent)
            frame = parent
        return frame, T

    # -- queries ------------------------------------------------------------------------------

    @property
    def cameras(self) -> tuple[str, ...]:
        """The cameras of the tree, by name."""
        return tuple(self._cameras)

    def frames(self, camera: str) -> CameraFrames:
        """The frame ids of ``camera``."""
        return self._cameras[camera].frames

    def mount(self, camera: str) -> MountConfig | None:
        """The mount of ``camera``, None when it has none."""
        return self._cameras[camera].mount

    def mounted(self, camera: str) -> bool:
        """True when ``camera`` has a mount (its poses go into the output frame)."""
        return camera in self._T_out_link

    def result_frame(self, camera: str) -> str:
        """The frame of ``camera``'s robot-frame poses: the output frame, or its colour optical frame."""
        if self.mounted(camera) and self.output_frame is not None:
            return self.output_frame
        return self._cameras[camera].frames.color_optical

    def T_output_link(self, camera: str) -> Transform | None:  # noqa: N802 (T_a_b naming)
        """``T_output_<prefix>link`` (mount and extra edges composed), None when not mounted."""
        return self._T_out_link.get(camera)

    def T_output_color_optical(self, camera: str) -> Transform | None:  # noqa: N802
        """``T_output_<prefix>color_optical_frame``, None when ``camera`` is not mounted."""
        T = self._T_out_link.get(camera)
        return None if T is None else T @ T_BODY_OPTICAL

    def static_edges(self, camera: str, T_color_ir: Transform) -> list[StaticEdge]:
        """``camera``'s static edges: its mount (when it has one), then the four inside it.

        ``T_color_ir`` is the pair's extrinsics (``FramePair.T_color_ir``): the IR
        frames are placed from it, so call again when a camera's calibration changes.
        """
        cam = self._cameras[camera]
        edges = []
        if cam.mount is not None:
            edges.append(StaticEdge(cam.mount.parent, cam.frames.link, cam.mount.transform))
        return edges + camera_edges(cam.frames, T_color_ir)

    def robot_edges(self) -> list[StaticEdge]:
        """The configured ``robot.transforms``, as edges."""
        return list(self._extra)

    def all_edges(self, extrinsics: dict[str, Transform]) -> Iterable[StaticEdge]:
        """Every edge: the robot's, then each camera's with its ``T_color_ir`` from ``extrinsics``.

        A camera missing from ``extrinsics`` contributes only its mount (its IR
        frames are placed once its first pair tells the extrinsics).
        """
        yield from self._extra
        for name, cam in self._cameras.items():
            if name in extrinsics:
                yield from self.static_edges(name, extrinsics[name])
            elif cam.mount is not None:
                yield StaticEdge(cam.mount.parent, cam.frames.link, cam.mount.transform)
