"""The ``retrocam`` command."""
