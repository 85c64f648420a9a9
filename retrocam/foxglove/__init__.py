"""The live Foxglove view: what the ``foxglove`` output sends, built from a pair's results.

- ``options.py``: the output's options (no SDK import, so a configuration is
  checked anywhere);
- ``images.py``: the image a stream shows (the colour image; the IR image the
  detector searched) scaled and JPEG-encoded (no SDK import);
- ``messages.py``: overlays, markers and frames as Foxglove's typed messages
  (``foxglove.messages``, protobuf on the wire);
- ``topics.py``: the topic names, and the one rate limit per camera and stream.

The output itself is ``retrocam/outputs/foxglove.py``; the user's side is
``docs/live-view.md``.
"""
