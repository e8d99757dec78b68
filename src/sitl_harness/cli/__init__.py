"""``sitl-harness``: fly a mission at any coordinates, run scenario files, report Table I.

Commands (``--help`` on each; full reference in ``docs/cli.md``)::

    sitl-harness fly --from LAT,LON --to LAT,LON [--alt M] [--speed-mps V] [--law L]
                     [--control attitude|velocity] [--sim-speed X] [--seed N] [--wind VN,VE[,G]]
                     [--connect URL] [--connect-timeout S] [--out DIR] [--quiet] [--json]
    sitl-harness scenario list [--json]
    sitl-harness scenario run NAME|FILE... | --all   [the same overrides] [--format F]
    sitl-harness report RUN_DIR... [--format text|markdown|json] [--metrics truth|seen]
    sitl-harness export RUN_DIR... [--no-plots]
    sitl-harness soak MATRIX_FILE ...

Exit codes: 0 success, 1 a mission failed (stage and reason printed), 2 bad input (one line on
stderr, nothing launched), 130 interrupted. Every input is validated before the fake autopilot
is launched or a run directory is created.

Modules, one job each: :mod:`.main` (the parser, ``main``), :mod:`.fly` (``fly``, ``scenario``),
:mod:`.report_export` (``report``, ``export``), :mod:`.soak_hook` (``soak``), :mod:`.plan` (a
checked plan), :mod:`.execute` (flying it), :mod:`.rundirs` (run directories), :mod:`.connect_url`
(``--connect``), :mod:`.ui` (the terminal), :mod:`.mavsdk_log` (MAVSDK's log), :mod:`.usage`
(exit codes, errors). Parsing and checking import only light modules: numpy, MAVSDK, the
mission, the soak's campaign and the plots are loaded once a checked command runs.
"""

from .main import main

__all__ = ["main"]
