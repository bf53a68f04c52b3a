"""Drive cycles: the built-in standard cycles, a CSV loader, resampling and per-step demands.

A cycle is sampled speed against time. The backward model works on steps k -> k+1 with
the mean speed (v_k + v_k+1)/2 and the mean acceleration (v_k+1 - v_k)/dt, so that the
kinetic energy telescopes exactly over the cycle.

Time stamps are kept exact where the samples lie on a decimal grid: a log stamped
150.1, 151.1, ... s differences to 0.99999999999997 s in binary floating point, so the
step lengths are rounded to the finest decimal grid (1 s down to 1 ns) that holds every
sample to within rounding error (:attr:`DriveCycle.time_decimals`).
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = [
    "DriveCycle",
    "load_cycle",
    "builtin_cycles",
    "builtin_cycle_info",
    "real_world_logs",
    "canonical_cycle_name",
    "check_cycle_size",
    "KMH_PER_MPS",
    "MAX_CYCLE_STEPS",
    "MAX_TIME_S",
    "MAX_STEP_S",
    "resolve_cycle_source",
    "CycleUnitWarning",
]

KMH_PER_MPS = 3.6


@dataclass(frozen=True)
class _Builtin:
    file: str
    title: str
    aliases: tuple[str, ...]
    kind: str = "standard"  # "standard" (a regulatory schedule) or "real_world" (a logged trip)


# Canonical name -> data file (psfhv_opt/data/cycles/, provenance in psfhv_opt/data/README.md).
_BUILTIN = {
    "UDDS": _Builtin(
        "udds.csv", "EPA Urban Dynamometer Driving Schedule (FTP-72)", ("FTP72", "LA4")
    ),
    "HWFET": _Builtin("hwfet.csv", "EPA Highway Fuel Economy Test", ("HWY", "HWFE")),
    "WLTC3b": _Builtin(
        "wltc3b.csv",
        "WLTC class 3b (UN GTR 15): low, medium, high, extra high",
        ("WLTC", "WLTC3", "WLTC_class3b", "WLTP"),
    ),
    "US06": _Builtin("us06.csv", "EPA US06 (SFTP aggressive driving)", ("SFTP_US06",)),
    "NEDC": _Builtin("nedc.csv", "NEDC (UN ECE R101): 4 x ECE-15 + EUDC", ("ECE_EUDC",)),
    # Public real-world 1 Hz logs (FASTSim 2.1.5's resources, Apache-2.0;
    # studies/real_world_logs.py)
    "RW_TSDC_42648": _Builtin(
        "rw_tsdc_42648.csv",
        "NREL TSDC trip 42648: 5 min of urban driving with road grade",
        ("TSDC42648", "TSDC"),
        "real_world",
    ),
    "RW_CMAP_URBAN": _Builtin(
        "rw_cmap_urban.csv",
        "CMAP 2007 GPS log: a 7-minute urban trip with creeping",
        (),
        "real_world",
    ),
    "RW_CMAP_SUBURBAN": _Builtin(
        "rw_cmap_suburban.csv",
        "CMAP 2007 GPS log: a 33-minute suburban and freeway trip",
        (),
        "real_world",
    ),
    "RW_CMAP_MOTORWAY": _Builtin(
        "rw_cmap_motorway.csv", "CMAP 2007 GPS log: a 77-minute freeway trip", (), "real_world"
    ),
}
# Above these, an m/s column is almost surely km/h: 252 km/h exceeds the car's top speed,
# and 10 m/s^2 exceeds what road tyres transmit.
_SUSPECT_SPEED_MPS = 70.0
_SUSPECT_ACCEL_MPS2 = 10.0
# A speed_mps column peaking above 144 km/h gets a warning: every standard cycle stays
# below 132 km/h, and a km/h trace of ordinary driving (peaks of 50-130) read as m/s lands
# between this and the error limit above.
_WARN_SPEED_MPS = 40.0
#: Longest cycle a strategy accepts [steps]: 27.8 h at 1 Hz, within 4 GB of peak memory
#: (the measurement: docs/assumptions.md I3).
MAX_CYCLE_STEPS = 100_000
#: Largest |time stamp| [s] (year 2286 as Unix time; a stamp in milliseconds is larger) and
#: longest step [s] between two samples (as ``--resample``'s); docs/assumptions.md, I9.
MAX_TIME_S = 1e10
MAX_STEP_S = 60.0
_FINEST_DECIMALS = 9  # 1 ns: no drive log is stamped finer


class CycleUnitWarning(UserWarning):
    """A cycle's speed column looks like it holds another unit than its name says."""


