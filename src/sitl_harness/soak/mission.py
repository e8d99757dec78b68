"""The mission task: one run of a soak, flown in a worker process of its own.

``python -c BOOT SOAK_PID RUN_DIR`` (``supervisor.WORKER_BOOT``; forked from the worker's fork
server, ``soak.forkserver``, with this module already imported) reads the run's payload (JSON,
``plan.payload``) on stdin, flies it through ``mission.fly`` with its own fake autopilot,
judges it, and prints one ``SOAK-RESULT {...}`` line. The worker dies with the soak (SIGKILL
on the parent's death, set in the worker itself) and its fake dies with the worker (the
launcher's death signal). Only workers import this module: the soak process never loads MAVSDK.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fake_autopilot import proc, simspeed, standby

from ..faults import ScenarioFaults
from .judge import judge
from .matrix import Cell, Criteria, cell_scenario
from .outcome import outcome_of
from .store import json_default
from .supervisor import RESULT_PREFIX

FAKE_NICE = 10
"""The soak worker runs its fake autopilot this much nicer than itself: on a loaded machine
the simulator then slows down (its clock drops the debt, sim time stays consistent) rather
than the harness stalling long enough to fire the offboard-loss failsafe (1 s of sim time is
100 ms of wall time at 10x)."""


def _renice_children(nice: int) -> None:
    with contextlib.suppress(OSError):
        for tid in os.listdir("/proc/self/task"):
            with contextlib.suppress(OSError):
                for pid in Path(f"/proc/self/task/{tid}/children").read_text().split():
                    with contextlib.suppress(OSError):
                        os.setpriority(os.PRIO_PROCESS, int(pid), nice)


class SoakHooks(ScenarioFaults):
    """The scenario's faults (``ScenarioFaults``), plus: the fake reniced at connect, and after
    the mission a wait (sim time) until the vehicle is disarmed, so the soak judges where its
    failsafe or landing really ended."""

    settle_s = 60.0

    def stage_started(self, stage: Any, t: float) -> None:
        if stage.value == "connect":
            _renice_children(FAKE_NICE)
        super().stage_started(stage, t)

    @property
    def port(self) -> int | None:
        url = getattr(self.drone, "url", "") or ""
        m = re.search(r":(\d+)$", url)
        return int(m.group(1)) if m else None

    async def close(self) -> None:
        await super().close()
        d = self.drone
        if d.system is None:
            return
        with contextlib.suppress(Exception):
            await d.wait_until(lambda: not d.tel.armed, self.settle_s, "disarmed at the end")


def _finite_or_none(x: Any) -> float | None:
    try:
        f = float(x)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


@dataclass
class MissionTask:
    """One run to fly, from its payload (``plan.payload``)."""

    payload: dict[str, Any]

    async def fly(self) -> dict[str, Any]:
        """Fly, judge; the verdict with the run's wall time, fake port and achieved speed."""
        from ..mission import FlightOptions, fly
        from ..scenario import load_scenario

        p = self.payload
        cell = Cell.from_dict(p["cell"])
        sc = cell_scenario(load_scenario(p["scenario_path"]), cell, p["knobs"], p["seed"])
        hooks: list[SoakHooks] = []

        def make_hooks(sc_: Any, drone: Any, rec: Any) -> SoakHooks:
            hooks.append(SoakHooks(sc_, drone, rec, timed=False))
            return hooks[-1]

        wall0 = time.monotonic()
        out = await fly(
            sc,
            FlightOptions(
                sim_speed=simspeed.parse_speed(str(p["sim_speed"])),
                seed=p["seed"],
                run_dir=Path(p["run_dir"]),
                extra_params=dict(p["params"]),
                hooks=make_hooks,
            ),
        )
        h = hooks[0] if hooks else None
        res = judge(outcome_of(sc, out, h), cell, Criteria.from_dict(p["criteria"]), p["params"])
        res["wall_s"] = round(time.monotonic() - wall0, 3)
        res["fake_port"] = h.port if h else None
        res["achieved_speed"] = _finite_or_none(out.result.achieved_speed)
        return res


def main() -> int:
    """The worker: payload on stdin, one ``SOAK-RESULT`` line on stdout (see the module)."""
    import resource
    import traceback

    from .. import event_loop

    if len(sys.argv) > 1 and int(sys.argv[1]) > 0:  # 0: forked, the fork server has set it
        proc.die_with_parent(signal.SIGKILL, parent_pid=int(sys.argv[1]))
    with contextlib.suppress(OSError):
        standby.prepare()  # its fake, forked while this process is still clean
    payload = json.loads(sys.stdin.read())
    result: dict[str, Any] = {"run_id": payload["run_id"], "status": "crash", "reasons": []}
    mavsdk_tail: list[str] = []
    try:
        from mavsdk.logging import log_subscribe

        def _on_log(level: Any, message: str, file: Any, line: Any) -> bool:
            mavsdk_tail.append(f"{level.name} {message}")
            del mavsdk_tail[:-20]
            return True  # swallowed: the soak's terminal stays readable

        log_subscribe(_on_log)
        result = event_loop.run(MissionTask(payload).fly())
    except BaseException as e:  # a harness error: report it, never hang or die silently
        tb = traceback.format_exception(type(e), e, e.__traceback__)
        result["reasons"] = [f"harness error: {type(e).__name__}: {e}"]
        result["traceback"] = "".join(tb)[-4000:]
        result["mavsdk_tail"] = mavsdk_tail
    ru = resource.getrusage(resource.RUSAGE_SELF)
    rc = resource.getrusage(resource.RUSAGE_CHILDREN)
    result["worker_maxrss_kb"] = ru.ru_maxrss
    result["fake_maxrss_kb"] = rc.ru_maxrss
    result["cpu_s"] = round(ru.ru_utime + ru.ru_stime + rc.ru_utime + rc.ru_stime, 3)
    sys.stdout.write(RESULT_PREFIX + json.dumps(result, default=json_default) + "\n")
    sys.stdout.flush()
    return 0 if result.get("status") in ("pass", "fail") else 1
