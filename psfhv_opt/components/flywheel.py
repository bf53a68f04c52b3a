"""Flywheel energy storage: SOC, speed and energy from each other, and spin loss.

SOC = E / E_max = (w_fw / w_fw_max)^2, with E = I_fw w_fw^2 / 2 and w_fw = k_fw w_c2.
"""

from __future__ import annotations

import numpy as np

from psfhv_opt.backend import NUMPY
from psfhv_opt.map_files import spin_loss_table
from psfhv_opt.params import Flywheel

__all__ = [
    "energy_j_from_soc",
    "soc_from_energy_j",
    "omega_fw_rad_s_from_soc",
    "soc_from_omega_fw_rad_s",
    "spin_loss_w",
]


def energy_j_from_soc(flywheel: Flywheel, soc, *, xp=NUMPY):
    """Stored kinetic energy [J] at SOC [-]."""
    return soc * flywheel.energy_max_j


def soc_from_energy_j(flywheel: Flywheel, energy_j, *, xp=NUMPY):
    """SOC [-] from stored energy [J]."""
    return energy_j / flywheel.energy_max_j


def omega_fw_rad_s_from_soc(flywheel: Flywheel, soc, *, xp=NUMPY):
    """Rotor speed [rad/s] at SOC [-] (SOC below 0 is treated as 0)."""
    return flywheel.omega_max_rad_s * xp.sqrt(xp.clip(soc, 0.0))


def soc_from_omega_fw_rad_s(flywheel: Flywheel, omega_fw_rad_s, *, xp=NUMPY):
    """SOC [-] from rotor speed [rad/s]."""
    return (omega_fw_rad_s / flywheel.omega_max_rad_s) ** 2


def spin_loss_w(flywheel: Flywheel, omega_fw_rad_s, *, xp=NUMPY):
    """Spin loss [W] (bearings ~ w, windage ~ w^2), or the loaded curve, at rotor speed [rad/s]."""
    if flywheel.spin_loss_csv:
        speed, loss = spin_loss_table(flywheel.spin_loss_csv)
        if xp.symbolic:
            import casadi as ca

            fn = ca.interpolant("spin_loss_w", "bspline", [speed], loss)
            return fn(omega_fw_rad_s)
        return np.interp(omega_fw_rad_s, speed, loss)
    ratio = omega_fw_rad_s / flywheel.omega_max_rad_s
    windage = flywheel.spin_loss_windage_fraction
    return flywheel.spin_loss_at_max_w * ((1.0 - windage) * ratio + windage * ratio**2)
