"""The robot's frame: camera mounts, poses in the output frame, one answer per marker across cameras."""
