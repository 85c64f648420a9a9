"""``python -m retrocam``: the same as the ``retrocam`` command."""

import sys

from .cli.main import main

sys.exit(main())
