"""Compile the fake's step modules with mypyc into ``fake_autopilot/_native/`` (see native.py).

    python -m fake_autopilot.native_build [build|status|clean]

``make paper`` and ``make test`` run ``build``, which does nothing while the build is fresh.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

from .native import BUILD_DIR, COMPILED, GROUP, PACKAGE_DIR, abi, fresh, source_digest, status

_MYPY_INI = """\
[mypy]
[mypy-pymavlink.*]
ignore_missing_imports = True
"""


def build(jobs: int = 2) -> bool:
    """Compile :data:`COMPILED` unless the build is fresh; True if a build was made. The new
    build replaces the old one only once complete (a process starting meanwhile runs Python)."""
    if fresh():
        return False
    from mypyc.build import mypycify  # the build's own dependency: mypy, with the test extras
    from setuptools import setup

    digest = source_digest()
    with tempfile.TemporaryDirectory(prefix="fake-native-") as tmp:
        work = Path(tmp)
        (work / "mypy.ini").write_text(_MYPY_INI)  # mypyc reads its options from the cwd
        out = work / "out"
        cwd = os.getcwd()
        os.chdir(work)
        try:
            extensions = mypycify(
                [str(PACKAGE_DIR / f"{name}.py") for name in COMPILED],
                opt_level="3",
                group_name=GROUP,
                target_dir=str(work / "c"),
            )
            setup(
                name=GROUP,
                ext_modules=extensions,
                script_args=["-q", "build_ext", "--build-lib", str(out),
                             "--build-temp", str(work / "o"), "-j", str(jobs)],
            )  # fmt: skip
        finally:
            os.chdir(cwd)
        runtime = next(out.glob(f"{GROUP}__mypyc.*"))
        (out / "stamp.json").write_text(
            json.dumps({"digest": digest, "abi": abi(), "runtime": runtime.name}) + "\n"
        )
        staged = PACKAGE_DIR / f"_native.new-{os.getpid()}"
        shutil.copytree(out, staged)
        shutil.rmtree(BUILD_DIR, ignore_errors=True)
        try:
            os.replace(staged, BUILD_DIR)
        except OSError:  # a build running beside this one got there first
            shutil.rmtree(staged, ignore_errors=True)
            if not fresh():
                raise
    return True


def clean() -> None:
    shutil.rmtree(BUILD_DIR, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    command = args[0] if args else "status"
    if command == "build":
        if fresh():
            print("fake_autopilot: native build up to date")
        else:
            print("fake_autopilot: compiling its step modules with mypyc (once per change, ~85 s)")
            try:
                build()
            except (Exception, SystemExit) as e:  # setuptools reports a compiler error by exit
                print(f"fake_autopilot: the native build failed ({e}); the fake runs as Python, "
                      "the same flights, only slower", file=sys.stderr)  # fmt: skip
    elif command == "clean":
        clean()
    elif command == "status":
        print(status())
    else:
        print(f"usage: python -m fake_autopilot.native_build [build|status|clean], not {command!r}")
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
