"""``python -m tiltquad.cli``: the same entry point as the ``tiltquad`` command."""

import sys

from . import main

sys.exit(main())
