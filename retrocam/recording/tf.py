"""Resolve transforms between frames from the messages on ``/tf_static`` and ``/tf``.

A bag holds a tree of ``T_parent_child`` edges (realsense-ros:
``camera_link`` -> ``camera_color_frame`` -> ``camera_color_optical_frame``,
and likewise for ``infra1``; kinect2_bridge: ``kinect2_rgb_optical_frame`` ->
``kinect2_ir_optical_frame``). ``TfGraph.lookup`` chains the edges between two
frames in either direction. Time is ignored: the camera transforms are
static, and the latest edge wins.
"""

from __future__ import annotations

from collections import deque

from ..geometry import Transform


class TfGraph:
    """An undirected graph of rigid transforms between named frames."""

    def __init__(self) -> None:
        self._edges: dict[str, dict[str, Transform]] = {}

    def add(self, parent: str, child: str, T_parent_child: Transform) -> None:
        """Record ``T_parent_child`` (and its inverse)."""
        self._edges.setdefault(parent, {})[child] = T_parent_child
        self._edges.setdefault(child, {})[parent] = T_parent_child.inverse()

    @property
    def frames(self) -> set[str]:
        """Every frame named so far."""
        return set(self._edges)

    def lookup(self, target: str, source: str) -> Transform | None:
        """``T_target_source`` (maps points in ``source`` into ``target``), or None when unconnected."""
        if target == source:
            return Transform()
        if target not in self._edges or source not in self._edges:
            return None
        # Breadth-first from the target; prev[f] = (frame one step nearer the target, T_prev_f).
        prev: dict[str, tuple[str, Transform]] = {}
        seen = {target}
        todo = deque([target])
        while todo:
            frame = todo.popleft()
            if frame == source:
                break
            for nxt, T_frame_nxt in self._edges[frame].items():
                if nxt not in seen:
                    seen.add(nxt)
                    prev[nxt] = (frame, T_frame_nxt)
                    todo.append(nxt)
        if source not in prev:
            return None
        T = Transform()
        frame = source
        while frame != target:
            parent, T_parent_frame = prev[frame]
            T = T_parent_frame @ T
            frame = parent
        return T
