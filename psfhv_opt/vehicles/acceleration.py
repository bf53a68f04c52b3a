"""Full-throttle acceleration of the comparison vehicles: forward Euler in time.

    M dv/dt = min(F_max(v), F_traction) - F_road(v)

F_max is the vehicle's best full-throttle tyre force at speed v (WOT curve, motor and
battery limits, best gear or engine point; gear shifts are instantaneous) and F_road the
shared road load at zero acceleration. The tyre adhesion limit is the PS-FHV
performance module's (0.9 x 60 % of the weight on the driven axle), so all four cars
meet the same road. The battery SOC is taken as constant over a run (a 15 s run at
50 kW uses 0.2 kWh of a 1.5 kWh pack).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from psfhv_opt.components.road_load import tractive_force_n
from psfhv_opt.params import GRAVITY_M_S2
from psfhv_opt.performance import Traction, crossing_time_s

__all__ = ["acceleration_run", "crossing_time_s", "traction_force_max_n"]


def traction_force_max_n(mass_kg: float, traction: Traction | None = None) -> float:
    """Largest tyre force [N] on a level road, by the PS-FHV's adhesion rule (assumption P1)."""
    traction = traction or Traction()
    return (
        traction.adhesion_coefficient * traction.driven_axle_load_fraction * mass_kg * GRAVITY_M_S2
    )


def acceleration_run(
    car, *, speed_final_kmh: float = 125.0, dt_s: float = 0.05, t_max_s: float = 60.0
) -> dict:
    """Run from rest to ``speed_final_kmh``; returns times [s] and the trace (DataFrame)."""
    for name, value, lo, hi in (
        ("speed_final_kmh", speed_final_kmh, 10.0, 300.0),
        ("dt_s", dt_s, 1e-3, 0.5),
        ("t_max_s", t_max_s, 1.0, 600.0),
    ):
        if not (math.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"{name} = {value!r}: allowed range is [{lo}, {hi}]")
    vehicle = car.vehicle
    mass = vehicle.mass_kg
    force_cap = traction_force_max_n(mass)
    n = int(round(t_max_s / dt_s))
    time_s = np.zeros(n + 1)
    speed = np.zeros(n + 1)
    force = np.zeros(n + 1)
    k = 0
    while k < n and speed[k] * 3.6 < speed_final_kmh:
        force[k] = min(car.max_wheel_force_n(float(speed[k])), force_cap)
        road = float(tractive_force_n(vehicle, speed[k], 0.0))
        speed[k + 1] = max(speed[k] + dt_s * (force[k] - road) / mass, 0.0)
        time_s[k + 1] = time_s[k] + dt_s
        k += 1
        if speed[k] <= 0.0:
            break
    trace = pd.DataFrame(
        {
            "time_s": time_s[: k + 1],
            "speed_kmh": speed[: k + 1] * 3.6,
            "force_wheel_n": force[: k + 1],
        }
    )
    t_0_100 = crossing_time_s(trace["time_s"], trace["speed_kmh"], 100.0)
    t_60 = crossing_time_s(trace["time_s"], trace["speed_kmh"], 60.0)
    t_120 = crossing_time_s(trace["time_s"], trace["speed_kmh"], 120.0)
    return {
        "t_0_100_s": t_0_100,
        "t_60_120_s": None if t_60 is None or t_120 is None else t_120 - t_60,
        "speed_end_kmh": float(speed[k] * 3.6),
        "trace": trace,
    }
