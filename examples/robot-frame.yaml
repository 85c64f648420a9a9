# Three D435s on one robot, with one pose per marker in base_link (docs/robot-frame.md).
# Mounts are T_parent_<camera>_link: metres, radians, x forward, y left, z up,
# measured to the colour sensor. Replace the serials with your cameras'.
cameras:
  front_left:
    backend: realsense
    serial: "000000000001"
    mount: {parent: base_link, xyz: [0.25, 0.12, 0.40], rpy: [0.0, 0.15, 0.30]}
  front_right:
    backend: realsense
    serial: "000000000002"
    mount: {parent: base_link, xyz: [0.25, -0.12, 0.40], rpy: [0.0, 0.15, -0.30]}
  mast:
    backend: realsense
    serial: "000000000003"
    frame_prefix: mast_cam_          # frames mast_cam_link, mast_cam_color_optical_frame, ...
    mount: {parent: mast_link, xyz: [0.05, 0.0, 0.10], q: [0.0, 0.3827, 0.0, 0.9239]}  # pitched 45 deg down
markers:
  dictionary: DICT_4X4_50
  size_m: 0.15
robot:
  output_frame: base_link
  transforms:                        # connects the mast camera's parent, mast_link, to base_link
    - {parent: base_link, child: mast_link, xyz: [0.0, 0.0, 1.10]}
  stamp_tolerance_ms: 16             # pairs of different cameras within 16 ms are one instant
  wait_ms: null                      # wait at most one frame interval for a camera that saw the marker
  gate_probability: 0.999            # cameras that disagree beyond this: the most certain one, flagged
outputs:
  - jsonl: {path: /var/lib/retrocam/poses.jsonl, append: true}   # pair lines and robot lines
  - zenoh: {ros2: rmw_zenoh}
