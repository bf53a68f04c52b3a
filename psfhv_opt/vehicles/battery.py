"""HEV battery: an internal-resistance (Rint) model with constant open-circuit voltage.

    P_term = V_oc I - R I^2,   P_chem = V_oc I,   P_loss = R I^2,   dSOC/dt = -I / Q

A positive power discharges. With V_oc and R constant the stored energy is exactly
SOC * E_nom, so the energy balance closes by construction, and a step's SOC change
depends on the power only (the DP stage does not depend on the state). The numbers are
documented assumptions (docs/assumptions.md, "Comparison vehicles").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Battery", "current_a", "evaluate_battery"]


@dataclass(frozen=True)
class Battery:
    """Pack data: rated power [W], energy [kWh], voltage [V], SOC window [-], mass [kg]."""

    power_max_w: float = 50e3
    energy_kwh: float = 1.5
    voltage_oc_v: float = 288.0
    efficiency_at_power_max: float = 0.80  # sets R: at P_max the terminal voltage is 0.8 V_oc
    soc_min: float = 0.4
    soc_max: float = 0.8
    mass_kg: float = 210.0

    def __post_init__(self) -> None:
        for name in ("power_max_w", "energy_kwh", "voltage_oc_v", "mass_kg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"battery.{name} = {value!r}: must be a finite number > 0")
        if not 0.5 < self.efficiency_at_power_max < 1.0:
            raise ValueError(
                f"battery.efficiency_at_power_max = {self.efficiency_at_power_max!r}:"
                " allowed range is (0.5, 1)"
            )
        if not 0.0 <= self.soc_min < self.soc_max <= 1.0:
            raise ValueError(
                f"battery SOC window [{self.soc_min}, {self.soc_max}]: needs "
                "0 <= soc_min < soc_max <= 1"
            )

    @property
    def resistance_ohm(self) -> float:
        """Internal resistance [ohm] so that P_max is drawn at V_term = eta V_oc."""
        eta = self.efficiency_at_power_max
        return eta * (1.0 - eta) * self.voltage_oc_v**2 / self.power_max_w

    @property
    def energy_j(self) -> float:
        return self.energy_kwh * 3.6e6

    @property
    def charge_c(self) -> float:
        return self.energy_j / self.voltage_oc_v


def current_a(battery: Battery, pwr_terminal_w):
    """Current [A] (positive discharging) for a terminal power [W]; nan past V_oc^2 / 4R."""
    v, r = battery.voltage_oc_v, battery.resistance_ohm
    disc = v * v - 4.0 * r * np.asarray(pwr_terminal_w, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.where(disc >= 0, (v - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * r), np.nan)


def evaluate_battery(battery: Battery, pwr_terminal_w) -> dict:
    """Chemical power [W], loss [W], SOC rate [1/s] and feasibility at a terminal power [W]."""
    pwr = np.asarray(pwr_terminal_w, dtype=float)
    current = current_a(battery, pwr)
    feasible = np.isfinite(current) & (np.abs(pwr) <= battery.power_max_w * (1 + 1e-12))
    current = np.nan_to_num(current, nan=battery.voltage_oc_v / (2 * battery.resistance_ohm))
    pwr_chem = battery.voltage_oc_v * current
    return {
        "pwr_batt_chem_w": pwr_chem,
        "pwr_loss_battery_w": battery.resistance_ohm * current**2,
        "soc_rate_per_s": -current / battery.charge_c,
        "feasible": feasible,
    }
