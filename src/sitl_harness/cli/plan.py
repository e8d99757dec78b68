"""A checked batch of flights (:class:`Plan`, what :func:`.fly.common_plan` builds once every
input is good) and one flight's result (:class:`RunResult`). Plain data: :mod:`.execute`, which
flies a plan and loads MAVSDK and the mission to do it, is imported only once there is one."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .connect_url import ConnectUrl
from .rundirs import PlannedRun
from .ui import Ui

__all__ = ["Plan", "RunResult"]


@dataclass
class Plan:
    runs: list[PlannedRun]
    sim_speed: float
    seed: int | None
    connect: ConnectUrl | None
    relay: bool
    plots: bool
    argv: list[str]
    ui: Ui
    gcs: str | None = None  # the bundled fake's second link (fake-autopilot --gcs)
    pipeline: bool = True  # lockstep one grant ahead (FlightOptions.pipeline)


@dataclass
class RunResult:
    run: PlannedRun
    summary: dict[str, Any]
    ok: bool
    connect_failed: bool = False
