"""The map files a design may name, read and checked on the data floor: the engine's
tabulated fuel map (:func:`load_fuel_map_csv`, a :class:`FuelMapTable` that interpolates
on any array namespace) and the flywheel's spin-loss curve (:func:`spin_loss_table`).

The physics (:mod:`psfhv_opt.components`) evaluates them; a design file
(:mod:`psfhv_opt.design_file`) checks them when it is read, without the physics.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from psfhv_opt.backend import NUMPY
from psfhv_opt.params import RPM_TO_RAD_S

__all__ = ["FuelMapTable", "load_fuel_map_csv", "spin_loss_table"]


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
            raise ValueError(f"fuel map {source!r}: grid shape {self.fuel_power_w_grid.shape} "
                             f"does not match speeds x torques {shape}")
        for name, axis in (("speed", self.omega_rad_s), ("torque", self.torque_nm)):
            if axis.size < 2 or np.any(np.diff(axis) <= 0):
                raise ValueError(f"fuel map {source!r}: the {name} axis must have at least two "
                                 "strictly increasing values")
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
        value = ((1 - u) * (1 - v) * g[i, j] + u * (1 - v) * g[i + 1, j]
                 + (1 - u) * v * g[i, j + 1] + u * v * g[i + 1, j + 1])
        return np.maximum(value, 0.0)

    def _casadi(self, omega_rad_s, torque_nm):
        import casadi as ca

        if self._casadi_fn is None:
            self._casadi_fn = ca.interpolant(
                "fuel_power_w", "bspline", [self.omega_rad_s, self.torque_nm],
                self.fuel_power_w_grid.ravel(order="F"))
        return self._casadi_fn(ca.vertcat(omega_rad_s, torque_nm))


@functools.lru_cache(maxsize=16)
def load_fuel_map_csv(path: str) -> FuelMapTable:
    """Load a fuel map from CSV in long form: columns ``speed_rpm``, ``torque_nm`` and either
    ``fuel_g_s`` (fuel rate [g/s]) or ``bsfc_g_kwh`` (with ``lhv_j_per_kg`` optional,
    default 42.6e6). The (speed, torque) points must fill a regular grid, each point once,
    in any row order; the first duplicate or hole is named in the error.
    """
    import pandas as pd

    file = Path(path)
    if file.is_dir():
        raise ValueError(f"engine.fuel_map_csv = {path!r} is a directory, not a CSV file")
    if not file.is_file():
        raise ValueError(f"engine.fuel_map_csv = {path!r}: file does not exist")
    try:
        frame = pd.read_csv(file, comment="#", encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"fuel map {path!r} is not UTF-8 text ({exc.reason} at byte "
                         f"{exc.start})") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise ValueError(f"fuel map {path!r} is not a readable CSV "
                         f"({str(exc).splitlines()[0]})") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    for column in ("speed_rpm", "torque_nm"):
        if column not in frame:
            raise ValueError(f"fuel map {path!r}: missing column {column!r}; "
                             f"found {list(frame.columns)}")
    value_column = next((c for c in ("fuel_g_s", "bsfc_g_kwh") if c in frame), None)
    if value_column is None:
        raise ValueError(f"fuel map {path!r}: needs a 'fuel_g_s' or a 'bsfc_g_kwh' column")
    for column in ("speed_rpm", "torque_nm", value_column):
        values = pd.to_numeric(frame[column], errors="coerce").to_numpy(float)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise ValueError(f"fuel map {path!r}: {column} is not a finite number on data row "
                             f"{bad[0] + 1} ({frame[column].iloc[bad[0]]!r})")
        frame[column] = values
    lhv = float(frame["lhv_j_per_kg"].iloc[0]) if "lhv_j_per_kg" in frame else 42.6e6
    duplicated = frame.duplicated(["speed_rpm", "torque_nm"], keep=False).to_numpy()
    if duplicated.any():
        first = int(np.flatnonzero(duplicated)[0])
        point = frame.iloc[first]
        rows = np.flatnonzero((frame["speed_rpm"] == point["speed_rpm"]).to_numpy()
                              & (frame["torque_nm"] == point["torque_nm"]).to_numpy()) + 1
        raise ValueError(f"fuel map {path!r}: the point {point['speed_rpm']:g} rpm, "
                         f"{point['torque_nm']:g} N m appears on data rows "
                         f"{', '.join(str(r) for r in rows)}; each point must appear once")
    # The grid by pivot: each value lands at its own (speed, torque), whatever the row order.
    grid_frame = frame.pivot(index="speed_rpm", columns="torque_nm", values=value_column)
    grid_frame = grid_frame.sort_index().sort_index(axis=1)
    speeds = grid_frame.index.to_numpy(float)
    torques = grid_frame.columns.to_numpy(float)
    values = grid_frame.to_numpy(float)
    holes = np.argwhere(np.isnan(values))
    if holes.size:
        i, j = holes[0]
        raise ValueError(f"fuel map {path!r}: no point at {speeds[i]:g} rpm, {torques[j]:g} N m "
                         f"({len(holes)} missing); the points must fill the {speeds.size} x "
                         f"{torques.size} speed-torque grid")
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
    speed [rad/s], loss [W]), speeds increasing, losses >= 0."""
    import pandas as pd

    file = Path(path)
    if not file.is_file():
        raise ValueError(f"flywheel.spin_loss_csv = {path!r}: file does not exist")
    frame = pd.read_csv(file, comment="#")
    for column in ("speed_rpm", "spin_loss_w"):
        if column not in frame:
            raise ValueError(f"spin-loss curve {path!r}: missing column {column!r}")
    speed = frame["speed_rpm"].to_numpy(float) * RPM_TO_RAD_S
    loss = frame["spin_loss_w"].to_numpy(float)
    if speed.size < 2 or np.any(np.diff(speed) <= 0) or np.any(loss < 0):
        raise ValueError(f"spin-loss curve {path!r}: speeds must increase and losses be >= 0")
    return speed, loss
