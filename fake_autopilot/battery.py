"""LiPo battery model: state of charge, voltage sag and current from rotor thrust.

Power model (momentum theory, four equal rotors sharing the total thrust T)::

    P_shaft = 4 · (T/4)^1.5 / sqrt(2·ρ·A) / FM = T^1.5 / (2·sqrt(2·ρ·A)·FM)
    P_elec  = P_shaft / η_motor_esc + P_avionics

With the default :class:`~fake_autopilot.vehicle.QuadParams` (1.5 kg, 10" props,
FM 0.45, η 0.6) hover needs ≈ 300 W, i.e. ≈ 20 A from a 4S pack, so the usable
80 % of 5000 mAh lasts ≈ 11.5 min.  Forward-flight induced-power savings are not
modelled (conservative).

Terminal voltage: ``V = OCV(soc) − I·R0 − V_pol`` where ``V_pol`` is a first-order
polarization sag (``R_pol``, ``tau``).  The current is solved exactly from
``P = V·I`` each step (quadratic in I).
"""

from __future__ import annotations

import math
from bisect import bisect_left

from fake_autopilot.vehicle import AIR_DENSITY_KG_M3, QuadParams

# Open-circuit cell voltage versus *usable* state of charge (0 = "empty" at the
# usable-capacity limit, 1 = full).  Negative SOC is the protective reserve below
# "empty"; the curve keeps falling there so a pack run past empty visibly sags.
_OCV_TABLE: tuple[tuple[float, float], ...] = (
    (-0.25, 3.00),
    (0.00, 3.50),
    (0.05, 3.61),
    (0.10, 3.68),
    (0.20, 3.73),
    (0.30, 3.77),
    (0.40, 3.80),
    (0.50, 3.84),
    (0.60, 3.88),
    (0.70, 3.93),
    (0.80, 4.00),
    (0.90, 4.08),
    (1.00, 4.20),
)
_OCV_SOC = tuple(soc for soc, _ in _OCV_TABLE)


def cell_ocv(soc: float) -> float:
    """Open-circuit voltage of one cell at a usable state of charge (clamped table)."""
    table = _OCV_TABLE
    if soc <= table[0][0]:
        return table[0][1]
    if soc >= table[-1][0]:
        return table[-1][1]
    i = bisect_left(_OCV_SOC, soc)  # the first breakpoint at or above soc (i >= 1)
    (s0, v0), (s1, v1) = table[i - 1], table[i]
    return v0 + (v1 - v0) * (soc - s0) / (s1 - s0)


class Battery:
    """4S LiPo pack drained by the rotors' mechanical power.

    ``remaining_pct`` runs from 100 (full) to 0 ("empty": the usable fraction of
    the rated capacity has been drawn, ≈3.5 V/cell open-circuit).
    """

    __slots__ = (
        "_k_power",
        "_min_soc",
        "_usable_mah",
        "consumed_mah",
        "current_a",
        "params",
        "power_w",
        "v_pol",
        "voltage_v",
    )

    def __init__(self, params: QuadParams, remaining_pct: float = 100.0) -> None:
        self.params = params
        self._usable_mah = params.battery_capacity_mah * params.battery_usable_fraction
        # Pack can physically go below "empty" down to the bottom of the OCV table.
        self._min_soc = -(1.0 - params.battery_usable_fraction) / params.battery_usable_fraction
        self._k_power = 1.0 / (
            2.0
            * math.sqrt(2.0 * AIR_DENSITY_KG_M3 * params.prop_disk_area_m2)
            * params.prop_figure_of_merit
            * params.motor_esc_efficiency
        )
        self.consumed_mah = 0.0
        self.current_a = 0.0
        self.power_w = 0.0
        self.v_pol = 0.0
        self.voltage_v = 0.0
        self.reset(remaining_pct)

    def reset(self, remaining_pct: float = 100.0) -> None:
        """Set a rested pack at ``remaining_pct`` percent."""
        frac = min(max(remaining_pct, 0.0), 100.0) / 100.0
        self.consumed_mah = (1.0 - frac) * self._usable_mah
        self.current_a = 0.0
        self.power_w = 0.0
        self.v_pol = 0.0
        self.voltage_v = self.open_circuit_voltage_v

    @property
    def soc(self) -> float:
        """Usable state of charge (1 = full, 0 = empty, negative = into the reserve)."""
        return max(1.0 - self.consumed_mah / self._usable_mah, self._min_soc)

    @property
    def remaining_pct(self) -> float:
        """Remaining usable capacity in percent, 0..100."""
        return min(max(self.soc * 100.0, 0.0), 100.0)

    @property
    def remaining(self) -> float:
        """Remaining usable capacity as a fraction 0..1 (MAVLink/PX4 style)."""
        return self.remaining_pct / 100.0

    @property
    def open_circuit_voltage_v(self) -> float:
        """Rested pack voltage at the present state of charge."""
        return cell_ocv(self.soc) * self.params.battery_cells

    def electrical_power_w(self, total_thrust_n: float) -> float:
        """Electrical power drawn for a given total rotor thrust, W."""
        t = total_thrust_n if total_thrust_n > 0.0 else 0.0
        return t * math.sqrt(t) * self._k_power + self.params.avionics_power_w

    def step(self, dt: float, total_thrust_n: float) -> None:
        """Advance by ``dt`` seconds while the rotors produce ``total_thrust_n`` newtons."""
        p = self.params
        power = self.electrical_power_w(total_thrust_n)
        e = self.open_circuit_voltage_v - self.v_pol
        r0 = p.battery_internal_resistance_ohm
        disc = e * e - 4.0 * r0 * power
        # Beyond the pack's maximum power point the current saturates at E / 2R.
        current = (e - math.sqrt(disc)) / (2.0 * r0) if disc > 0.0 else e / (2.0 * r0)
        self.current_a = current
        self.voltage_v = e - current * r0
        self.power_w = self.voltage_v * current
        a = 1.0 - math.exp(-dt / p.battery_polarization_tau_s)
        self.v_pol += (current * p.battery_polarization_ohm - self.v_pol) * a
        self.consumed_mah += current * dt * (1000.0 / 3600.0)
