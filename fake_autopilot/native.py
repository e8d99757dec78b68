"""The fake's hot modules compiled to C by mypyc: the same source, the same floats, half the CPU.

Physics, control, estimator and commander stay plain Python (they read, debug and test as
Python); mypyc (part of mypy) compiles those very files, and a 250 Hz step then costs ~24 µs
instead of ~65-69 µs (``FakeAutopilot.step`` in ``bench/bench_physics.py``). The arithmetic
is the same IEEE doubles in the same order and ``random`` is still CPython's, so a flight is
bit-identical either way (``tests/e2e/test_native.py`` flies one both ways and compares the
files).

    python -m fake_autopilot.native_build [build|status|clean]   # build: ~85 s, once per change

``fake_autopilot/__init__.py`` calls :func:`activate`: the build is used only when its stamp
names the digest of the very sources it was compiled from and this interpreter's ABI, so an
edited module is never shadowed by a stale build (it runs as Python until rebuilt).
``SITL_NATIVE=0`` turns the build off (pdb, coverage and cProfile then see every line again).
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import sys
import sysconfig
from pathlib import Path

COMPILED = (
    "state", "vehicle", "rotation", "geodesy", "noise", "dynamics", "mixer", "control", "estimator",
    "sensors", "imu", "battery", "wind", "simulation", "navigator", "commander",
    "lockstep", "frames", "floats", "telemetry", "autopilot", "clock",
)  # fmt: skip
"""Modules of one step (``autopilot.step``), compiled together: calls between them are C calls."""

PACKAGE_DIR = Path(__file__).resolve().parent
BUILD_DIR = PACKAGE_DIR / "_native"
"""Where the build lives (ignored by git): ``fake_autopilot/*.so``, the runtime, the stamp."""
STAMP = BUILD_DIR / "stamp.json"
GROUP = "fake_autopilot_native"
"""mypyc's group name: its runtime library is the module ``fake_autopilot_native__mypyc``."""
ENV = "SITL_NATIVE"


def abi() -> str:
    return f"{sys.implementation.cache_tag} {sysconfig.get_config_var('EXT_SUFFIX')}"


def source_digest() -> str:
    """SHA-256 over the compiled modules' sources and the interpreter's ABI."""
    h = hashlib.sha256(abi().encode())
    for name in COMPILED:
        h.update(f"\0{name}\0".encode())
        h.update((PACKAGE_DIR / f"{name}.py").read_bytes())
    return h.hexdigest()


def _stamp() -> dict[str, str] | None:
    try:
        stamp = json.loads(STAMP.read_text())
    except (OSError, ValueError):
        return None
    return stamp if isinstance(stamp, dict) else None


def fresh() -> bool:
    """A build exists and was compiled from the sources as they are now."""
    stamp = _stamp()
    return stamp is not None and stamp.get("digest") == source_digest()


def activate(package_path: list[str]) -> bool:
    """Put a fresh build first on the package's ``__path__`` (unless ``SITL_NATIVE=0``);
    its runtime library is loaded here by file name, so nothing is added to ``sys.path``."""
    if os.environ.get(ENV, "1") == "0":
        return False
    stamp = _stamp()
    if stamp is None or stamp.get("digest") != source_digest():
        return False
    runtime = f"{GROUP}__mypyc"
    if runtime not in sys.modules:
        spec = importlib.util.spec_from_file_location(runtime, BUILD_DIR / stamp["runtime"])
        if spec is None or spec.loader is None:
            return False
        module = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(module)
        except ImportError:
            return False
        sys.modules[runtime] = module
    package_path.insert(0, str(BUILD_DIR / "fake_autopilot"))
    return True


def in_use() -> bool:
    """The compiled modules are the ones imported (a step module's file is a shared object)."""
    from . import dynamics

    return not str(dynamics.__file__).endswith(".py")


def status() -> str:
    if _stamp() is None:
        return "no build (the fake runs as Python): python -m fake_autopilot.native_build"
    if not fresh():
        return "stale build, not used (the sources changed): python -m fake_autopilot.native_build"
    if os.environ.get(ENV, "1") == "0":
        return f"fresh build in {BUILD_DIR}, turned off by {ENV}=0"
    return f"fresh build in {BUILD_DIR}, in use" if in_use() else "fresh build, not in use"
