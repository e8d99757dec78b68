"""The simulation clock: sim time runs ``speed`` times faster than wall time.

The fake autopilot owns this clock. Every rate, timeout and timestamp it publishes is in sim
seconds; the harness recovers sim time from MAVLink timestamps (``time_boot_ms``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field


@dataclass
class SimClock:
    """Paces a fixed-step simulation against the wall clock.

    ``due_steps()`` says how many fixed steps of ``dt`` sim seconds are owed now; if the
    simulation falls more than ``max_lag_wall_s`` behind (an overloaded machine), the debt is
    dropped rather than replayed in a burst, and the achieved speed factor shows the loss.
    """

    speed: float
    dt: float
    max_lag_wall_s: float = 0.25
    sim_time: float = 0.0
    steps: int = 0
    _start: float = field(default_factory=time.monotonic)
    _wall0: float = field(default_factory=time.monotonic)
    _sim0: float = 0.0
    dropped_s: float = 0.0

    def target_sim_time(self, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        return self._sim0 + (now - self._wall0) * self.speed

    def due_steps(self, now: float | None = None) -> int:
        now = time.monotonic() if now is None else now
        behind = self.target_sim_time(now) - self.sim_time
        if behind > self.max_lag_wall_s * self.speed:
            # Re-anchor: give up the debt instead of bursting through it.
            self.dropped_s += behind
            self._wall0, self._sim0 = now, self.sim_time
            return 0
        return int(behind / self.dt) if behind > 0 else 0

    def advance(self) -> float:
        self.steps += 1
        self.sim_time = self.steps * self.dt
        return self.sim_time

    def wall_until_next_step(self, now: float | None = None) -> float:
        """Wall seconds until the next step falls due (0 if already due)."""
        ahead = self.sim_time + self.dt - self.target_sim_time(now)
        return max(0.0, ahead / self.speed)

    def achieved_speed(self) -> float:
        """Sim seconds per wall second since the clock started."""
        wall = time.monotonic() - self._start
        return self.sim_time / wall if wall > 0 else float("nan")
