"""Physical parameters of the simulated quadrotor.

The default :class:`QuadParams` describes a ~1.5 kg, 450 mm-diagonal carbon X
quadrotor (F450 / Iris class): four 2212 920KV brushless motors with 10x4.5"
(1045) props on a 4S 5000 mAh LiPo.  All numbers are SI unless the field name
says otherwise.  The model is deliberately simple (steady-state prop
coefficients, first-order motor lag, lumped drag) but every coefficient is in
the range published for this class of airframe:

* Mass / inertia: PX4's Gazebo ``iris`` model (1.5 kg, Ixx = Iyy = 0.029 kg·m²,
  Izz = 0.055 kg·m²), which is a 550 mm Iris; a 450 mm frame with the same mass
  has very similar numbers because most of the inertia is the battery and the
  motors at the arm tips (4 × 60 g × 0.159² m² ≈ 0.006 kg·m² per axis from the
  motors alone, plus frame, arms and payload).
* Propulsion: bench tables for a 2212/920KV motor with a 10x4.5 prop on a loaded
  4S pack give ~0.75 kgf (7.4 N) at ~10 500 rpm (1100 rad/s) full throttle, i.e.
  ``k_thrust`` ≈ 6.1e-6 N/(rad/s)² — the same order as the Iris model
  (5.84e-6 N/(rad/s)², 1100 rad/s).  Thrust-to-weight is therefore ≈ 2.0 and the
  hover throttle ≈ 0.5.
* Prop reaction torque: ``k_torque / k_thrust = C_Q·D / C_T`` with C_T ≈ 0.11 and
  C_P ≈ 0.045 (C_Q = C_P / 2π) for a 10x4.5 prop, D = 0.254 m → 0.0165 m.
* Motor lag: 50 ms first-order time constant on rotor speed (typical for a
  1045 prop on a 2212 motor with a standard ESC).
* Drag: lumped rotor-induced linear drag (≈0.17 N per m/s per kg, as measured on
  quadrotors of this size) plus bluff-body quadratic drag ½·ρ·Cd·A with
  A ≈ 0.05 m² (side) / 0.10 m² (top), Cd ≈ 1.  With these, 4 m/s needs ≈ 6° of
  tilt, 12 m/s ≈ 26° and the 45° tilt limit gives ≈ 18 m/s in level flight.
* Battery: 4S 5000 mAh LiPo, ≈ 30 mΩ pack resistance, momentum-theory hover
  power with a figure of merit and a motor/ESC efficiency chosen so that the
  pack's usable capacity lasts ≈ 11–12 minutes in hover (≈ 300 W, 20 A).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

GRAVITY_M_S2 = 9.80665
"""Standard gravity (PX4's CONSTANTS_ONE_G)."""

AIR_DENSITY_KG_M3 = 1.225
"""ISA sea-level air density."""


@dataclass(frozen=True, slots=True)
class QuadParams:
    """Airframe, propulsion, aerodynamic, ground and battery parameters.

    Motor numbering / geometry follows PX4's quad X: motor 1 front-right (CCW),
    2 rear-left (CCW), 3 front-left (CW), 4 rear-right (CW); every motor sits at
    ``arm_length_m`` from the centre, 45° off the body axes.
    """

    # --- rigid body -------------------------------------------------------
    mass_kg: float = 1.5
    """Take-off mass incl. the 4S 5000 mAh pack (~0.55 kg) and a small payload."""
    arm_length_m: float = 0.225
    """Centre-to-motor distance (450 mm motor-to-motor diagonal)."""
    ixx: float = 0.029
    """Roll inertia, kg·m² (PX4 Gazebo iris: 0.029125)."""
    iyy: float = 0.029
    """Pitch inertia, kg·m² (PX4 Gazebo iris: 0.029125)."""
    izz: float = 0.055
    """Yaw inertia, kg·m² (PX4 Gazebo iris: 0.055225)."""

    # --- propulsion -------------------------------------------------------
    k_thrust: float = 6.1e-6
    """Thrust coefficient, N/(rad/s)²: T = k_thrust·ω² (7.38 N at 1100 rad/s)."""
    k_torque: float = 1.0e-7
    """Prop drag-torque coefficient, N·m/(rad/s)²: Q = k_torque·ω² (ratio 0.0165 m)."""
    motor_tau_s: float = 0.05
    """First-order time constant of the rotor speed response to a command step."""
    motor_omega_min: float = 150.0
    """Idle speed of an armed motor, rad/s (≈1430 rpm, ≈2 % of max thrust)."""
    motor_omega_max: float = 1100.0
    """Full-throttle rotor speed on a loaded 4S pack, rad/s (≈10 500 rpm)."""

    # --- aerodynamics -----------------------------------------------------
    drag_linear_xy: float = 0.25
    """Horizontal linear (rotor-induced) drag, N per m/s of air-relative speed."""
    drag_linear_z: float = 0.4
    """Vertical linear drag, N per m/s of air-relative speed."""
    drag_quadratic_xy: float = 0.03
    """Horizontal quadratic drag ½ρ·Cd·A (A≈0.05 m², Cd≈1), N per (m/s)²."""
    drag_quadratic_z: float = 0.06
    """Vertical quadratic drag ½ρ·Cd·A (A≈0.10 m², Cd≈1), N per (m/s)²."""
    drag_rotational_rp: float = 0.005
    """Roll/pitch aerodynamic damping, N·m per rad/s."""
    drag_rotational_yaw: float = 0.005
    """Yaw aerodynamic damping, N·m per rad/s."""

    # --- ground contact ---------------------------------------------------
    ground_friction_static: float = 0.8
    """Static Coulomb friction coefficient of the landing gear on grass/concrete."""
    ground_friction_kinetic: float = 0.6
    """Sliding Coulomb friction coefficient."""
    ground_contact_radius_m: float = 0.1
    """Effective lever arm of the gear feet for yaw friction torque, m."""

    # --- battery ----------------------------------------------------------
    battery_capacity_mah: float = 5000.0
    """Rated capacity of the pack."""
    battery_cells: int = 4
    """Series cell count (4S)."""
    battery_usable_fraction: float = 0.8
    """Fraction of the rated capacity between 'full' and 'empty' (3.5 V/cell)."""
    battery_internal_resistance_ohm: float = 0.03
    """Pack DC internal resistance (≈7.5 mΩ per cell incl. wiring)."""
    battery_polarization_ohm: float = 0.01
    """Extra slow (RC) sag resistance of the pack."""
    battery_polarization_tau_s: float = 20.0
    """Time constant of the slow sag."""
    prop_diameter_m: float = 0.254
    """Prop diameter (10") used for the momentum-theory power model."""
    prop_figure_of_merit: float = 0.45
    """Hover figure of merit of a 1045 slow-fly prop."""
    motor_esc_efficiency: float = 0.6
    """Electrical→shaft efficiency of motor + ESC at hover load."""
    avionics_power_w: float = 5.0
    """Flight controller, receiver, telemetry radio, GPS."""

    # --- derived ----------------------------------------------------------
    @property
    def weight_n(self) -> float:
        """m·g in newtons."""
        return self.mass_kg * GRAVITY_M_S2

    @property
    def motor_offset_m(self) -> float:
        """Body x / y offset of each motor (arm·cos 45°)."""
        return self.arm_length_m * math.sqrt(0.5)

    @property
    def max_thrust_per_motor_n(self) -> float:
        """Steady thrust of one motor at full command, N."""
        return self.k_thrust * self.motor_omega_max**2

    @property
    def max_total_thrust_n(self) -> float:
        """Steady thrust of all four motors at full command, N."""
        return 4.0 * self.max_thrust_per_motor_n

    @property
    def thrust_to_weight(self) -> float:
        """Maximum total thrust over weight."""
        return self.max_total_thrust_n / self.weight_n

    @property
    def hover_thrust_fraction(self) -> float:
        """Normalized collective thrust (0..1) that balances gravity."""
        return self.weight_n / self.max_total_thrust_n

    @property
    def idle_command(self) -> float:
        """Normalized motor command that corresponds to the idle speed."""
        return (self.motor_omega_min / self.motor_omega_max) ** 2

    @property
    def max_roll_torque_nm(self) -> float:
        """Body torque for a normalized roll (or pitch) demand of 1, N·m.

        A demand of 1 drives one side of the X to full command and the other to 0
        (see :class:`fake_autopilot.mixer.QuadXMixer`).
        """
        return 2.0 * self.motor_offset_m * self.max_thrust_per_motor_n

    @property
    def max_yaw_torque_nm(self) -> float:
        """Body torque for a normalized yaw demand of 1, N·m."""
        return 2.0 * self.k_torque * self.motor_omega_max**2

    @property
    def prop_disk_area_m2(self) -> float:
        """Area of one prop disk."""
        return math.pi * (0.5 * self.prop_diameter_m) ** 2

    def horizontal_drag_n(self, airspeed_m_s: float) -> float:
        """Horizontal drag force magnitude at a horizontal airspeed, N."""
        v = abs(airspeed_m_s)
        return self.drag_linear_xy * v + self.drag_quadratic_xy * v * v

    def level_speed_at_tilt(self, tilt_rad: float) -> float:
        """Steady level-flight airspeed reached at a constant tilt, m/s.

        Solves m·g·tan(tilt) = c1·v + c2·v² (the vertical thrust component
        balancing gravity exactly), ignoring thrust saturation.
        """
        force = self.weight_n * math.tan(tilt_rad)
        c1, c2 = self.drag_linear_xy, self.drag_quadratic_xy
        if c2 <= 0.0:
            return force / c1
        return (-c1 + math.sqrt(c1 * c1 + 4.0 * c2 * force)) / (2.0 * c2)

    def vertical_terminal_speed(self) -> float:
        """Terminal descent speed with the motors stopped, m/s."""
        c1, c2 = self.drag_linear_z, self.drag_quadratic_z
        w = self.weight_n
        if c2 <= 0.0:
            return w / c1
        return (-c1 + math.sqrt(c1 * c1 + 4.0 * c2 * w)) / (2.0 * c2)
