"""The mission protocol on the wire with pymavlink as the ground station, the fake in lockstep:
the GCS grants sim time itself, so what happens while time stands and what its timers do in
sim seconds are both seen. PX4's answers: re-request every 0.25 s, an abandoned (partial)
upload dropped after 5 s with no ACK and the old plan kept, a wrong sequence ignored on upload
and an error on download, fence and rally plans, MIS_DIST_1WP."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink_gcs import NAN, Gcs, connected, mav

from fake_autopilot.launcher import LaunchOptions

pytestmark = pytest.mark.sitl
HOME = (47.397742, 8.545594, 488.0)
FENCE, RALLY, ALL = 1, 2, 255


class LockstepGcs(Gcs):
    """A GCS that is also the clock master: ``grant(s)`` runs the vehicle ``s`` sim seconds."""

    k = 0
    t_ms = 0

    def grant(self, seconds: float) -> list:
        out = []
        end_ms = self.t_ms + round(seconds * 1000)
        while self.t_ms < end_ms:  # 0.5 s grants: a burst of telemetry fits the socket buffer
            self.t_ms = min(end_ms, self.t_ms + 500)
            self.k += 1
            k = self.k
            self.send(mav.MAVLink_named_value_int_message(self.t_ms, b"LOCKSTEP", k))
            out += self.recv(5.0, "NAMED_VALUE_INT", lambda m, k=k: m.value == k)
        return out

    def next_of(self, kinds: tuple[str, ...], wall_s: float = 2.0):
        """The first message of one of ``kinds`` within ``wall_s`` (sim time standing)."""
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            for m in self.recv(0.05):
                if m.get_type() in kinds:
                    self.pending[:0] = []
                    return m
        raise AssertionError(f"none of {kinds} within {wall_s} s")

    def idle(self, wall_s: float) -> list:
        """What arrives in ``wall_s`` wall seconds with no grant (sim time stands)."""
        return self.recv(wall_s)


@pytest.fixture
def gcs():
    with connected(LaunchOptions(lockstep=True, seed=5), LockstepGcs, 5.0) as g:
        yield g


def _of(msgs: list, kind: str, pred=lambda m: True) -> list:
    return [m for m in msgs if m.get_type() == kind and pred(m)]


def _wp(seq: int, north: float, east: float, alt: float = 10.0, cmd: int = 16, mtype: int = 0):
    lat = HOME[0] + north / 111_195.0
    lon = HOME[1] + east / (111_195.0 * math.cos(math.radians(HOME[0])))
    frame = 6 if mtype == 0 else 5
    return mav.MAVLink_mission_item_int_message(
        1, 1, seq, frame, cmd, int(seq == 0), 1, 0.0, 0.0, 0.0, NAN,
        round(lat * 1e7), round(lon * 1e7), alt, mtype,
    )  # fmt: skip


def _upload(gcs: LockstepGcs, items: list, mtype: int = 0) -> int:
    """A whole upload while time stands; the MISSION_ACK result."""
    gcs.send(mav.MAVLink_mission_count_message(1, 1, len(items), mtype))
    while True:
        m = gcs.next_of(("MISSION_REQUEST_INT", "MISSION_ACK"))
        if m.get_type() == "MISSION_ACK":
            return m.type
        gcs.send(items[m.seq])


def _download(gcs: LockstepGcs, mtype: int = 0) -> list:
    gcs.send(mav.MAVLink_mission_request_list_message(1, 1, mtype))
    count = gcs.recv(2.0, "MISSION_COUNT")[-1]
    assert count.mission_type == mtype
    items = []
    for seq in range(count.count):
        gcs.send(mav.MAVLink_mission_request_int_message(1, 1, seq, mtype))
        items.append(gcs.recv(2.0, "MISSION_ITEM_INT", lambda m, s=seq: m.seq == s)[-1])
    gcs.send(mav.MAVLink_mission_ack_message(1, 1, 0, mtype))
    return items


def _wait_ready(gcs: LockstepGcs) -> None:
    for _ in range(40):
        if _of(gcs.grant(0.5), "HOME_POSITION"):
            return
    raise AssertionError("no home within 20 s of sim time")


def test_retry_and_timeout_run_in_sim_time_and_a_partial_upload_keeps_the_old_plan(gcs):
    assert _upload(gcs, [_wp(0, 5, 0), _wp(1, 10, 0)]) == mav.MAV_MISSION_ACCEPTED
    gcs.send(mav.MAVLink_mission_count_message(1, 1, 3, 0))
    first = _of(gcs.recv(1.0, "MISSION_REQUEST_INT"), "MISSION_REQUEST_INT")
    assert [r.seq for r in first] == [0]
    assert not _of(gcs.idle(1.0), "MISSION_REQUEST_INT"), "a re-request while time stands"
    again = _of(gcs.grant(1.1), "MISSION_REQUEST_INT")
    assert [r.seq for r in again] == [0, 0, 0, 0], "re-requested every 0.25 s of sim time"
    gcs.send(_wp(0, 1, 1))
    assert gcs.recv(1.0, "MISSION_REQUEST_INT")[-1].seq == 1
    # The GCS goes silent after one item of three: 5 s of sim time later the upload is dropped.
    msgs = gcs.grant(4.4)
    assert not _of(msgs, "STATUSTEXT", lambda m: "timeout" in m.text)
    msgs = gcs.grant(1.0)
    assert _of(msgs, "STATUSTEXT", lambda m: m.text == "Operation timeout")
    assert not _of(msgs, "MISSION_ACK"), "PX4 sends no ACK on a timed-out upload"
    kept = _download(gcs)
    assert [(i.seq, i.x) for i in kept] == [(0, _wp(0, 5, 0).x), (1, _wp(1, 10, 0).x)]


def test_wrong_sequence_ignored_on_upload_and_refused_on_download(gcs):
    items = [_wp(0, 5, 0), _wp(1, 10, 0), _wp(2, 10, 5)]
    gcs.send(mav.MAVLink_mission_count_message(1, 1, 3, 0))
    assert gcs.recv(1.0, "MISSION_REQUEST_INT")[-1].seq == 0
    gcs.send(items[1])  # ahead of the request: ignored, no ACK
    assert not _of(gcs.idle(0.5), "MISSION_ACK")
    for seq in range(3):
        gcs.send(items[seq])
        msgs = gcs.recv(1.0, "MISSION_REQUEST_INT" if seq < 2 else "MISSION_ACK")
    assert msgs[-1].type == mav.MAV_MISSION_ACCEPTED
    gcs.send(mav.MAVLink_mission_request_list_message(1, 1, 0))
    assert gcs.recv(1.0, "MISSION_COUNT")[-1].count == 3
    gcs.send(mav.MAVLink_mission_request_int_message(1, 1, 2, 0))  # skips 0 and 1
    assert gcs.recv(1.0, "MISSION_ACK")[-1].type == mav.MAV_MISSION_ERROR


def test_fence_and_rally_upload_download_clear_and_refusals(gcs):
    square = [(0, 0), (0, 50), (50, 50), (50, 0)]
    fence = [_wp(i, n, e, 0.0, 5001, FENCE) for i, (n, e) in enumerate(square)]
    fence = [
        mav.MAVLink_mission_item_int_message(
            1, 1, f.seq, 5, 5001, int(f.seq == 0), 0, 4.0, 0, 0, 0, f.x, f.y, 0.0, FENCE
        )
        for f in fence
    ]
    assert _upload(gcs, fence, FENCE) == mav.MAV_MISSION_ACCEPTED
    assert [(f.command, f.param1, f.x) for f in _download(gcs, FENCE)] == [
        (5001, 4.0, f.x) for f in fence
    ]
    waypoint_in_fence = [_wp(0, 1, 1, 0.0, 16, FENCE)]
    assert _upload(gcs, waypoint_in_fence, FENCE) == mav.MAV_MISSION_UNSUPPORTED
    two_vertices = [
        mav.MAVLink_mission_item_int_message(1, 1, i, 5, 5001, 0, 0, 2.0, 0, 0, 0, 1, 1, 0.0, 1)
        for i in range(2)
    ]
    assert _upload(gcs, two_vertices, FENCE) == mav.MAV_MISSION_ERROR
    assert len(_download(gcs, FENCE)) == 4, "a refused upload leaves the fence as it was"
    fence_in_mission = [_wp(0, 1, 1, 0.0, 5003, 0)]
    assert _upload(gcs, fence_in_mission, 0) == mav.MAV_MISSION_ERROR
    rally = [_wp(0, 20, 20, 15.0, 5100, RALLY)]
    assert _upload(gcs, rally, RALLY) == mav.MAV_MISSION_ACCEPTED
    assert [r.command for r in _download(gcs, RALLY)] == [5100]
    gcs.send(mav.MAVLink_mission_clear_all_message(1, 1, ALL))
    ack = gcs.recv(1.0, "MISSION_ACK")[-1]
    assert (ack.type, ack.mission_type) == (mav.MAV_MISSION_ACCEPTED, ALL)
    assert _download(gcs, FENCE) == [] and _download(gcs, RALLY) == []
    gcs.send(mav.MAVLink_mission_count_message(1, 1, 65, FENCE))
    assert gcs.recv(1.0, "MISSION_ACK")[-1].type == mav.MAV_MISSION_NO_SPACE


def test_set_current_and_a_first_waypoint_beyond_mis_dist_1wp(gcs):
    _wait_ready(gcs)
    assert _upload(gcs, [_wp(0, 5, 0), _wp(1, 10, 0), _wp(2, 15, 0)]) == 0
    gcs.send(mav.MAVLink_mission_set_current_message(1, 1, 2))
    cur = gcs.recv(1.0, "MISSION_CURRENT", lambda m: m.seq == 2)[-1]
    assert cur.total == 3 and cur.mission_state == 2  # NOT_STARTED
    far = [_wp(0, 1500.0, 0), _wp(1, 1510.0, 0)]  # MIS_DIST_1WP is 900 m
    gcs.send(mav.MAVLink_mission_count_message(1, 1, 2, 0))
    for seq in range(2):
        gcs.recv(1.0, "MISSION_REQUEST_INT", lambda m, s=seq: m.seq == s)
        gcs.send(far[seq])
    msgs = gcs.recv(1.0, "MISSION_ACK")
    assert msgs[-1].type == mav.MAV_MISSION_ACCEPTED, "PX4 accepts it, then rejects it"
    msgs += gcs.grant(1.5)
    texts = [m.text for m in _of(msgs, "STATUSTEXT")]
    assert "Mission rejected: first waypoint too far (1500 m)" in texts, texts
    assert _of(msgs, "MISSION_CURRENT")[-1].mission_state == 0  # UNKNOWN: not a valid mission
    ack = gcs.command(176, 1.0, 4.0, 4.0)  # DO_SET_MODE AUTO.MISSION
    assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    ack = gcs.command(400, 1.0)
    assert ack.result == mav.MAV_RESULT_ACCEPTED, "arming in Hold is not blocked by it"


def test_do_set_mission_current_command_224_as_px4(gcs):
    """MAV_CMD_DO_SET_MISSION_CURRENT (what QGroundControl sends): FAILED without a mission,
    DENIED for bad params, FAILED out of range, ACCEPTED with MISSION_CURRENT at that seq
    (-1 keeps it), all answered while sim time stands."""
    _wait_ready(gcs)
    assert gcs.command(224, 0.0, 0.0).result == mav.MAV_RESULT_FAILED, "no mission yet"
    assert _upload(gcs, [_wp(0, 5, 0), _wp(1, 10, 0), _wp(2, 15, 0)]) == 0
    for p1, p2 in ((NAN, 0.0), (-2.0, 0.0), (1.0, 2.0)):
        assert gcs.command(224, p1, p2).result == mav.MAV_RESULT_DENIED, (p1, p2)
    assert gcs.command(224, 3.0, 0.0).result == mav.MAV_RESULT_FAILED, "out of range"
    t_ms = gcs.t_ms
    ack = gcs.command(224, 2.0, 0.0)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    cur = gcs.recv(1.0, "MISSION_CURRENT", lambda m: m.seq == 2)[-1]
    assert cur.total == 3 and cur.mission_state == 2  # NOT_STARTED
    assert gcs.command(224, -1.0, 1.0).result == mav.MAV_RESULT_ACCEPTED
    msgs = gcs.grant(1.5)
    assert {m.seq for m in _of(msgs, "MISSION_CURRENT")} == {2}, "-1 kept the item"
    assert gcs.t_ms == t_ms + 1500, "only the grant moved sim time"
