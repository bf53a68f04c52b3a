"""Road load, paper Eqs. 28-32: inertia, rolling, aerodynamic and grade forces [N], and the
wheel demand they make (shared by the PS-FHV and the comparison vehicles)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psfhv_opt.backend import NUMPY
from psfhv_opt.params import GRAVITY_M_S2, Vehicle

__all__ = ["road_load_forces_n", "tractive_force_n", "grade_angle_rad", "RoadDemand", "road_demand"]


def grade_angle_rad(grade_percent):
    """Road angle [rad] from a grade in percent (rise/run * 100)."""
    return np.arctan(np.asarray(grade_percent, dtype=float) / 100.0)


def road_load_forces_n(vehicle: Vehicle, speed_mps, accel_mps2, grade_rad=0.0, *, xp=NUMPY):
    """The four road-load forces [N] as a dict: inertia, rolling, aero, grade.

    Rolling resistance acts only while the car moves (it is a reaction, not a drive, at rest).
    Speed [m/s] and acceleration [m/s^2] may be CasADi expressions (``xp`` a CasADi
    namespace; the launch OCP uses them); the grade [rad] is a number or a numpy array.
    """
    if xp.is_numpy:
        speed, accel = np.asarray(speed_mps, dtype=float), np.asarray(accel_mps2, dtype=float)
    else:
        speed, accel = speed_mps, accel_mps2
    mass_kg = vehicle.mass_kg
    moving = speed > 0.0
    return {
        "inertia": mass_kg * accel,
        "rolling": xp.where(
            moving, vehicle.rolling_coefficient * mass_kg * GRAVITY_M_S2 * np.cos(grade_rad), 0.0
        ),
        "aero": 0.5
        * vehicle.air_density_kg_m3
        * vehicle.drag_coefficient
        * vehicle.frontal_area_m2
        * speed**2,
        "grade": mass_kg * GRAVITY_M_S2 * np.sin(grade_rad) + 0.0 * speed,
    }


def _total_force_n(forces: dict):
    return forces["inertia"] + forces["rolling"] + forces["aero"] + forces["grade"]


def tractive_force_n(vehicle: Vehicle, speed_mps, accel_mps2, grade_rad=0.0, *, xp=NUMPY):
    """Total force at the tyres [N]:
    F = M a + mu M g cos(theta) + rho cd A v^2 / 2 + M g sin(theta)."""
    return _total_force_n(road_load_forces_n(vehicle, speed_mps, accel_mps2, grade_rad, xp=xp))


@dataclass(frozen=True)
class RoadDemand:
    """What the road asks of the wheels for given motion (numpy arrays, SI units).

    The power terms are each road-load force times the speed; they sum to ``pwr_wheel_w``.
    """

    speed_mps: np.ndarray
    omega_wheel_rad_s: np.ndarray
    torque_wheel_nm: np.ndarray  # T_wheel = F r, no brake (negative when the car slows)
    pwr_wheel_w: np.ndarray  # T_wheel * omega_wheel
    pwr_inertia_w: np.ndarray
    pwr_rolling_w: np.ndarray
    pwr_aero_w: np.ndarray
    pwr_grade_w: np.ndarray


def road_demand(vehicle: Vehicle, speed_mps, accel_mps2, grade_rad=0.0) -> RoadDemand:
    """Wheel speed [rad/s], torque [N m] and power terms [W] for speed [m/s], acceleration
    [m/s^2] and grade [rad] (numpy; broadcasting). Every vehicle model starts from this."""
    speed = np.asarray(speed_mps, dtype=float)
    forces = road_load_forces_n(vehicle, speed, accel_mps2, grade_rad)
    force_n = _total_force_n(forces)
    return RoadDemand(
        speed_mps=speed,
        omega_wheel_rad_s=speed / vehicle.wheel_radius_m,
        torque_wheel_nm=force_n * vehicle.wheel_radius_m,
        pwr_wheel_w=force_n * speed,
        pwr_inertia_w=forces["inertia"] * speed,
        pwr_rolling_w=forces["rolling"] * speed,
        pwr_aero_w=forces["aero"] * speed,
        pwr_grade_w=forces["grade"] * speed,
    )
