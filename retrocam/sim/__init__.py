"""Synthetic frames with ground truth: marker rendering, sensor presets and scenes.

This is the minimal generator behind the ``synthetic`` backend and the
recordings in ``fakes/``: exact geometry (any distortion model), simple
shading and noise. It models no material physics.
"""
