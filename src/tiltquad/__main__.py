"""``python -m tiltquad``: the same entry point as the ``tiltquad`` command."""

import sys

from .cli import main

sys.exit(main())
