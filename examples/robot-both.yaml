# Both cameras at once, as in the paper's experiments: a D435 and a Kinect V2 on
# one robot, each in a process of its own (acquisition, detection, fusion), so
# that neither waits for the other's Python and an SDK crash takes one camera.
cameras:
  d435:
    backend: realsense
    serial: ""
    emitter: off
  kinect:
    backend: kinect2
    calibration: /etc/retrocam/kinect2_calibration
markers:
  dictionary: DICT_4X4_50
  size_m: 0.15
pipeline:
  workers: 2               # per camera, in its process
  queue_size: 4
  camera_processes: true
daemon:
  reconnect_initial_s: 0.5    # a lost camera is reopened after 0.5 s, 1 s, 2 s, ... up to 30 s
  reconnect_max_s: 30
outputs:
  - record: {path: /var/lib/retrocam/recordings, max_size_mb: 4096, max_duration_s: 600}
  - zenoh: {ros2: rmw_zenoh}   # ROS 2 topics via the local rmw_zenohd; JSON under retrocam/ (docs/ros2.md)
