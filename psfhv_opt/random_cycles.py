"""Seeded random drive cycles: stop-and-go trapezoids, and creeping traffic on grades.

* :func:`stop_and_go`: trapezoid legs (launch, cruise, stop) and stands. Each leg starts
  and ends at rest: a stand, a constant acceleration to its peak speed, a cruise, a
  constant deceleration back to rest. The ranges (:data:`DEFAULT_RANGES`) cover the urban
  and suburban driving of the EPA and WLTC cycles: peaks of 30-90 km/h, mean launch
  accelerations of 0.4-1.0 m/s^2 (UDDS peaks at 1.48 m/s^2 for a few seconds, its
  launches to 40-50 km/h average about 0.9 m/s^2) and decelerations of 0.5-1.5 m/s^2.
* :func:`transient`: micro-trips with hard launches and a speed that keeps changing while
  the car drives (:data:`TRANSIENT_RANGES`): piecewise-constant accelerations of a few
  seconds each inside a band around the trip's speed, the transients of urban driving that
  the trapezoids lack. No standard cycle or shipped log is used to make them.
* :func:`creeping`: short cycles of creeping segments (0 < v < 3 km/h), short stops and
  drives, on piecewise-constant grades (:data:`CREEP_RANGES`, docs/assumptions.md R2):
  the states where a causal strategy finds dead ends (docs/ecms.md, "No dead ends").

The same seed gives the same cycle on every machine (``numpy.random.default_rng``).
These cycles test robustness: no strategy's parameters are fitted on them.
"""

from __future__ import annotations

import math

import numpy as np

from psfhv_opt.cycles import DriveCycle

__all__ = [
    "stop_and_go",
    "transient",
    "creeping",
    "DEFAULT_RANGES",
    "TRANSIENT_RANGES",
    "CREEP_RANGES",
]

#: Uniform ranges of each leg's parameters: peak speed [km/h], acceleration and
#: deceleration [m/s^2], cruise and stand durations [s].
DEFAULT_RANGES = {
    "peak_kmh": (30.0, 90.0),
    "accel_mps2": (0.4, 1.0),
    "decel_mps2": (0.5, 1.5),
    "cruise_s": (0.0, 60.0),
    "stand_s": (5.0, 40.0),
}


#: the ranges whose low end must be > 0 (a ramp's rate, a speed to ramp to)
_POSITIVE = ("peak_kmh", "accel_mps2", "decel_mps2", "launch_mps2", "launch_kmh")


def _check_seed(seed) -> None:
    """ValueError unless ``seed`` is an integer >= 0."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed = {seed!r}: must be an integer >= 0")


def _check_count(name: str, value) -> None:
    """ValueError unless ``value`` (legs, trips) is an integer in 1..200."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= 200:
        raise ValueError(f"{name} = {value!r}: allowed range is 1..200")


def _check_final_stand(final_stand_s) -> None:
    """ValueError unless the final stand [s] lies in [0, 600]."""
    if not (isinstance(final_stand_s, (int, float)) and 0.0 <= final_stand_s <= 600.0):
        raise ValueError(f"final_stand_s = {final_stand_s!r}: allowed range is [0, 600]")


def _spans(ranges: dict | None, defaults: dict, signed: dict | None = None):
    """(merged, spans): ``defaults`` overridden by ``ranges`` (ValueError naming unknown
    keys), and each entry checked as a (lo, hi) range: non-negative, or within
    +-``signed[key]`` for the keys of ``signed``."""
    unknown = sorted(set(ranges or {}) - set(defaults))
    if unknown:
        raise ValueError(f"ranges {unknown}: allowed keys are {', '.join(defaults)}")
    merged = {**defaults, **(ranges or {})}
    signed = signed or {}
    spans = {
        k: _check_signed_range(k, v, signed[k]) if k in signed else _check_range(k, v)
        for k, v in merged.items()
    }
    return merged, spans


def _check_range(name: str, value) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r}: must be a pair (low, high)") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
        raise ValueError(f"{name} = {value!r}: needs 0 <= low <= high, both finite")
    if name in _POSITIVE and lo <= 0.0:
        raise ValueError(f"{name} = {value!r}: the low end must be > 0")
    return lo, hi


