# Two live fake cameras rendering the default scene in real time, the D435 with
# its projector interleaved (every other IR frame carries the dot pattern,
# which the IR detector removes before detecting). Runs until Ctrl-C.
cameras:
  front:
    backend: synthetic
    preset: d435
    emitter: interleaved
    laser_power_mw: 150
  rear:
    backend: synthetic
    preset: kinect2
    fps: 15
markers:
  dictionary: DICT_4X4_50
  size_m: 0.15
  sizes_m: {23: 0.10}
detection:
  ir:
    suppress_dots: true
    tone_map: {method: percentile}
fusion:
  weights: uncertainty
pipeline:
  workers: 2
  queue_size: 2
outputs:
  - text
  - jsonl: {path: /tmp/retrocam-synthetic.jsonl}
