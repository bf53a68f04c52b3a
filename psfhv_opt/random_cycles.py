"""Seeded random stop-and-go cycles: trapezoid legs (launch, cruise, stop) and stands.

Each leg starts and ends at rest: a stand, a constant acceleration to its peak speed, a
cruise, a constant deceleration back to rest. The ranges (:data:`DEFAULT_RANGES`) cover
the urban and suburban driving of the EPA and WLTC cycles: peaks of 30-90 km/h,
mean launch accelerations of 0.4-1.0 m/s^2 (UDDS peaks at 1.48 m/s^2 for a few seconds, its launches to 40-50 km/h average about 0.9 m/s^2) and decelerations of
0.5-1.5 m/s^2. The same seed gives the same cycle on every machine
(``numpy.random.default_rng``). These cycles test robustness: no strategy's parameters
are fitted on them.
"""

from __future__ import annotations

import math

import numpy as np

from psfhv_opt.cycles import DriveCycle

__all__ = ["stop_and_go", "DEFAULT_RANGES"]

#: Uniform ranges of each leg's parameters: peak speed [km/h], acceleration and
#: deceleration [m/s^2], cruise and stand durations [s].
DEFAULT_RANGES = {
    "peak_kmh": (30.0, 90.0),
    "accel_mps2": (0.4, 1.0),
    "decel_mps2": (0.5, 1.5),
    "cruise_s": (0.0, 60.0),
    "stand_s": (5.0, 40.0),
}


def _check_range(name: str, value) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r}: must be a pair (low, high)") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
        raise ValueError(f"{name} = {value!r}: needs 0 <= low <= high, both finite")
    if name in ("peak_kmh", "accel_mps2", "decel_mps2") and lo <= 0.0:
        raise ValueError(f"{name} = {value!r}: the low end must be > 0")
    return lo, hi


def stop_and_go(seed: int, *, legs: int = 5, ranges: dict | None = None,
                final_stand_s: float = 5.0) -> DriveCycle:
    """A random stop-and-go cycle of ``legs`` trapezoid legs, sampled every 1 s.

    ``seed`` (an integer >= 0) fixes it; ``ranges`` overrides entries of
    :data:`DEFAULT_RANGES`; the cycle ends after ``final_stand_s`` [s] at rest. Speeds
    follow the trapezoids exactly at the 1 s samples (a leg's ramps are cut where they
    meet, if the cruise is too short).
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed = {seed!r}: must be an integer >= 0")
    if isinstance(legs, bool) or not isinstance(legs, (int, np.integer)) or not 1 <= legs <= 200:
        raise ValueError(f"legs = {legs!r}: allowed range is 1..200")
    unknown = sorted(set(ranges or {}) - set(DEFAULT_RANGES))
    if unknown:
        raise ValueError(f"ranges {unknown}: allowed keys are {', '.join(DEFAULT_RANGES)}")
    spans = {k: _check_range(k, v) for k, v in {**DEFAULT_RANGES, **(ranges or {})}.items()}
    if not (isinstance(final_stand_s, (int, float)) and 0.0 <= final_stand_s <= 600.0):
        raise ValueError(f"final_stand_s = {final_stand_s!r}: allowed range is [0, 600]")
    rng = np.random.default_rng(int(seed))
    speed = [0.0]
    for _ in range(int(legs)):
        draw = {k: rng.uniform(*spans[k]) for k in sorted(spans)}
        peak = draw["peak_kmh"] / 3.6
        stand = int(round(draw["stand_s"]))
        speed.extend([0.0] * stand)
        t_up, t_down = peak / draw["accel_mps2"], peak / draw["decel_mps2"]
        duration = t_up + draw["cruise_s"] + t_down
        t = np.arange(1.0, math.ceil(duration) + 1.0)
        trapezoid = np.minimum.reduce([draw["accel_mps2"] * t, np.full(t.shape, peak),
                                       draw["decel_mps2"] * (duration - t)])
        speed.extend(np.maximum(trapezoid, 0.0).tolist())
    speed.extend([0.0] * int(round(final_stand_s)))
    v = np.array(speed)
    return DriveCycle(f"stop-and-go seed {int(seed)}", np.arange(v.size, dtype=float), v,
                      np.zeros(v.size))
