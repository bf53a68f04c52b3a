"""Electric machine (motor or generator with its inverter): torque limit and loss map.

Loss [W], always >= 0 in either direction of power flow:

    P_loss = P_max * (c_cu (T / T_max)^2 + c_fe (w / w_max) + c_w (w / w_max)^2) + c_inv |T w|

copper ~ torque^2, iron ~ speed, windage ~ speed^2, inverter ~ power. Electrical power
is P_elec = T w + P_loss (motoring positive). The coefficients are documented
assumptions that give a 93-95 % peak and ~89 % at the rated corner point
(docs/assumptions.md, "Comparison vehicles").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from psfhv_opt.params import RPM_TO_RAD_S

__all__ = ["ElectricMachine", "torque_max_nm", "loss_w", "electrical_power_w"]


@dataclass(frozen=True)
class ElectricMachine:
    """Rated power [W], peak torque [N m], top speed [rpm], loss coefficients [-], mass [kg]."""

    power_max_w: float
    torque_max_nm: float
    speed_max_rpm: float
    mass_kg: float
    loss_copper: float = 0.08
    loss_iron: float = 0.004
    loss_windage: float = 0.002
    loss_inverter: float = 0.03

    def __post_init__(self) -> None:
        for name in ("power_max_w", "torque_max_nm", "speed_max_rpm", "mass_kg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"machine.{name} = {value!r}: must be a finite number > 0")
        for name in ("loss_copper", "loss_iron", "loss_windage", "loss_inverter"):
            value = getattr(self, name)
            if not 0.0 <= value < 0.5:
                raise ValueError(f"machine.{name} = {value!r}: allowed range is [0, 0.5)")
        if self.speed_base_rpm >= self.speed_max_rpm:
            raise ValueError(
                f"machine: base speed {self.speed_base_rpm:.0f} rpm (P/T) must be "
                f"below speed_max_rpm = {self.speed_max_rpm}"
            )

    @property
    def omega_max_rad_s(self) -> float:
        return self.speed_max_rpm * RPM_TO_RAD_S

    @property
    def speed_base_rpm(self) -> float:
        return self.power_max_w / self.torque_max_nm / RPM_TO_RAD_S


def torque_max_nm(machine: ElectricMachine, omega_rad_s):
    """Peak torque [N m] at speed [rad/s]: constant to base speed, then constant power."""
    w = np.abs(np.asarray(omega_rad_s, dtype=float))
    return np.minimum(machine.torque_max_nm, machine.power_max_w / np.maximum(w, 1e-9))


def loss_w(machine: ElectricMachine, omega_rad_s, torque_nm):
    """Machine plus inverter loss [W] at speed [rad/s] and torque [N m]."""
    w = np.abs(np.asarray(omega_rad_s, dtype=float))
    t = np.asarray(torque_nm, dtype=float)
    x = w / machine.omega_max_rad_s
    return machine.power_max_w * (
        machine.loss_copper * (t / machine.torque_max_nm) ** 2
        + machine.loss_iron * x
        + machine.loss_windage * x * x
    ) + machine.loss_inverter * np.abs(t * w)


def electrical_power_w(machine: ElectricMachine, omega_rad_s, torque_nm):
    """Electrical power [W] drawn (positive) or delivered (negative) at the DC bus."""
    w = np.asarray(omega_rad_s, dtype=float)
    return np.asarray(torque_nm, dtype=float) * w + loss_w(machine, w, torque_nm)
