"""The fake autopilot's side of one lockstep grant, without MAVSDK: a plain pymavlink socket
grants ``--grants`` steps of each size (0 ms: the round trip alone, the marker repeated) to a
lockstep fake on the ground and waits for each marker. Prints the fake's and this driver's CPU
and the wall time per grant.

    .venv/bin/python bench/bench_grant_roundtrip.py [--grants 2000] [--sizes-ms 0 50]

``bench_grant_cost.py`` measures the same through MAVSDK, on both sides; the difference is
what the harness's path adds.
"""

from __future__ import annotations

import argparse
import socket
import time

from fake_autopilot import proc
from fake_autopilot.launcher import LaunchOptions, launch
from fake_autopilot.lockstep import NAME
from fake_autopilot.mavlink import mav


def main() -> None:
    ap_ = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap_.add_argument("--grants", type=int, default=2000)
    ap_.add_argument("--sizes-ms", type=int, nargs="+", default=[0, 50])
    args = ap_.parse_args()
    # One heartbeat only: the fake must not exit for want of more (exit_after_gcs_loss_s).
    with launch(LaunchOptions(lockstep=True, seed=1, exit_after_gcs_loss_s=0.0)) as fake:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(5.0)
        peer = ("127.0.0.1", fake.port)
        link = mav.MAVLink(None, srcSystem=245, srcComponent=190)
        sock.sendto(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 4).pack(link), peer)
        k, t_ms = 0, 0

        def grant(step_ms: int) -> None:
            nonlocal k, t_ms
            k += 1
            msg = mav.MAVLink_named_value_int_message(t_ms + step_ms, NAME, k)
            sock.sendto(msg.pack(link), peer)
            while True:
                for m in link.parse_buffer(sock.recv(65535)) or []:
                    if m.get_type() == "NAMED_VALUE_INT" and m.name == "LOCKSTEP" and m.value == k:
                        t_ms = m.time_boot_ms
                        return

        for _ in range(200):  # 10 s on the ground first: the estimator settled
            grant(50)
        print(f"{'grant ms':>8s} {'fake us/grant':>14s} {'driver us/grant':>16s} {'wall us':>8s}")
        for size in args.sizes_ms:
            f0, c0, w0 = proc.cpu_seconds(fake.pid), time.process_time(), time.monotonic()
            for _ in range(args.grants):
                grant(size)
            n = args.grants
            fake_us = (proc.cpu_seconds(fake.pid) - f0) / n * 1e6
            print(f"{size:8d} {fake_us:14.0f} {(time.process_time() - c0) / n * 1e6:16.0f} "
                  f"{(time.monotonic() - w0) / n * 1e6:8.0f}")  # fmt: skip
        sock.close()


if __name__ == "__main__":
    main()
