"""Road load, paper Eqs. 28-32: inertia, rolling, aerodynamic and grade forces [N]."""

from __future__ import annotations

import numpy as np

from psfhv_opt._backend import ops
from psfhv_opt.params import GRAVITY_M_S2, Vehicle

__all__ = ["road_load_forces_n", "tractive_force_n", "grade_angle_rad"]


def grade_angle_rad(grade_percent):
    """Road angle [rad] from a grade in percent (rise/run * 100)."""
    return np.arctan(np.asarray(grade_percent, dtype=float) / 100.0)


def road_load_forces_n(vehicle: Vehicle, speed_mps, accel_mps2, grade_rad=0.0):
    """The four road-load forces [N] as a dict: inertia, rolling, aero, grade.

    Rolling resistance acts only while the car moves (it is a reaction, not a drive, at rest).
    A CasADi speed or acceleration gives CasADi forces (the launch OCP uses them).
    """
    xp = ops(speed_mps, accel_mps2)
    if xp.symbolic:
        speed, accel = speed_mps, accel_mps2
    else:
        speed, accel = np.asarray(speed_mps, dtype=float), np.asarray(accel_mps2, dtype=float)
    mass_kg = vehicle.mass_kg
    moving = speed > 0.0
    return {
        "inertia": mass_kg * accel,
        "rolling": xp.where(moving, vehicle.rolling_coefficient * mass_kg * GRAVITY_M_S2
                            * np.cos(grade_rad), 0.0),
        "aero": 0.5 * vehicle.air_density_kg_m3 * vehicle.drag_coefficient
        * vehicle.frontal_area_m2 * speed ** 2,
        "grade": mass_kg * GRAVITY_M_S2 * np.sin(grade_rad) + 0.0 * speed,
    }


def tractive_force_n(vehicle: Vehicle, speed_mps, accel_mps2, grade_rad=0.0):
    """Total force at the tyres [N], F = M a + mu M g cos(theta) + rho cd A v^2 / 2 + M g sin(theta)."""
    forces = road_load_forces_n(vehicle, speed_mps, accel_mps2, grade_rad)
    return forces["inertia"] + forces["rolling"] + forces["aero"] + forces["grade"]
