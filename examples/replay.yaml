# The embedded default of `retrocam run`, written out: replay the two stored
# clips once each, as fast as their timestamps allow, and print the output
# contract. Paths are relative to this file.
cameras:
  d435:
    backend: replay
    source: ../fakes/d435.mcap
  kinect2:
    backend: replay
    source: ../fakes/kinect2.mcap
markers:
  dictionary: DICT_4X4_50
  size_m: 0.15
  sizes_m: {23: 0.10}
fusion:
  weights: uncertainty
outputs: [stdout]
