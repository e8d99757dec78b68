"""``python -m sitl_harness.soak MATRIX_FILE ...`` (the same as ``sitl-harness soak``)."""

import sys

from .command import main

sys.exit(main())
