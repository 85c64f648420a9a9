# A live view of what the cameras see, in Foxglove (docs/live-view.md).
#
#   retrocam run -c examples/live-view.yaml
#   Foxglove: Open connection -> Foxglove WebSocket -> ws://127.0.0.1:8765
#
# On a robot, keep the default loopback address and open an SSH tunnel from the
# laptop that runs Foxglove:  ssh -N -L 8765:127.0.0.1:8765 robot
cameras:
  front:
    backend: synthetic
    preset: d435
    emitter: interleaved
  rear:
    backend: synthetic
    preset: kinect2
    fps: 15
markers:
  dictionary: DICT_4X4_50
  size_m: 0.15
  sizes_m: {23: 0.10}
outputs:
  - jsonl: {path: /tmp/retrocam-live-view.jsonl}
  - foxglove:
      # host: 0.0.0.0        # every interface: reachable from the network, unauthenticated
      port: 8765
      image_rate_hz: 10      # per camera and stream; markers and TF come with every pair
      max_width: 960         # the 1280 px colour image scaled down for a Wi-Fi link
      jpeg_quality: 80
      streams: [color, ir]   # ir: the tone-mapped image the IR detector searched
