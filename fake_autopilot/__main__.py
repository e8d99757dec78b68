"""``fake-autopilot`` / ``python -m fake_autopilot``: run one simulated PX4 quadrotor."""

from __future__ import annotations

import argparse
import json
import logging
import math
import re
import signal
import sys
from pathlib import Path
from typing import NoReturn

from . import simspeed
from .autopilot import PX4_SITL_HOME, AutopilotConfig, FakeAutopilot
from .link import Endpoint, LinkError, parse_signing_key
from .params import ParamError
from .sensors import FaultError


class UsageError(Exception):
    pass


def _home(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT_AMSL, got {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not numbers: {text!r}") from None
    if not all(math.isfinite(v) for v in (lat, lon, alt)):
        raise argparse.ArgumentTypeError(f"coordinates must be finite, got {text!r}")
    if not -90 <= lat <= 90:
        raise argparse.ArgumentTypeError(f"latitude {lat} outside [-90, 90]")
    if not -180 <= lon <= 180:
        raise argparse.ArgumentTypeError(f"longitude {lon} outside [-180, 180]")
    if not -500 <= alt <= 9000:
        raise argparse.ArgumentTypeError(f"altitude {alt} m AMSL outside [-500, 9000]")
    return lat, lon, alt


def _speed(text: str) -> float:
    try:
        return simspeed.parse_speed(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _param(text: str) -> tuple[str, float]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    name, value = text.split("=", 1)
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: not a number: {value!r}") from None


class _Parser(argparse.ArgumentParser):
    """One-line errors, exit code 2 (no usage dump)."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="fake-autopilot",
        description="A PX4-compatible MAVLink quadrotor with 6-DOF dynamics, for MAVSDK and "
        "any MAVLink client. Sim time runs --speed times wall time.",
    )
    p.add_argument(
        "--connect",
        default="udpout:127.0.0.1:14540",
        help="udpout:HOST:PORT (send to a listening GCS; PX4 SITL convention) or "
        "udpin:HOST:PORT (listen; port 0 = any free port; the first address that sends valid "
        "MAVLink is the GCS, datagrams from others are ignored until it has been silent for "
        "5 wall s). Default: %(default)s",
    )
    p.add_argument(
        "--home",
        type=_home,
        default=PX4_SITL_HOME,
        metavar="LAT,LON,ALT_AMSL",
        help="start/home position (default: PX4 SITL's 47.397742,8.545594,488)",
    )
    p.add_argument(
        "--sim-speed",
        "--speed",
        dest="sim_speed",
        type=_speed,
        default=None,
        metavar="X",
        help=f"sim seconds per wall second, free-running (default "
        f"{simspeed.STANDALONE_DEFAULT:g}: real time; --speed is the same option)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="sim time advances only as a client grants it (LOCKSTEP grants, docs/lockstep.md); "
        "the client paces the simulation, so --speed does not apply",
    )
    p.add_argument(
        "--gcs",
        metavar="URL",
        help="a second MAVLink link for a ground station, beside --connect (as PX4 SITL's "
        "14550 beside 14540), e.g. udpout:127.0.0.1:14550 for QGroundControl: same vehicle, "
        "its own telemetry rates, answers on the link a request came from; it never grants "
        "or holds lockstep time. Default: off",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of every random source")
    p.add_argument("--params", type=Path, metavar="FILE", help="parameter file (NAME VALUE lines)")
    p.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set one parameter (repeatable)",
    )
    p.add_argument("--truth-log", type=Path, metavar="CSV", help="write ground truth here")
    p.add_argument("--tlog", type=Path, metavar="FILE", help="record every MAVLink frame (.tlog)")
    p.add_argument(
        "--faults",
        type=Path,
        metavar="FILE",
        help="fault timeline: a JSON file holding a list of {kind, at_s, duration_s, ...}",
    )
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a non-loopback address. MAVLink itself authenticates nothing: without "
        "--signing-key anyone who can reach the port can arm, fly, land, disarm in the air "
        "(flight termination), change parameters and inject failures",
    )
    key = p.add_mutually_exclusive_group()
    key.add_argument(
        "--signing-key",
        metavar="HEX",
        help="MAVLink 2 signing secret, 64 hex digits: every frame sent is signed and "
        "unsigned or badly signed frames are refused (MAVSDK 4 cannot sign: use pymavlink or "
        "MAVProxy). Visible to other local users in the process list; prefer --signing-key-file",
    )
    key.add_argument(
        "--signing-key-file", type=Path, metavar="FILE", help="read --signing-key from FILE"
    )
    p.add_argument(
        "--exit-after-gcs-loss",
        type=float,
        default=0.0,
        metavar="S",
        help="exit after S wall seconds without a GCS heartbeat, counted from start if none "
        "is ever heard (0 = never)",
    )
    p.add_argument(
        "--ready-json",
        action="store_true",
        help="print one JSON line {ready, port, pid} to stdout when listening",
    )
    p.add_argument(
        "--log-level",
        default="warning",
        choices=["debug", "info", "warning", "error"],
        help="log level",
    )
    return p


def config_from_args(args: argparse.Namespace) -> AutopilotConfig:
    if args.lockstep and args.sim_speed is not None:
        raise UsageError("--sim-speed does not apply with --lockstep: the client paces sim time")
    if args.sim_speed == simspeed.MAX and not args.lockstep:
        raise UsageError("--sim-speed max needs --lockstep: free-running needs a finite pace")
    faults = []
    if args.faults:
        try:
            faults = json.loads(args.faults.read_bytes())
        except OSError as e:
            raise UsageError(f"--faults {args.faults}: {e.strerror}") from None
        except (ValueError, RecursionError) as e:  # bad JSON or not UTF-8; nested too deep
            raise UsageError(f"--faults {args.faults}: not a JSON file: {e}") from None
        if not isinstance(faults, list):
            raise UsageError(f"--faults {args.faults}: expected a JSON list")
    if args.gcs is not None:
        try:
            Endpoint.parse(args.gcs, args.allow_remote)
        except LinkError as e:
            raise UsageError(f"--gcs: {e}") from None
    return AutopilotConfig(
        connect=args.connect,
        home=args.home,
        sim_speed=simspeed.STANDALONE_DEFAULT if args.sim_speed is None else args.sim_speed,
        seed=args.seed,
        lockstep=args.lockstep,
        params_file=args.params,
        param_overrides=dict(args.param),
        truth_log=args.truth_log,
        tlog=args.tlog,
        allow_remote=args.allow_remote,
        signing_key=_signing_key(args),
        exit_after_gcs_loss_s=args.exit_after_gcs_loss,
        faults=faults,
        gcs=args.gcs,
    )


def _signing_key(args: argparse.Namespace) -> bytes | None:
    if args.signing_key_file:
        try:
            text = args.signing_key_file.read_bytes().decode("ascii", errors="replace")
        except OSError as e:
            raise UsageError(f"--signing-key-file {args.signing_key_file}: {e.strerror}") from None
        try:
            return parse_signing_key(text)
        except LinkError as e:
            raise UsageError(f"--signing-key-file {args.signing_key_file}: {e}") from None
    if args.signing_key is not None:
        try:
            return parse_signing_key(args.signing_key)
        except LinkError as e:
            raise UsageError(f"--signing-key: {e}") from None
    return None


def home_as_data(argv: list[str]) -> list[str]:
    """``--home -33.86,151.21,20`` as one ``--home=...`` word: a coordinate is data, and
    argparse takes a word starting with ``-`` (and not a plain number) for an option."""
    out: list[str] = []
    it = iter(argv)
    for a in it:
        if a == "--home":
            nxt = next(it, None)
            if nxt is not None and re.match(r"^-(\d|\.\d)", nxt):
                out.append(f"--home={nxt}")
                continue
            out.append(a)
            if nxt is not None:
                out.append(nxt)
            continue
        out.append(a)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(home_as_data(sys.argv[1:] if argv is None else argv))
    logging.basicConfig(level=args.log_level.upper(), format="fake-autopilot: %(message)s")
    try:
        ap = FakeAutopilot(config_from_args(args))
    except (LinkError, ParamError, FaultError, UsageError, OSError) as e:
        print(f"fake-autopilot: error: {e}", file=sys.stderr)
        return 2

    def _stop(signum, frame):
        ap.stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if args.ready_json:
        print(json.dumps({"ready": True, "port": ap.local_port, "pid": _pid()}), flush=True)
    pace = "lockstep" if args.lockstep else f"{ap.config.sim_speed:g}x"
    logging.info("running %s, link %s (local port %d)", pace, args.connect, ap.local_port)
    ap.run()
    return 0


def _pid() -> int:
    import os

    return os.getpid()


if __name__ == "__main__":
    sys.exit(main())