def stop_and_go(
    seed: int, *, legs: int = 5, ranges: dict | None = None, final_stand_s: float = 5.0
) -> DriveCycle:
    """A random stop-and-go cycle of ``legs`` trapezoid legs, sampled every 1 s.

    ``seed`` (an integer >= 0) fixes it; ``ranges`` overrides entries of
    :data:`DEFAULT_RANGES`; the cycle ends after ``final_stand_s`` [s] at rest. Speeds
    follow the trapezoids exactly at the 1 s samples (a leg's ramps are cut where they
    meet, if the cruise is too short).
    """
    _check_seed(seed)
    _check_count("legs", legs)
    _, spans = _spans(ranges, DEFAULT_RANGES)
    _check_final_stand(final_stand_s)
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
        trapezoid = np.minimum.reduce(
            [draw["accel_mps2"] * t, np.full(t.shape, peak), draw["decel_mps2"] * (duration - t)]
        )
        speed.extend(np.maximum(trapezoid, 0.0).tolist())
    speed.extend([0.0] * int(round(final_stand_s)))
    v = np.array(speed)
    return DriveCycle(
        f"stop-and-go seed {int(seed)}", np.arange(v.size, dtype=float), v, np.zeros(v.size)
    )


#: Uniform ranges of :func:`creeping`'s segments: creep speed [km/h] (strictly between 0
#: and 3), creep and stop durations [s], drive peak speed [km/h], drive acceleration and
#: deceleration [m/s^2], cruise duration [s], grade [%] and how long a grade lasts [s].
CREEP_RANGES = {
    "creep_kmh": (0.3, 2.9),
    "creep_s": (3.0, 30.0),
    "stop_s": (1.0, 6.0),
    "peak_kmh": (8.0, 60.0),
    "accel_mps2": (0.3, 1.2),
    "decel_mps2": (0.4, 1.5),
    "cruise_s": (0.0, 15.0),
    "grade_percent": (-6.0, 6.0),
    "grade_s": (15.0, 60.0),
}
_SEGMENTS = ("creep", "stop", "drive")  # drawn with equal odds after the first


#: Uniform ranges of :func:`transient`'s micro-trips: the stand before each trip [s], the
#: launch acceleration [m/s^2] and the speed it launches to [km/h], how long the trip
#: drives after its launch [s], the length of each constant-acceleration piece [s] and its
#: acceleration [m/s^2] (the speed stays within ``band`` times the launch speed, a piece
#: that would leave the band is reversed), and the deceleration to rest [m/s^2].
TRANSIENT_RANGES = {
    "stand_s": (3.0, 30.0),
    "launch_mps2": (0.8, 1.5),
    "launch_kmh": (20.0, 60.0),
    "drive_s": (20.0, 120.0),
    "piece_s": (2.0, 6.0),
    "piece_mps2": (-0.8, 0.8),
    "decel_mps2": (0.5, 1.5),
}
TRANSIENT_BAND = (0.5, 1.3)


def transient(
    seed: int, *, trips: int = 6, ranges: dict | None = None, final_stand_s: float = 5.0
) -> DriveCycle:
    """A random cycle of ``trips`` micro-trips sampled every 1 s, each a stand, a hard
    launch, a drive whose acceleration changes every few seconds, and a stop
    (:data:`TRANSIENT_RANGES`; ``ranges`` overrides its entries). ``seed`` (an integer
    >= 0) fixes it; the cycle ends after ``final_stand_s`` [s] at rest."""
    _check_seed(seed)
    _check_count("trips", trips)
    _, spans = _spans(ranges, TRANSIENT_RANGES, signed={"piece_mps2": 5.0})
    _check_final_stand(final_stand_s)
    rng = np.random.default_rng(int(seed))
    draw = lambda key: rng.uniform(*spans[key])  # noqa: E731
    speed = [0.0]
    for _ in range(int(trips)):
        speed.extend([0.0] * int(round(draw("stand_s"))))
        level = draw("launch_kmh") / 3.6
        speed.extend(_ramp(0.0, level, draw("launch_mps2")))
        lo, hi = (f * level for f in TRANSIENT_BAND)
        left = int(round(draw("drive_s")))
        while left > 0:
            accel, steps = draw("piece_mps2"), min(left, max(1, int(round(draw("piece_s")))))
            for _ in range(steps):
                v = speed[-1] + accel
                if not lo <= v <= hi:  # reversed at the band's edge
                    accel = -accel
                    v = min(max(speed[-1] + accel, lo), hi)
                speed.append(v)
            left -= steps
        speed.extend(_ramp(speed[-1], 0.0, draw("decel_mps2")))
    speed.extend([0.0] * int(round(final_stand_s)))
    v = np.array(speed)
    return DriveCycle(
        f"transient seed {int(seed)}", np.arange(v.size, dtype=float), v, np.zeros(v.size)
    )


