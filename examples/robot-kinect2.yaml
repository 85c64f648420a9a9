# A robot with one Kinect V2 (OpenNI2 + libfreenect2's driver), calibrated with
# iai_kinect2: kinect2_bridge's data directory holds one sub-directory per serial.
cameras:
  kinect:
    backend: kinect2
    serial: ""                                  # the first Kinect
    calibration: /etc/retrocam/kinect2_calibration
markers:
  dictionary: DICT_4X4_50
  size_m: 0.15
detection:
  ir:
    tone_map: {method: percentile}              # or kinect_sdk: v / (65535 * 0.24)
outputs:
  - record: {path: /var/lib/retrocam/recordings, max_size_mb: 2048, max_duration_s: 600}
  - zenoh: {}   # the defaults: listen tcp/127.0.0.1:7448, connect a router at tcp/localhost:7447, ROS 2 via rmw_zenoh
