"""Drive cycles: the built-in EPA UDDS and HWFET, a CSV loader, and per-step demands.

A cycle is sampled speed against time. The backward model works on steps k -> k+1 with
the mean speed (v_k + v_k+1)/2 and the mean acceleration (v_k+1 - v_k)/dt, so that the
kinetic energy telescopes exactly over the cycle.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["DriveCycle", "load_cycle", "builtin_cycles", "KMH_PER_MPS"]

KMH_PER_MPS = 3.6
_BUILTIN = {"UDDS": "udds.csv", "HWFET": "hwfet.csv"}
# Above these, an m/s column is almost surely km/h: 252 km/h exceeds the car's top speed,
# and 10 m/s^2 exceeds what road tyres transmit.
_SUSPECT_SPEED_MPS = 70.0
_SUSPECT_ACCEL_MPS2 = 10.0


@dataclass(frozen=True, eq=False)
class DriveCycle:
    """A speed trace: time [s], speed [m/s] and grade [%] at the samples."""

    name: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    grade_percent: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=float)
        v = np.asarray(self.speed_mps, dtype=float)
        g = np.broadcast_to(np.asarray(self.grade_percent, dtype=float), t.shape).copy()
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "speed_mps", v)
        object.__setattr__(self, "grade_percent", g)
        label = f"cycle {self.name!r}"
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f"{label}: needs at least two samples, got {t.size}")
        if v.shape != t.shape:
            raise ValueError(f"{label}: speed has {v.size} samples but time has {t.size}")
        for column, values in (("time_s", t), ("speed", v), ("grade_percent", g)):
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                raise ValueError(f"{label}: {column} is NaN or infinite at sample {bad[0]} "
                                 f"(t = {t[bad[0]] if column != 'time_s' else 'n/a'})")
        dt = np.diff(t)
        if np.any(dt <= 0):
            k = int(np.flatnonzero(dt <= 0)[0])
            raise ValueError(f"{label}: time must increase strictly; time_s[{k}] = {t[k]} and "
                             f"time_s[{k + 1}] = {t[k + 1]}")
        if np.any(v < 0):
            k = int(np.flatnonzero(v < 0)[0])
            raise ValueError(f"{label}: speed must be >= 0 m/s; got {v[k]} m/s at t = {t[k]} s")
        accel = np.abs(np.diff(v)) / dt
        if v.max() > _SUSPECT_SPEED_MPS or accel.max() > _SUSPECT_ACCEL_MPS2:
            raise ValueError(
                f"{label}: speed peaks at {v.max():.1f} m/s with |accel| up to {accel.max():.1f} "
                f"m/s^2 (allowed: <= {_SUSPECT_SPEED_MPS} m/s, <= {_SUSPECT_ACCEL_MPS2} m/s^2); "
                "this looks like km/h given as m/s: name the column speed_kmh")
        if np.any(np.abs(g) > 100):
            raise ValueError(f"{label}: grade_percent must lie in [-100, 100]; got {g.max()}")

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def distance_km(self) -> float:
        """Distance [km], trapezoidal in speed (the backward model's own distance)."""
        return float(np.sum(self.step_speed_mps * self.dt_s) / 1e3)

    @property
    def dt_s(self) -> np.ndarray:
        """Step lengths [s], one per step (n_samples - 1)."""
        return np.diff(self.time_s)

    @property
    def step_speed_mps(self) -> np.ndarray:
        """Mean speed over each step [m/s]."""
        return 0.5 * (self.speed_mps[1:] + self.speed_mps[:-1])

    @property
    def step_accel_mps2(self) -> np.ndarray:
        """Mean acceleration over each step [m/s^2]."""
        return np.diff(self.speed_mps) / self.dt_s

    @property
    def step_grade_percent(self) -> np.ndarray:
        """Mean grade over each step [%]."""
        return 0.5 * (self.grade_percent[1:] + self.grade_percent[:-1])

    @property
    def n_steps(self) -> int:
        return self.time_s.size - 1

    def repeated(self, times: int) -> "DriveCycle":
        """This cycle run back to back ``times`` times."""
        if times < 1:
            raise ValueError(f"times = {times}: must be >= 1")
        t, v, g = [self.time_s], [self.speed_mps], [self.grade_percent]
        for _ in range(times - 1):
            t.append(t[-1][-1] + self.time_s[1:] - self.time_s[0])
            v.append(self.speed_mps[1:])
            g.append(self.grade_percent[1:])
        return DriveCycle(f"{self.name}x{times}", np.concatenate(t), np.concatenate(v),
                          np.concatenate(g))

    def head(self, duration_s: float) -> "DriveCycle":
        """The first ``duration_s`` seconds of this cycle."""
        keep = self.time_s <= self.time_s[0] + duration_s
        if keep.sum() < 2:
            raise ValueError(f"head({duration_s}): keeps fewer than two samples")
        return DriveCycle(f"{self.name}[:{duration_s:g}s]", self.time_s[keep],
                          self.speed_mps[keep], self.grade_percent[keep])


def builtin_cycles() -> list[str]:
    """Names of the cycles shipped inside the package."""
    return sorted(_BUILTIN)


def _read_csv(path_or_file, name: str) -> DriveCycle:
    import csv

    rows = list(csv.DictReader(line for line in path_or_file if not line.startswith("#")))
    if not rows:
        raise ValueError(f"cycle {name!r}: the CSV has no data rows")
    columns = set(rows[0])
    if "time_s" not in columns:
        raise ValueError(f"cycle {name!r}: missing column 'time_s'; found {sorted(columns)}")

    def column(key: str) -> np.ndarray:
        try:
            return np.array([float(r[key]) if r[key] not in ("", None) else np.nan for r in rows])
        except ValueError as exc:
            raise ValueError(f"cycle {name!r}: column {key!r} is not numeric ({exc})") from None

    if "speed_mps" in columns:
        speed = column("speed_mps")
    elif "speed_kmh" in columns:
        speed = column("speed_kmh") / KMH_PER_MPS
    else:
        raise ValueError(f"cycle {name!r}: needs a 'speed_mps' or 'speed_kmh' column; "
                         f"found {sorted(columns)}")
    grade = column("grade_percent") if "grade_percent" in columns else np.zeros(len(rows))
    return DriveCycle(name, column("time_s"), speed, grade)


def load_cycle(name_or_path: str | Path) -> DriveCycle:
    """A built-in cycle by name (``UDDS``, ``HWFET``; any case) or a CSV file.

    The CSV has ``time_s``, then ``speed_mps`` or ``speed_kmh``, and optionally
    ``grade_percent``.
    """
    key = str(name_or_path)
    if key.upper() in _BUILTIN:
        ref = resources.files("psfhv_opt") / "data" / "cycles" / _BUILTIN[key.upper()]
        with ref.open("r") as fh:
            return _read_csv(fh, key.upper())
    path = Path(key)
    if not path.is_file():
        raise ValueError(f"cycle {key!r}: not a built-in cycle ({', '.join(builtin_cycles())}) "
                         "and not an existing CSV file")
    with path.open("r") as fh:
        return _read_csv(fh, path.stem)