def _time_decimals(t: np.ndarray) -> int | None:
    """The fewest decimals d (0..9) such that every time stamp is a multiple of 10^-d to
    within rounding error; None if there is no such grid."""
    scale = max(1.0, float(np.max(np.abs(t))))
    for decimals in range(_FINEST_DECIMALS + 1):
        x = t * 10.0**decimals
        # parsing and scaling each cost at most one ulp of the largest stamp; 64 is margin
        tol = 64.0 * np.finfo(float).eps * scale * 10.0**decimals
        if np.all(np.abs(x - np.rint(x)) <= tol):
            return decimals
    return None


def _check_plausible(label: str, t: np.ndarray, v: np.ndarray, column: str | None) -> None:
    """ValueError if the speed [m/s] cannot be a car's; the hint depends on the column."""
    accel = np.abs(np.diff(v)) / np.diff(t)
    if v.max() <= _SUSPECT_SPEED_MPS and accel.max() <= _SUSPECT_ACCEL_MPS2:
        return
    found = (
        f"speed peaks at {v.max():.1f} m/s ({v.max() * KMH_PER_MPS:.0f} km/h) with "
        f"|accel| up to {accel.max():.1f} m/s^2 (allowed: <= {_SUSPECT_SPEED_MPS:g} m/s, "
        f"<= {_SUSPECT_ACCEL_MPS2:g} m/s^2)"
    )
    if column == "speed_kmh":
        hint = (
            "the column is named speed_kmh, so its values are read as km/h: check the "
            "unit and scale of the log (m/h, mph, a factor of 10?)"
        )
    elif column == "speed_mps":
        hint = "this looks like km/h given as m/s: name the column speed_kmh"
    else:
        hint = "speed_mps is in m/s: this looks like km/h (divide by 3.6)"
    raise ValueError(f"{label}: {found}; {hint}")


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
        label = f"cycle {self.name!r}"
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f"{label}: needs at least two samples, got {t.size}")
        if v.shape != t.shape:
            raise ValueError(f"{label}: speed has {v.size} samples but time has {t.size}")
        for column, values in (("time_s", t), ("speed", v), ("grade_percent", g)):
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                raise ValueError(
                    f"{label}: {column} is NaN or infinite at sample {bad[0]} "
                    f"(t = {t[bad[0]] if column != 'time_s' else 'n/a'})"
                )
        decimals = _time_decimals(t)
        if decimals is not None:
            t = np.round(t, decimals)
            dt = np.round(np.diff(t), decimals)
        else:
            dt = np.diff(t)
        dt.setflags(write=False)
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "speed_mps", v)
        object.__setattr__(self, "grade_percent", g)
        object.__setattr__(self, "_dt_s", dt)
        object.__setattr__(self, "time_decimals", decimals)
        if np.any(dt <= 0):
            k = int(np.flatnonzero(dt <= 0)[0])
            raise ValueError(
                f"{label}: time must increase strictly; time_s[{k}] = {t[k]} and "
                f"time_s[{k + 1}] = {t[k + 1]}"
            )
        if np.any(np.abs(t) > MAX_TIME_S):
            k = int(np.flatnonzero(np.abs(t) > MAX_TIME_S)[0])
            raise ValueError(
                f"{label}: time_s[{k}] = {t[k]:g} s is beyond +-{MAX_TIME_S:g} s; "
                "time_s must be in seconds (milliseconds?)"
            )
        if np.any(dt > MAX_STEP_S):
            k = int(np.flatnonzero(dt > MAX_STEP_S)[0])
            raise ValueError(
                f"{label}: a step of {dt[k]:g} s between time_s[{k}] = {t[k]:g} and "
                f"time_s[{k + 1}] = {t[k + 1]:g}; steps may be at most "
                f"{MAX_STEP_S:g} s (time_s in milliseconds? a gap in the log?)"
            )
        if np.any(v < 0):
            k = int(np.flatnonzero(v < 0)[0])
            raise ValueError(f"{label}: speed must be >= 0 m/s; got {v[k]} m/s at t = {t[k]} s")
        _check_plausible(label, t, v, None)
        if np.any(np.abs(g) > 100):
            raise ValueError(f"{label}: grade_percent must lie in [-100, 100]; got {g.max()}")

    @property
    def duration_s(self) -> float:
        span = self.time_s[-1] - self.time_s[0]
        return float(span if self.time_decimals is None else np.round(span, self.time_decimals))

    @property
    def distance_km(self) -> float:
        """Distance [km], trapezoidal in speed (the backward model's own distance)."""
        return float(np.sum(self.step_speed_mps * self.dt_s) / 1e3)

    @property
    def dt_s(self) -> np.ndarray:
        """Step lengths [s], one per step (n_samples - 1), exact on the time stamps' grid."""
        return self._dt_s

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

    def stats(self) -> dict:
        """Duration [s], distance [km], top and mean speed [km/h], peak acceleration and
        deceleration [m/s^2], steps and the shortest and longest step [s]."""
        accel = self.step_accel_mps2
        return {
            "name": self.name,
            "duration_s": self.duration_s,
            "distance_km": self.distance_km,
            "speed_max_kmh": float(self.speed_mps.max() * KMH_PER_MPS),
            "speed_mean_kmh": self.distance_km / self.duration_s * 3600.0,
            "accel_max_mps2": float(accel.max()),
            "decel_max_mps2": float(-accel.min()),
            "n_steps": self.n_steps,
            "dt_min_s": float(self.dt_s.min()),
            "dt_max_s": float(self.dt_s.max()),
        }

    def repeated(self, times: int) -> "DriveCycle":
        """This cycle run back to back ``times`` times."""
        if times < 1:
            raise ValueError(f"times = {times}: must be >= 1")
        t, v, g = [self.time_s], [self.speed_mps], [self.grade_percent]
        for _ in range(times - 1):
            t.append(t[-1][-1] + self.time_s[1:] - self.time_s[0])
            v.append(self.speed_mps[1:])
            g.append(self.grade_percent[1:])
        return DriveCycle(
            f"{self.name}x{times}", np.concatenate(t), np.concatenate(v), np.concatenate(g)
        )

    def head(self, duration_s: float) -> "DriveCycle":
        """The first ``duration_s`` seconds of this cycle."""
        keep = self.time_s <= self.time_s[0] + duration_s
        if keep.sum() < 2:
            raise ValueError(f"head({duration_s}): keeps fewer than two samples")
        return DriveCycle(
            f"{self.name}[:{duration_s:g}s]",
            self.time_s[keep],
            self.speed_mps[keep],
            self.grade_percent[keep],
        )

    def resampled(self, dt_s: float) -> "DriveCycle":
        """This cycle on a uniform grid of ``dt_s`` [s] from its first sample, speed and
        grade interpolated linearly; a last partial step shorter than ``dt_s`` is dropped."""
        if (
            isinstance(dt_s, bool)
            or not isinstance(dt_s, (int, float, np.number))
            or not np.isfinite(dt_s)
            or not 1e-3 <= dt_s <= 60.0
        ):
            raise ValueError(f"resample step = {dt_s!r} s: allowed range is [0.001, 60] s")
        span = float(self.time_s[-1] - self.time_s[0])
        n_steps = int(np.floor(span / dt_s + 1e-9))
        if n_steps < 1:
            raise ValueError(f"resample step = {dt_s:g} s: longer than the cycle ({span:g} s)")
        t = self.time_s[0] + dt_s * np.arange(n_steps + 1)
        return DriveCycle(
            f"{self.name}@{dt_s:g}s",
            t,
            np.interp(t, self.time_s, self.speed_mps),
            np.interp(t, self.time_s, self.grade_percent),
        )


