"""``python -m sitl_harness.soak MATRIX_FILE ...`` (the same as ``sitl-harness soak``)."""

import sys

from .command import main

if __name__ == "__main__":  # not when Dask's spawned workers import the main module again
    sys.exit(main())
