"""The map files a design may name, read and checked on the data floor: the engine's
tabulated fuel map (:func:`load_fuel_map_csv`, a :class:`FuelMapTable` that interpolates
on any array namespace) and the flywheel's spin-loss curve (:func:`spin_loss_table`), both
read by one CSV reader (:func:`read_numeric_csv`), so each bad cell, ragged line or missing
column is one line naming the design field, the file and the row.

The physics (:mod:`psfhv_opt.components`) evaluates them; a design file
(:mod:`psfhv_opt.design_file`) checks them when it is read, without the physics.
"""

from __future__ import annotations

import csv
import functools
from pathlib import Path

import numpy as np

from psfhv_opt.backend import NUMPY
from psfhv_opt.params import RPM_TO_RAD_S

__all__ = ["FuelMapTable", "load_fuel_map_csv", "spin_loss_table", "read_numeric_csv"]


class FuelMapTable:
    """A tabulated fuel-power map on a regular (speed, torque) grid.

    ``fuel_power_w_grid[i, j]`` is the fuel power [W] at ``omega_rad_s[i]``, ``torque_nm[j]``.
    """

    def __init__(self, omega_rad_s, torque_nm, fuel_power_w_grid, source: str = "") -> None:
        self.omega_rad_s = np.asarray(omega_rad_s, dtype=float)
        self.torque_nm = np.asarray(torque_nm, dtype=float)
        self.fuel_power_w_grid = np.asarray(fuel_power_w_grid, dtype=float)
        self.source = source
        shape = (self.omega_rad_s.size, self.torque_nm.size)
        if self.fuel_power_w_grid.shape != shape:
            raise ValueError(
                f"fuel map {source!r}: grid shape {self.fuel_power_w_grid.shape} "
                f"does not match speeds x torques {shape}"
            )
        for name, axis in (("speed", self.omega_rad_s), ("torque", self.torque_nm)):
            if axis.size < 2 or np.any(np.diff(axis) <= 0):
                raise ValueError(
                    f"fuel map {source!r}: the {name} axis must have at least two "
                    "strictly increasing values"
                )
        if not np.all(np.isfinite(self.fuel_power_w_grid)) or np.any(self.fuel_power_w_grid < 0):
            raise ValueError(f"fuel map {source!r}: fuel values must be finite and >= 0")
        self._casadi_fn = None

    def fuel_power_w(self, omega_rad_s, torque_nm, *, xp=NUMPY):
        """Fuel power [W]: bilinear (numpy; linear extrapolation in torque) or B-spline (CasADi)."""
        if xp.symbolic:
            return self._casadi(omega_rad_s, torque_nm)
        w = np.clip(np.asarray(omega_rad_s, dtype=float), self.omega_rad_s[0], self.omega_rad_s[-1])
        t = np.asarray(torque_nm, dtype=float)
        i = np.clip(np.searchsorted(self.omega_rad_s, w) - 1, 0, self.omega_rad_s.size - 2)
        j = np.clip(np.searchsorted(self.torque_nm, t) - 1, 0, self.torque_nm.size - 2)
        w0, w1 = self.omega_rad_s[i], self.omega_rad_s[i + 1]
        t0, t1 = self.torque_nm[j], self.torque_nm[j + 1]
        u = (w - w0) / (w1 - w0)
        v = (t - t0) / (t1 - t0)
        g = self.fuel_power_w_grid
        value = (
            (1 - u) * (1 - v) * g[i, j]
            + u * (1 - v) * g[i + 1, j]
            + (1 - u) * v * g[i, j + 1]
            + u * v * g[i + 1, j + 1]
        )
        return np.maximum(value, 0.0)

    def _casadi(self, omega_rad_s, torque_nm):
        import casadi as ca

        if self._casadi_fn is None:
            self._casadi_fn = ca.interpolant(
                "fuel_power_w",
                "bspline",
                [self.omega_rad_s, self.torque_nm],
                self.fuel_power_w_grid.ravel(order="F"),
            )
        return self._casadi_fn(ca.vertcat(omega_rad_s, torque_nm))