def check_cycle_size(cycle: DriveCycle) -> None:
    """ValueError if ``cycle`` has more than :data:`MAX_CYCLE_STEPS` steps."""
    if cycle.n_steps > MAX_CYCLE_STEPS:
        raise ValueError(
            f"cycle {cycle.name!r} has {cycle.n_steps} steps; the strategies accept at most "
            f"{MAX_CYCLE_STEPS} (ECMS needs about 8 kB and DP 33 kB of memory per step): "
            "resample it to a longer step (--resample S) or cut it"
        )


def _normal(name: str) -> str:
    return re.sub(r"[^A-Z0-9]", "", name.upper())


def canonical_cycle_name(name: str) -> str | None:
    """The built-in cycle a name or alias means (any case; spaces, '-', '_' ignored), or
    None: ``wltc``, ``WLTC3b``, ``wltc_class3b`` -> ``WLTC3b``."""
    key = _normal(str(name))
    for canonical, entry in _BUILTIN.items():
        if key == _normal(canonical) or key in {_normal(a) for a in entry.aliases}:
            return canonical
    return None


def builtin_cycles() -> list[str]:
    """Canonical names of the standard (regulatory) cycles shipped inside the package."""
    return [name for name, entry in _BUILTIN.items() if entry.kind == "standard"]


