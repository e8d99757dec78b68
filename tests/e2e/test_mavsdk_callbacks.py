"""MAVSDK's stream callbacks reach the harness through the inbox (sitl_harness/inbox.py), from
MAVSDK's one callback thread: a real fake autopilot, UDP and MAVSDK."""

from __future__ import annotations

import threading

import pytest

from sitl_harness import inbox
from sitl_harness.drone import Drone

pytestmark = pytest.mark.sitl


async def test_the_callback_thread_keeps_one_python_thread_state(drone: Drone):
    """ctypes makes a Python thread state for each callback on a thread Python did not start;
    the inbox keeps the first, so hundreds of callbacks make one state, not one each."""
    made_before = dict(inbox.STATES_MADE)
    for _ in range(20):  # 20 lockstep grants: a marker, attitude, position... each a callback
        await drone.clock.sleep(0.05)
    this_thread = threading.get_native_id()
    made = {tid: n for tid, n in inbox.STATES_MADE.items() if tid != this_thread}
    assert made, "no callback came from another thread"
    assert set(made.values()) == {1}, made
    assert inbox.STATES_MADE.get(this_thread) == made_before.get(this_thread)
