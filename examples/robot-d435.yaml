# A robot with one RealSense D435: clean IR (projector off), poses on Zenoh for
# the rest of the robot, raw pairs and poses recorded in 10-minute segments.
# Run it with `retrocam run -c examples/robot-d435.yaml` or the systemd unit in systemd/.
cameras:
  front:
    backend: realsense
    serial: ""              # the first D4xx; put the unit's serial here on a robot with several
    color: auto             # 1280x720@30 (640x480@30 on USB 2)
    ir: auto                # 848x480@30
    emitter: off            # off | on | interleaved (switch at run time: retrocam emitter front on)
    laser_power_mw: 150
markers:
  dictionary: DICT_4X4_50
  size_m: 0.15
detection:
  lit_ir_frames: skip       # interleaved projector: IR detection on the unlit frames only
outputs:
  - record: {path: /var/lib/retrocam/recordings, max_size_mb: 2048, max_duration_s: 600}
  - zenoh:
      listen: ["tcp/127.0.0.1:7448"]   # loopback only, beside the router's 7447; docs/user-guide.md: from another machine
      connect: ["tcp/localhost:7447"]  # rmw_zenohd, when it runs (retried until it does)
      ros2: rmw_zenoh                  # a native ROS 2 node (rmw_zenoh_cpp); 'bridge' for zenoh-bridge-ros2dds
