"""The CLI's hook for ``sitl-harness soak``: the soak runner and its parser live in
``sitl_harness.soak``; this only registers it."""

from __future__ import annotations

from typing import Any

from ..soak import add_soak_parser

__all__ = ["add_parser"]


def add_parser(subparsers: Any) -> None:
    """Register ``soak`` on the CLI's sub-parsers."""
    add_soak_parser(subparsers)
