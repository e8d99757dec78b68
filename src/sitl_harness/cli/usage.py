"""What every command shares: the program name, the exit codes, the bad-input error, the
default sim speed."""

from __future__ import annotations

from fake_autopilot import simspeed

DEFAULT_SIM_SPEED = simspeed.HARNESS_DEFAULT
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
PROG = "sitl-harness"


class UsageError(Exception):
    """Bad input: printed as one line, exit code 2."""