def _ramp(v_from: float, v_to: float, rate: float) -> list[float]:
    """Samples [m/s] after ``v_from`` that reach ``v_to`` at ``rate`` [m/s^2] per 1 s step."""
    steps = max(1, math.ceil(abs(v_to - v_from) / rate))
    return np.linspace(v_from, v_to, steps + 1)[1:].tolist()


def creeping(seed: int, *, duration_s: float = 120.0, ranges: dict | None = None) -> DriveCycle:
    """A random cycle of about ``duration_s`` [s] (at least, ending with its last segment
    and a stop) sampled every 1 s: creeping, short stops and drives, on grades.

    ``seed`` (an integer >= 0) fixes it; ``ranges`` overrides entries of
    :data:`CREEP_RANGES`. A creep segment holds a speed drawn from ``creep_kmh`` with a
    small wander (every sample strictly inside (0, 3) km/h); it is entered and left by
    ramps at the drive's acceleration, from rest, from a drive or straight from another
    speed. A drive ramps to its peak, cruises and brakes to rest or to a creep. The grade
    is piecewise constant, a new value from ``grade_percent`` every ``grade_s``; the first
    segment starts at rest and the cycle ends at rest.
    """
    _check_seed(seed)
    if not (isinstance(duration_s, (int, float)) and 10.0 <= duration_s <= 36000.0):
        raise ValueError(f"duration_s = {duration_s!r}: allowed range is [10, 36000] s")
    merged, spans = _spans(ranges, CREEP_RANGES, signed={"grade_percent": 30.0})
    if not (0.0 < spans["creep_kmh"][0] and spans["creep_kmh"][1] < 3.0):
        raise ValueError(f"creep_kmh = {merged['creep_kmh']!r}: must lie inside (0, 3) km/h")
    if spans["creep_s"][0] < 1.0 or spans["grade_s"][0] < 1.0:
        raise ValueError("creep_s and grade_s: the low end must be >= 1 s")
    rng = np.random.default_rng(int(seed))
    draw = lambda key: rng.uniform(*spans[key])  # noqa: E731
    speed = [0.0]
    while len(speed) - 1 < duration_s:
        kind = "creep" if len(speed) == 1 else _SEGMENTS[int(rng.integers(len(_SEGMENTS)))]
        accel, decel = draw("accel_mps2"), draw("decel_mps2")
        if kind == "stop":
            if speed[-1] > 0.0:
                speed.extend(_ramp(speed[-1], 0.0, decel))
            speed.extend([0.0] * int(round(draw("stop_s"))))
        elif kind == "creep":
            lo, hi = spans["creep_kmh"]
            level = draw("creep_kmh") / 3.6
            ramp = _ramp(speed[-1], level, accel if level > speed[-1] else decel)
            # a ramp from rest starts inside (0, 3) km/h: its first sample is > 0
            speed.extend(ramp)
            wander = rng.uniform(-0.1, 0.1, int(round(draw("creep_s")))) / 3.6
            creep = np.clip(level + np.cumsum(wander), lo / 3.6, hi / 3.6)
            speed.extend(creep.tolist())
        else:
            peak = max(draw("peak_kmh") / 3.6, speed[-1])
            speed.extend(_ramp(speed[-1], peak, accel))
            speed.extend([peak] * int(round(draw("cruise_s"))))
            if rng.uniform() < 0.5:  # brake to a creep rather than to rest
                speed.extend(_ramp(peak, draw("creep_kmh") / 3.6, decel))
            else:
                speed.extend(_ramp(peak, 0.0, decel))
    if speed[-1] > 0.0:
        speed.extend(_ramp(speed[-1], 0.0, spans["decel_mps2"][1]))
    speed.append(0.0)
    v = np.array(speed)
    grade = np.empty(v.size)
    start = 0
    while start < v.size:
        length = max(1, int(round(draw("grade_s"))))
        grade[start : start + length] = draw("grade_percent")
        start += length
    return DriveCycle(f"creeping seed {int(seed)}", np.arange(v.size, dtype=float), v, grade)


def _check_signed_range(name: str, value, limit: float) -> tuple[float, float]:
    """A pair (low, high) with -limit <= low <= high <= limit."""
    try:
        lo, hi = (float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r}: must be a pair (low, high)") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and -limit <= lo <= hi <= limit):
        raise ValueError(f"{name} = {value!r}: needs {-limit:g} <= low <= high <= {limit:g}")
    return lo, hi