def _rows(file: Path, label: str) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """(header, [(line number, fields)]) of a CSV file; ``#`` lines and blank lines skipped."""
    try:
        text = file.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{label} is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    numbered = [
        (number, line)
        for number, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not numbered:
        raise ValueError(f"{label} is empty (no header line)")
    try:
        parsed = list(csv.reader([line for _, line in numbered], skipinitialspace=True))
    except csv.Error as exc:
        raise ValueError(f"{label} is not a readable CSV ({exc})") from None
    header = [c.strip() for c in parsed[0]]
    rows = [(number, fields) for (number, _), fields in zip(numbered[1:], parsed[1:])]
    for number, fields in rows:
        if len(fields) != len(header):
            raise ValueError(
                f"{label} is not a readable CSV (line {number} has {len(fields)} "
                f"fields, the header {len(header)})"
            )
    return header, rows


def read_numeric_csv(path: str, field: str, what: str, columns, one_of=(), optional=()):
    """The CSV file ``path`` (named by the design field ``field``, e.g.
    ``flywheel.spin_loss_csv``; a ``what`` such as "spin-loss curve" in messages) as a
    DataFrame whose ``columns`` (required), the first present of ``one_of`` (one of them
    required) and ``optional`` columns hold finite floats (other columns stay text).

    UTF-8 with or without a byte-order mark; ``#`` lines are comments. ValueError (one
    line) for a missing or unreadable file, a missing column, a row with another number of
    fields than the header (its line named), and a blank, non-numeric, NaN or infinite
    cell (its data row named).
    """
    import pandas as pd

    if not str(path).strip():
        raise ValueError(f"{field} = {path!r}: the path is empty")
    file = Path(path)
    if file.is_dir():
        raise ValueError(f"{field} = {path!r} is a directory, not a CSV file")
    if not file.is_file():
        raise ValueError(f"{field} = {path!r}: file does not exist")
    label = f"{what} {str(path)!r}"
    header, rows = _rows(file, label)
    if len(set(header)) != len(header):
        raise ValueError(f"{label}: a column name repeats ({header})")
    if not rows:
        raise ValueError(f"{label} has no data rows")
    for column in columns:
        if column not in header:
            raise ValueError(f"{label}: missing column {column!r}; found {header}")
    chosen = next((c for c in one_of if c in header), None)
    if one_of and chosen is None:
        raise ValueError(
            f"{label}: needs a {' or a '.join(repr(c) for c in one_of)} column; found {header}"
        )
    frame = pd.DataFrame(
        {name: [fields[i].strip() for _, fields in rows] for i, name in enumerate(header)}
    )
    for column in [*columns, *([chosen] if chosen else []), *(c for c in optional if c in header)]:
        raw = frame[column]
        values = pd.to_numeric(raw, errors="coerce").to_numpy(float)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            cell = raw.iloc[bad[0]]
            shown = "a blank cell" if cell == "" else repr(cell)
            raise ValueError(
                f"{label}: {column} is not a finite number on data row {bad[0] + 1} ({shown})"
            )
        frame[column] = values
    return frame


def _lower_heating_value(frame, path: str) -> float:
    """The map's ``lhv_j_per_kg`` [J/kg] (default 42.6e6): one finite value > 0, at most
    the fuel's sanity bound (docs/assumptions.md, I1), the same on every row."""
    if "lhv_j_per_kg" not in frame:
        return 42.6e6
    values = frame["lhv_j_per_kg"].to_numpy(float)
    bound = 1.5e8  # as fuel.lower_heating_value_j_per_kg (psfhv_opt.params)
    bad = np.flatnonzero((values <= 0) | (values > bound))
    if bad.size:
        raise ValueError(
            f"fuel map {path!r}: lhv_j_per_kg = {float(values[bad[0]])!r} on data row "
            f"{bad[0] + 1}: allowed range is (0, {bound:g}] J/kg"
        )
    if np.any(values != values[0]):
        row = int(np.flatnonzero(values != values[0])[0]) + 1
        raise ValueError(
            f"fuel map {path!r}: lhv_j_per_kg differs between data rows 1 and "
            f"{row} ({values[0]:g}, {values[row - 1]:g}); one fuel per map"
        )
    return float(values[0])


@functools.lru_cache(maxsize=16)
def load_fuel_map_csv(path: str) -> FuelMapTable:
    """Load a fuel map from CSV in long form: columns ``speed_rpm``, ``torque_nm`` and either
    ``fuel_g_s`` (fuel rate [g/s]) or ``bsfc_g_kwh`` (with ``lhv_j_per_kg`` optional,
    default 42.6e6). The (speed, torque) points must fill a regular grid, each point once,
    in any row order; the first duplicate or hole is named in the error.
    """
    frame = read_numeric_csv(
        path,
        "engine.fuel_map_csv",
        "fuel map",
        ["speed_rpm", "torque_nm"],
        one_of=("fuel_g_s", "bsfc_g_kwh"),
        optional=("lhv_j_per_kg",),
    )
    value_column = next(c for c in ("fuel_g_s", "bsfc_g_kwh") if c in frame)
    lhv = _lower_heating_value(frame, path)
    duplicated = frame.duplicated(["speed_rpm", "torque_nm"], keep=False).to_numpy()
    if duplicated.any():
        first = int(np.flatnonzero(duplicated)[0])
        point = frame.iloc[first]
        rows = (
            np.flatnonzero(
                (frame["speed_rpm"] == point["speed_rpm"]).to_numpy()
                & (frame["torque_nm"] == point["torque_nm"]).to_numpy()
            )
            + 1
        )
        raise ValueError(
            f"fuel map {path!r}: the point {point['speed_rpm']:g} rpm, "
            f"{point['torque_nm']:g} N m appears on data rows "
            f"{', '.join(str(r) for r in rows)}; each point must appear once"
        )
    # The grid by pivot: each value lands at its own (speed, torque), whatever the row order.
    grid_frame = frame.pivot(index="speed_rpm", columns="torque_nm", values=value_column)
    grid_frame = grid_frame.sort_index().sort_index(axis=1)
    speeds = grid_frame.index.to_numpy(float)
    torques = grid_frame.columns.to_numpy(float)
    values = grid_frame.to_numpy(float)
    holes = np.argwhere(np.isnan(values))
    if holes.size:
        i, j = holes[0]
        raise ValueError(
            f"fuel map {path!r}: no point at {speeds[i]:g} rpm, {torques[j]:g} N m "
            f"({len(holes)} missing); the points must fill the {speeds.size} x "
            f"{torques.size} speed-torque grid"
        )
    omega = speeds[:, None] * RPM_TO_RAD_S
    if value_column == "fuel_g_s":
        power = values * 1e-3 * lhv
    else:
        if np.any(torques <= 0):
            raise ValueError(f"fuel map {path!r}: a BSFC map needs torque > 0 on every row")
        power = values * omega * torques[None, :] / 3.6e9 * lhv
    return FuelMapTable(speeds * RPM_TO_RAD_S, torques, power, source=str(path))


@functools.lru_cache(maxsize=16)
def spin_loss_table(path: str) -> tuple[np.ndarray, np.ndarray]:
    """The spin-loss curve of a CSV with columns ``speed_rpm`` and ``spin_loss_w``: (rotor
    speed [rad/s], loss [W]), checked like the fuel map: finite numbers (the bad data row
    named), speeds >= 0 and strictly increasing, losses >= 0, at least two rows."""
    frame = read_numeric_csv(
        path, "flywheel.spin_loss_csv", "spin-loss curve", ["speed_rpm", "spin_loss_w"]
    )
    label = f"spin-loss curve {path!r}"
    speed_rpm = frame["speed_rpm"].to_numpy(float)
    loss = frame["spin_loss_w"].to_numpy(float)
    if speed_rpm.size < 2:
        raise ValueError(f"{label}: needs at least two rows, got {speed_rpm.size}")
    for bad, text in (
        (speed_rpm < 0, "speed_rpm must be >= 0"),
        (np.r_[False, np.diff(speed_rpm) <= 0], "speed_rpm must increase strictly"),
        (loss < 0, "spin_loss_w must be >= 0"),
    ):
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"{label}: {text}; data row {row + 1} has {speed_rpm[row]:g} rpm, {loss[row]:g} W"
            )
    return speed_rpm * RPM_TO_RAD_S, loss
