"""Drivability and gradeability (paper Sec. 4.3): the top speed where the sustainable
wheel torque meets the road load, and the steepest grade at a speed under three limits."""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from psfhv_opt.components.road_load import tractive_force_n
from psfhv_opt.params import PSFHV, RPM_TO_RAD_S
from psfhv_opt.performance.common import MPS_PER_KMH, Traction, check_soc
from psfhv_opt.performance.torque_map import (
    load_torque_wheel_nm,
    max_output_torque,
    max_wheel_torque_steady_nm,
)

__all__ = ["top_speed", "gradeability"]


def top_speed(params: PSFHV, grade_percent: float = 0.0, n_points: int = 2001) -> dict:
    """Top speed where the sustainable wheel torque meets the road load on a grade [%]."""
    if not (math.isfinite(grade_percent) and 0.0 <= grade_percent <= 100.0):
        raise ValueError(f"grade_percent = {grade_percent!r}: allowed range is [0, 100]")

    def surplus_nm(speed):
        return max_wheel_torque_steady_nm(params, speed, n_points) - load_torque_wheel_nm(
            params, speed, grade_percent
        )

    speeds = np.linspace(0.5, 120.0, 240)
    values = surplus_nm(speeds)
    positive = np.flatnonzero(values > 0)
    if positive.size == 0:
        return {"top_speed_kmh": 0.0, "grade_percent": grade_percent, "limited_by": "none"}
    last = positive[-1]
    if last == speeds.size - 1:
        return {
            "top_speed_kmh": speeds[-1] * 3.6,
            "grade_percent": grade_percent,
            "limited_by": "speed grid end",
        }
    v_top = brentq(
        lambda v: float(surplus_nm(np.array([v]))[0]), speeds[last], speeds[last + 1], xtol=1e-6
    )
    at = max_output_torque(params, np.array([v_top]), 0.0, n_points=n_points)
    omega_e = float(at["omega_e_rad_s"][0])
    limited_by = (
        "engine power" if omega_e < params.engine.omega_max_rad_s * 0.999 else "engine speed"
    )
    return {
        "top_speed_kmh": v_top * 3.6,
        "grade_percent": grade_percent,
        "n_ratio": float(at["n_ratio"][0]),
        "speed_e_rpm": omega_e / RPM_TO_RAD_S,
        "pwr_wheel_kw": float(load_torque_wheel_nm(params, v_top, grade_percent))
        * v_top
        / params.vehicle.wheel_radius_m
        / 1e3,
        "limited_by": limited_by,
    }


def _grade_for_force_pct(params: PSFHV, speed_mps: float, force_n: float) -> float:
    """Steepest grade [%] whose steady road load at speed stays <= force [N] (inf if none binds)."""
    vehicle = params.vehicle
    load = lambda theta: float(tractive_force_n(vehicle, speed_mps, 0.0, theta))  # noqa: E731
    theta_peak = (
        math.atan(1.0 / vehicle.rolling_coefficient)
        if vehicle.rolling_coefficient > 0
        else math.pi / 2
    )
    if load(0.0) > force_n:
        return 0.0
    if load(theta_peak) <= force_n:
        return math.inf
    theta = brentq(lambda t: load(t) - force_n, 0.0, theta_peak, xtol=1e-10)
    return 100.0 * math.tan(theta)


def gradeability(
    params: PSFHV, speed_kmh: float = 15.0, soc: float = 1.0, traction: Traction | None = None
) -> dict:
    """Steepest climbable grade [%] at a speed [km/h] under three limits.

    ``steady_pct``: sustained, engine only (flywheel not contributing, the paper's Fig. 15
    curve at 0 % SOC). ``with_flywheel_pct``: the instantaneous torque map at ``soc``
    (the flywheel terms last only while the CVT shifts). ``adhesion_pct``: the tyre limit of
    :class:`Traction`. ``inf`` means the torque would lift the car at any angle.
    ``gradeability_pct`` is what the car can climb for good, min(steady, adhesion), and
    ``limited_by`` names the lower one ("powertrain" or "tyre adhesion").
    """
    if not (math.isfinite(speed_kmh) and 0.0 < speed_kmh <= 250.0):
        raise ValueError(f"speed_kmh = {speed_kmh!r}: allowed range is (0, 250]")
    check_soc("soc", soc)
    traction = traction or Traction()
    speed = speed_kmh * MPS_PER_KMH
    r = params.vehicle.wheel_radius_m
    steady_nm = float(max_wheel_torque_steady_nm(params, np.array([speed]))[0])
    flywheel_nm = float(max_output_torque(params, np.array([speed]), soc)["torque_wheel_max_nm"][0])

    def adhesion_surplus(theta):
        return traction.force_max_n(params, theta) - float(
            tractive_force_n(params.vehicle, speed, 0.0, theta)
        )

    adhesion = (
        100.0 * math.tan(brentq(adhesion_surplus, 0.0, 1.5)) if adhesion_surplus(0.0) > 0 else 0.0
    )
    steady = _grade_for_force_pct(params, speed, steady_nm / r)
    return {
        "speed_kmh": speed_kmh,
        "soc": float(soc),
        "gradeability_pct": min(steady, adhesion),
        "limited_by": "powertrain" if steady <= adhesion else "tyre adhesion",
        "steady_pct": steady,
        "with_flywheel_pct": _grade_for_force_pct(params, speed, flywheel_nm / r),
        "adhesion_pct": adhesion,
        "torque_wheel_steady_nm": steady_nm,
        "torque_wheel_with_flywheel_nm": flywheel_nm,
    }