def real_world_logs() -> list[str]:
    """Canonical names of the public real-world 1 Hz logs shipped inside the package."""
    return [name for name, entry in _BUILTIN.items() if entry.kind == "real_world"]


def builtin_cycle_info() -> list[dict]:
    """Name, title, kind, aliases and :meth:`DriveCycle.stats` of each shipped cycle and log."""
    return [
        {
            **load_cycle(name).stats(),
            "title": entry.title,
            "kind": entry.kind,
            "aliases": list(entry.aliases),
        }
        for name, entry in _BUILTIN.items()
    ]


def _read_csv(lines, name: str) -> DriveCycle:
    import csv

    numbered = [
        (number, line) for number, line in enumerate(lines, start=1) if not line.startswith("#")
    ]
    reader = csv.DictReader((line for _, line in numbered), skipinitialspace=True)
    rows = []
    for row in reader:
        if None in row or any(value is None for value in row.values()):
            line = numbered[reader.line_num - 1][0]
            width = len(reader.fieldnames)
            found = (
                width + len(row[None])
                if None in row
                else width - sum(value is None for value in row.values())
            )
            raise ValueError(
                f"cycle {name!r}: line {line} has {found} fields, the header "
                f"{len(reader.fieldnames)}; every row needs one value per column"
            )
        rows.append(row)
    if not rows:
        raise ValueError(f"cycle {name!r}: the CSV has no data rows")
    columns = {c.strip() for c in rows[0] if c is not None}
    if {"speed_mps", "speed_kmh"} <= columns:
        raise ValueError(
            f"cycle {name!r}: has both 'speed_mps' and 'speed_kmh' columns; keep "
            "the one that holds the speed"
        )
    if "time_s" not in columns:
        raise ValueError(f"cycle {name!r}: missing column 'time_s'; found {sorted(columns)}")
    header = {c.strip(): c for c in rows[0] if c is not None}

    def column(key: str) -> np.ndarray:
        raw = header[key]
        try:
            return np.array([float(r[raw]) if r[raw] not in ("", None) else np.nan for r in rows])
        except ValueError as exc:
            raise ValueError(f"cycle {name!r}: column {key!r} is not numeric ({exc})") from None

    time = column("time_s")
    if "speed_mps" in columns:
        unit, speed = "speed_mps", column("speed_mps")
    elif "speed_kmh" in columns:
        unit, speed = "speed_kmh", column("speed_kmh") / KMH_PER_MPS
    else:
        raise ValueError(
            f"cycle {name!r}: needs a 'speed_mps' or 'speed_kmh' column; found {sorted(columns)}"
        )
    grade = column("grade_percent") if "grade_percent" in columns else np.zeros(len(rows))
    finite = np.isfinite(time) & np.isfinite(speed)
    if finite.all() and np.any(speed < 0):  # before the unit hint: a sign, not a unit
        k = int(np.flatnonzero(speed < 0)[0])
        shown = speed[k] * (KMH_PER_MPS if unit == "speed_kmh" else 1.0)
        raise ValueError(
            f"cycle {name!r}: speed must be >= 0; got {shown:g} "
            f"{'m/s' if unit == 'speed_mps' else 'km/h'} at t = {time[k]:g} s "
            f"(data row {k + 1})"
        )
    if (
        time.size >= 2
        and finite.all()
        and np.all(np.diff(time) > 0)
        and np.all(np.abs(time) <= MAX_TIME_S)
        and np.all(np.diff(time) <= MAX_STEP_S)
    ):
        _check_plausible(f"cycle {name!r}", time, speed, unit)
        if unit == "speed_mps" and speed.max() > _WARN_SPEED_MPS:
            warnings.warn(
                f"cycle {name!r}: speed_mps peaks at {speed.max():.1f} m/s "
                f"({speed.max() * KMH_PER_MPS:.0f} km/h), faster than any standard cycle "
                "(WLTC 3b tops at 131 km/h); if the column holds km/h, name it speed_kmh",
                CycleUnitWarning,
                stacklevel=3,
            )
    return DriveCycle(name, time, speed, grade)


