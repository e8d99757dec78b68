"""MAVSDK's own log lines, captured into the run's ``mavsdk.log`` (not the terminal)."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import TextIO

from mavsdk.logging import log_subscribe, log_unsubscribe

__all__ = ["MavsdkLog"]


class MavsdkLog:
    """MAVSDK's own log lines go to the run's ``mavsdk.log`` instead of the terminal."""

    def __init__(self) -> None:
        self.file: TextIO | None = None
        self._subscribed = False

    def open(self, path: Path) -> None:
        self.close()
        self.file = open(path, "a")  # noqa: SIM115 - closed in close()
        if not self._subscribed:
            log_subscribe(self._on_log)
            self._subscribed = True

    def _on_log(self, level, message: str, file: str | None, line: int) -> bool:
        f = self.file
        if f is not None:
            with contextlib.suppress(Exception):
                f.write(f"{time.time():.3f} {level.name} {message}\n")
                f.flush()
        return True  # handled: nothing on the terminal

    def close(self) -> None:
        f, self.file = self.file, None
        if f:
            f.close()

    def unsubscribe(self) -> None:
        self.close()
        if self._subscribed:
            with contextlib.suppress(Exception):
                log_unsubscribe()
            self._subscribed = False
