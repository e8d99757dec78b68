"""The Dask worker plugin by which each worker of an embedded cluster holds its soak's
``soak.workers.lock`` (shared) for as long as it lives: a ``--resume`` after the soak was
killed waits until those workers are gone (``store.lock_out``), never flying beside them."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from distributed import WorkerPlugin

from .store import hold_workers_lock


class HoldWorkersLock(WorkerPlugin):
    """``setup`` on each worker: take the lock in the worker process (kept until it exits)."""

    name = "sitl-soak-workers-lock"

    def __init__(self, out: str) -> None:
        self.out = out
        self.fd: int | None = None

    def setup(self, worker: Any) -> None:
        if os.path.isdir(self.out):
            self.fd = hold_workers_lock(Path(self.out))