def resolve_cycle_source(name: str, where: str, root: Path | None = None) -> tuple[str, str]:
    """(name, source) of a cycle a config names: a built-in's canonical name and "", or the
    name as given and its CSV file resolved against ``root`` (the config file's folder).
    ValueError naming ``where`` if it is neither."""
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"{where} = {name!r}: must be a built-in cycle name or a CSV path")
    canonical = canonical_cycle_name(name)
    if canonical is not None:
        return canonical, ""
    path = Path(name)
    if root is not None and not path.is_absolute():
        path = Path(root) / path
    if not path.is_file():
        raise ValueError(
            f"{where} = {name!r}: not a built-in cycle "
            f"({', '.join(builtin_cycles())}) and not an existing CSV file "
            f"({str(path)!r})"
        )
    return name, str(path.resolve())


def load_cycle(name_or_path: str | Path) -> DriveCycle:
    """A built-in cycle by name or alias (``UDDS``, ``HWFET``, ``WLTC3b``/``WLTC``,
    ``US06``, ``NEDC``; any case) or a CSV file.

    The CSV has ``time_s``, then ``speed_mps`` or ``speed_kmh``, and optionally
    ``grade_percent``; UTF-8, with or without a byte-order mark; ``#`` lines are comments.
    """
    key = str(name_or_path)
    if not key.strip():
        raise ValueError(
            f"cycle {key!r}: the name is empty; give a built-in cycle "
            f"({', '.join(builtin_cycles())}) or a CSV file"
        )
    canonical = canonical_cycle_name(key)
    if canonical is not None:
        ref = resources.files("psfhv_opt") / "data" / "cycles" / _BUILTIN[canonical].file
        with ref.open("r", encoding="utf-8") as fh:
            return _read_csv(fh, canonical)
    path = Path(key)
    if path.is_dir():
        raise ValueError(f"cycle {key!r} is a directory, not a CSV file")
    if not path.is_file():
        raise ValueError(
            f"cycle {key!r}: not a built-in cycle "
            f"({', '.join(builtin_cycles() + real_world_logs())}) "
            "and not an existing CSV file"
        )
    try:
        with path.open("r", encoding="utf-8-sig") as fh:
            return _read_csv(fh, path.stem)
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"cycle file {key!r} is not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None
