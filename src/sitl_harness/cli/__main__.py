"""``python -m sitl_harness.cli``: the same as ``sitl-harness``."""

import sys

from .main import main

sys.exit(main())
