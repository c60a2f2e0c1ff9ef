"""``python -m tiltquad``: the same entry point as the ``tiltquad`` command."""

import sys

from .cli import console_main

sys.exit(console_main())
