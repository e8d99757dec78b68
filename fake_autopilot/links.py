"""The second MAVLink link (``--gcs URL``): a ground station beside the API link, as PX4 SITL
talks to the offboard API on UDP 14540 and to QGroundControl on 14550 at the same time.

Both links see the same vehicle. The GCS link has its own telemetry schedule (PX4 keeps one per
MAVLink instance: a SET_MESSAGE_INTERVAL from the GCS changes the GCS's streams only), its own
heartbeats (announced at once on a mode, arming or landed-state change, and on the wall clock
while lockstep time stands), and the vehicle's status texts and parameter re-broadcasts. A
command, parameter or request from the GCS is answered on the GCS link only; one from the API
link on the API link only.

The GCS link never touches time: LOCKSTEP grants on it are ignored, its messages are handled
between grants at the current sim time, it draws nothing from the simulation's generators and it
is outside the link-fault model (``SIM_LINK_*`` and the fault timeline act on the API link). Its
heartbeats do not count for ``--exit-after-gcs-loss`` (that watches the API link's client).
It is not in ``--tlog`` (the tlog records the API link).
"""

from __future__ import annotations

import contextlib
import random
from typing import TYPE_CHECKING, Any, Protocol

from .link import Endpoint, LinkError, MavlinkLink
from .lockstep import is_control
from .mavlink import mav
from .telemetry import HEARTBEAT_MIN_WALL_HZ, Telemetry

if TYPE_CHECKING:
    from .commander import Commander
    from .simulation import Simulation


class Vehicle(Protocol):
    """What the GCS link uses of the autopilot (``autopilot.FakeAutopilot``)."""

    sim: Simulation
    commander: Commander

    def epoch_s(self, t_sim: float) -> float: ...

    def handle(self, msg: Any) -> None: ...

    def answering_on(
        self, outbox: list[Any], telemetry: Telemetry
    ) -> contextlib.AbstractContextManager[list[Any]]: ...


GCS_SEED_OFFSET = 2  # the API link draws from seed + 1


class GcsLink:
    """The GCS link of one autopilot: a socket, a telemetry schedule and an outbox."""

    def __init__(
        self, ap: Vehicle, endpoint: Endpoint, seed: int, signing_key: bytes | None
    ) -> None:
        self.ap = ap
        try:
            self.link = MavlinkLink(
                endpoint, 1, 1, random.Random(seed + GCS_SEED_OFFSET), None, None, signing_key
            )
        except LinkError as e:
            raise LinkError(f"--gcs: {e}") from None
        self.telemetry = Telemetry(ap.sim, ap.commander, ap.epoch_s)
        self.outbox: list[Any] = []
        self._api_outbox: list[Any] | None = None  # set while a GCS message is handled
        self._state: tuple[Any, ...] | None = None
        self._home_count = -1

    @property
    def sock(self) -> Any:
        return self.link.sock

    # -- incoming ------------------------------------------------------------------------------
    def poll(self) -> None:
        """Handle what the GCS sent (at most one ``receive``'s share, at the current sim time)."""
        ap = self.ap
        for msg in self.link.receive(ap.sim.t):
            if is_control(msg) or msg.get_msgId() == mav.MAVLINK_MSG_ID_HEARTBEAT:
                continue  # time is the API link's; so is the GCS-loss watchdog
            self._handle(msg)

    def _handle(self, msg: Any) -> None:
        """Dispatch as the API link does, with the autopilot's outbox and telemetry being this
        link's for the time of the call: every answer goes back here."""
        with self.ap.answering_on(self.outbox, self.telemetry) as api_outbox:
            self._api_outbox = api_outbox
            try:
                self.ap.handle(msg)
            finally:
                self._api_outbox = None

    # -- outgoing ------------------------------------------------------------------------------
    def broadcast(self, msg: Any) -> None:
        """Queue ``msg`` for this link too (status texts, parameter re-broadcasts); while a GCS
        message is handled the autopilot's outbox is this one, so the API link's gets it."""
        if self._api_outbox is not None:
            self._api_outbox.append(msg)
        else:
            self.outbox.append(msg)

    def _state_changes(self, wall: float) -> None:
        """Heartbeat and EXTENDED_SYS_STATE at once on a change, HOME_POSITION when home moves."""
        c = self.ap.commander
        state = (c.armed, c.mode, c.in_air, c.landed_state, c.failsafe, c.blind)
        if state != self._state:
            self._state = state
            self.outbox.append(self.telemetry.heartbeat_now(wall))
            self.outbox.append(self.telemetry.extended_sys_state())
        if c.home_set_count != self._home_count:
            self._home_count = c.home_set_count
            home = self.telemetry.home_position()
            if home is not None:
                self.outbox.append(home)

    def step(self, t: float, wall: float) -> None:
        """After a simulation step: state changes, due telemetry, the outbox."""
        self._state_changes(wall)
        self.outbox.extend(self.telemetry.due(t, wall))
        self._send(t)

    def between_grants(self, wall: float) -> None:
        """While lockstep time stands: answers, state changes, wall-clock heartbeats."""
        self._state_changes(wall)
        if wall - self.telemetry.last_heartbeat_wall >= 1.0 / HEARTBEAT_MIN_WALL_HZ:
            self.outbox.append(self.telemetry.heartbeat_now(wall))
        self._send(self.ap.sim.t)
        self.link.flush()

    def _send(self, t: float) -> None:
        for msg in self.outbox:
            self.link.send(msg, t, faulted=False)
        self.outbox.clear()

    def flush(self) -> None:
        self.link.flush()

    def close(self) -> None:
        self.link.close()
