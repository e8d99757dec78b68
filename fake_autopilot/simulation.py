"""The simulated vehicle, one fixed step at a time: control -> mixer -> dynamics -> sensors ->
estimator. Truth lives here; everything published goes through the estimator.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from math import remainder

from .battery import Battery
from .commander import Command
from .control import ControlCascade, ControlGains, ControlLimits, Estimate
from .dynamics import QuadrotorDynamics
from .estimator import Estimator, EstimatorConfig
from .geodesy import GeoOrigin
from .noise import Gaussian
from .params import ParamTable
from .rotation import euler_to_quat, quat_to_euler
from .sensors import GpsConfig, GpsSensor
from .vehicle import QuadParams
from .wind import WindConfig, WindModel


@dataclass
class Simulation:
    """Physics plus sensors plus estimator, advanced by ``step``."""

    origin: GeoOrigin
    params: ParamTable
    rng: random.Random
    dt: float = 0.004
    vehicle: QuadParams = field(default_factory=QuadParams)
    t: float = 0.0

    def __post_init__(self) -> None:
        p = self.params
        self.dynamics = QuadrotorDynamics(self.vehicle)
        self.truth = self.dynamics.state
        self.battery = Battery(self.vehicle)
        self.noise = Gaussian(self.rng)  # one for all the models: one kept deviate
        self.wind = WindModel(self._wind_config(), self.noise)
        self.gps = GpsSensor(self._gps_config(), self.noise)
        self.est = Estimator(EstimatorConfig(), self.noise)
        self.est.reset_to(self.truth.pn, self.truth.pe, self.truth.pd)
        self.limits = ControlLimits.for_vehicle(self.vehicle)
        self.control = ControlCascade(self.vehicle, self.limits, ControlGains())
        self.apply_params()
        self.est_q = (1.0, 0.0, 0.0, 0.0)
        self.est_euler = (0.0, 0.0, 0.0)
        self.wind_ned = (0.0, 0.0, 0.0)
        self.acc_ned = (0.0, 0.0, 0.0)
        self.motor_cmd = [0.0, 0.0, 0.0, 0.0]
        self.gps_events: list[tuple[float, str]] = []
        del p

    def _wind_config(self) -> WindConfig:
        p = self.params
        return WindConfig(
            p["SIM_WIND_N"], p["SIM_WIND_E"], p["SIM_WIND_D"], p["SIM_GUST_STD"], p["SIM_GUST_TAU"]
        )

    def _gps_config(self) -> GpsConfig:
        p = self.params
        return GpsConfig(
            noise_m=p["SIM_GPS_NOISE"],
            noise_tau_s=p["SIM_GPS_TAU"],
            rate_hz=p["SIM_GPS_RATE"],
            latency_s=p["SIM_GPS_LAT"],
            satellites=int(p["SIM_GPS_SATS"]),
        )

    def apply_params(self) -> None:
        """Push parameter values into the models (called at start and on every change)."""
        p = self.params
        lim = self.limits
        lim.xy_vel_max = p["MPC_XY_VEL_MAX"]
        lim.z_vel_max_up = p["MPC_Z_VEL_MAX_UP"]
        lim.z_vel_max_dn = p["MPC_Z_VEL_MAX_DN"]
        lim.tilt_max_rad = math.radians(p["MPC_TILTMAX_AIR"])
        self.wind.config = self._wind_config()
        self.gps.config = self._gps_config()
        self.est.config.noaid_timeout_s = p["EKF2_NOAID_TOUT"] * 1e-6
        self.est.config.att_noise_rad = math.radians(p["SIM_ATT_NOISE"])
        self.est.config.acc_bias_rw = p["SIM_ACC_BIAS"]

    @property
    def yaw_est(self) -> float:
        return self.est_euler[2]

    def estimate(self) -> Estimate:
        s, e, q = self.truth, self.est, self.est_q
        return Estimate(e.pn, e.pe, e.pd, e.vn, e.ve, e.vd, q[0], q[1], q[2], q[3], s.p, s.q, s.r)

    def step(self, setpoint: Command, armed: bool, landed: bool = False) -> None:
        """Advance one ``dt``: control (on the estimate) -> physics -> sensors -> estimator.

        ``landed`` (the commander's land detector) lets the cascade idle on the ground and run
        PX4's takeoff ramp when a climb is commanded."""
        dt = self.dt
        s = self.truth
        if setpoint is None or not armed:
            self.motor_cmd = [0.0, 0.0, 0.0, 0.0]
            self.control.reset()
        elif isinstance(setpoint, str):  # "idle" (not ==: a setpoint's dataclass __eq__ is Python)
            self.motor_cmd = self.control.idle()
        else:
            self.motor_cmd = self.control.update(dt, self.estimate(), setpoint, landed)
        vn0, ve0, vd0 = s.vn, s.ve, s.vd
        self.wind_ned = self.wind.step(dt)
        self.dynamics.step(dt, self.motor_cmd, self.wind_ned)
        self.t += dt
        self.acc_ned = ((s.vn - vn0) / dt, (s.ve - ve0) / dt, (s.vd - vd0) / dt)
        self.battery.step(dt, self.dynamics.total_thrust_n)
        # Sensors and estimator.
        fix = self.gps.step(self.t, (s.pn, s.pe, s.pd, s.vn, s.ve, s.vd))
        self.est.predict(self.t, dt, self.acc_ned, s.pd)
        if fix is not None:
            event = self.est.fuse_gps(self.t, fix)
            if event in ("reset", "recovered"):
                self.gps_events.append((self.t, event))
        er, ep, ey = self.est.attitude_error(dt)
        roll, pitch, yaw = quat_to_euler(s.qw, s.qx, s.qy, s.qz)
        self.true_euler = (roll, pitch, yaw)
        self.est_euler = (roll + er, pitch + ep, remainder(yaw + ey, math.tau))
        self.est_q = euler_to_quat(*self.est_euler)
