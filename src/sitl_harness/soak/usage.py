"""What the soak's command line and its campaign share: the program name, the exit codes, the
``--keep-passing`` choices, Dask's scheduler variable. Plain values: ``sitl-harness`` builds the
soak's parser from them without loading the campaign (``command``)."""

from __future__ import annotations

PROG = "sitl-harness soak"
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
ENV_ADDRESS = "DASK_SCHEDULER_ADDRESS"
KEEP_PASSING = ("none", "worker", "client")
"""Where a passing run's files go: deleted on the worker, kept there, or shipped back."""
