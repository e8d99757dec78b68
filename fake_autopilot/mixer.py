"""PX4 quad-X mixer with roll/pitch-priority saturation handling (airmode-like).

Inputs are normalized torque demands ``roll, pitch, yaw`` (≈ −1..1) and the
collective ``thrust`` (0..1, such that ``thrust · 4 · T_motor_max`` is the total
thrust).  Outputs are four motor commands in ``[idle, 1]`` in PX4 order
(1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW), to be fed
to :meth:`fake_autopilot.dynamics.QuadrotorDynamics.step` whose steady thrust is
linear in the command.

Effectiveness (per motor, added to the collective)::

    motor:   1      2      3      4
    roll  : -0.5   +0.5   +0.5   -0.5     (+roll = right side down)
    pitch : +0.5   -0.5   +0.5   -0.5     (+pitch = nose up)
    yaw   : +0.5   +0.5   -0.5   -0.5     (+yaw = nose right; CCW props 1/2 faster)

so a demand of 1 on one axis drives one pair of motors to full and the other to
zero around a 0.5 collective (``QuadParams.max_roll_torque_nm`` /
``max_yaw_torque_nm`` give the physical torques).

Saturation priority (like PX4's ``MC_AIRMODE = 1`` roll/pitch airmode):

1. roll/pitch first: if ``|roll| + |pitch|`` exceeds the output range both are
   scaled down together (the torque *direction* is kept);
2. the collective is then shifted — up or down — just enough for the roll/pitch
   differential to fit in ``[idle, 1]`` (this is the airmode part: at zero
   thrust roll/pitch authority is kept by raising the collective);
3. yaw is added last and shed (clipped) to the room that is left, where
4. the collective may be *reduced* (never increased) by at most
   ``yaw_headroom`` (PX4: 15 %) to make room for yaw at high thrust.
"""

from __future__ import annotations


class QuadXMixer:
    """Normalized torque/thrust → four motor commands, roll/pitch priority."""

    __slots__ = ("idle", "sat_neg", "sat_pos", "yaw_headroom")

    def __init__(self, idle: float = 0.0, yaw_headroom: float = 0.15) -> None:
        self.idle = idle
        """Lowest output (motor idle command while armed)."""
        self.yaw_headroom = yaw_headroom
        self.sat_pos = [False, False, False]
        """Per axis (roll, pitch, yaw): a positive demand was not fully delivered."""
        self.sat_neg = [False, False, False]
        """Per axis (roll, pitch, yaw): a negative demand was not fully delivered."""

    def mix(self, roll: float, pitch: float, yaw: float, thrust: float) -> list[float]:
        """Return 4 motor commands in ``[idle, 1]``; updates :attr:`sat_pos`/:attr:`sat_neg`."""
        lo = self.idle
        span = 1.0 - lo
        sat_pos = self.sat_pos
        sat_neg = self.sat_neg

        # 1. roll/pitch: scale down together if the differential does not fit
        spread = abs(roll) + abs(pitch)
        rp_sat = spread > span
        if rp_sat:
            k = span / spread
            roll *= k
            pitch *= k
        sat_pos[0] = rp_sat and roll > 0.0
        sat_neg[0] = rp_sat and roll < 0.0
        sat_pos[1] = rp_sat and pitch > 0.0
        sat_neg[1] = rp_sat and pitch < 0.0
        hr = 0.5 * roll
        hp = 0.5 * pitch
        d0 = hp - hr
        d1 = hr - hp
        d2 = hr + hp
        d3 = -hr - hp
        half = 0.5 * (spread if not rp_sat else span)

        # 2. collective shifted (both ways) so that the roll/pitch differential fits
        if thrust < lo + half:
            thrust = lo + half
        elif thrust > 1.0 - half:
            thrust = 1.0 - half
        o0 = thrust + d0
        o1 = thrust + d1
        o2 = thrust + d2
        o3 = thrust + d3

        # 3./4. yaw last, shed to the room left; the collective may be lowered by up
        # to ``yaw_headroom`` (never raised) to make room for it.
        if yaw >= 0.0:
            up = o0 if o0 > o1 else o1
            dn = o2 if o2 < o3 else o3
        else:
            up = o2 if o2 > o3 else o3
            dn = o0 if o0 < o1 else o1
        dstar = 0.5 * (dn - lo - 1.0 + up)
        if dstar < 0.0:
            dstar = 0.0
        elif dstar > self.yaw_headroom:
            dstar = self.yaw_headroom
        hmax = min(1.0 - up + dstar, dn - lo - dstar)
        if hmax < 0.0:
            hmax = 0.0
        hy = 0.5 * abs(yaw)
        ysat = hy > hmax
        if ysat:
            hy = hmax
        sat_pos[2] = ysat and yaw > 0.0
        sat_neg[2] = ysat and yaw < 0.0
        red = up + hy - 1.0
        if red < 0.0:
            red = 0.0
        if yaw < 0.0:
            hy = -hy
        o0 += hy - red
        o1 += hy - red
        o2 -= hy + red
        o3 -= hy + red
        return [
            lo if o0 < lo else (1.0 if o0 > 1.0 else o0),
            lo if o1 < lo else (1.0 if o1 > 1.0 else o1),
            lo if o2 < lo else (1.0 if o2 > 1.0 else o2),
            lo if o3 < lo else (1.0 if o3 > 1.0 else o3),
        ]
