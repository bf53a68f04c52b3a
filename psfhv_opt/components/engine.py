"""Engine model: wide-open-throttle torque, friction, and fuel rate over speed and torque.

The default fuel model is a Willans line with speed-dependent friction and indicated
efficiency, plus mild full-load enrichment:

    P_fuel = max(T + T_fric(w), 0) * w / e(w) * (1 + g * max(T/T_wot(w) - x0, 0)^2)   [W]

It is C1 in (w, T) and written against the array namespace ``xp``
(:mod:`psfhv_opt.backend`), so the same expression evaluates on numpy arrays (ECMS, DP)
and CasADi symbols (NLP). A tabulated map from CSV replaces it when
``Engine.fuel_map_csv`` is set: bilinear on numpy, a cubic B-spline on CasADi.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from psfhv_opt.backend import NUMPY
from psfhv_opt.params import RPM_TO_RAD_S, Engine, Fuel

__all__ = [
    "wot_torque_nm",
    "friction_torque_nm",
    "motoring_torque_nm",
    "fuel_power_w",
    "fuel_rate_g_s",
    "bsfc_g_kwh",
    "FuelMapTable",
    "load_fuel_map_csv",
]


@functools.lru_cache(maxsize=64)
def _wot_shape(engine: Engine) -> tuple[float, float, float, float]:
    """(x_peak, c_low, a_high, m_high) of T_wot(x) = T_max - c_low*lo^2 - a_high*hi^m_high.

    x is speed in krpm, lo = max(x_peak - x, 0) and hi = max(x - x_peak, 0). The low side
    passes through torque_low_end at idle; the high side passes through P_max at
    n_Pmax with dP/dw = 0 there, i.e. dT/dx = -T/x. The curve is C1 at the peak (m > 1).
    """
    x_idle = engine.speed_idle_rpm / 1000.0
    x_peak = engine.speed_torque_max_rpm / 1000.0
    x_p = engine.speed_power_max_rpm / 1000.0
    t_p = engine.power_max_w / (engine.speed_power_max_rpm * RPM_TO_RAD_S)
    if t_p >= engine.torque_max_nm:
        raise ValueError(f"engine: torque at maximum power {t_p:.1f} N m must be below "
                         f"torque_max_nm = {engine.torque_max_nm}")
    c_low = (engine.torque_max_nm - engine.torque_low_end_nm) / (x_peak - x_idle) ** 2
    d = x_p - x_peak
    m_high = (t_p / x_p) * d / (engine.torque_max_nm - t_p)
    if m_high <= 1.0:
        raise ValueError("engine: the WOT anchors give a power-law exponent <= 1 past the "
                         "torque peak; move speed_torque_max_rpm away from speed_power_max_rpm")
    a_high = (engine.torque_max_nm - t_p) / d ** m_high
    return x_peak, c_low, a_high, m_high


def wot_torque_nm(engine: Engine, omega_rad_s, *, xp=NUMPY):
    """Wide-open-throttle torque [N m] at engine speed omega [rad/s]."""
    x = omega_rad_s / (1000.0 * RPM_TO_RAD_S)
    x_peak, c_low, a_high, m_high = _wot_shape(engine)
    # Positive parts of a C1 curve (squared, or to a power > 1): exact, never a branch.
    low = xp.clip(x_peak - x, 0.0)
    high = xp.clip(x - x_peak, 0.0)
    if not xp.is_numpy or np.size(high) <= 512:
        # Masked, because the second derivative of high**m (1 < m < 2) is infinite at
        # high = 0 and would turn a CasADi Hessian into NaN below the torque peak.
        high_term = xp.where(high > 0.0, high ** m_high, 0.0)
    else:
        # The power only where it is not zero: few operating points lie past the peak,
        # and a float power is the dearest operation of the curve.
        high = np.asarray(high)
        high_term = np.zeros_like(high)
        past = high > 0.0
        high_term[past] = high[past] ** m_high
    return engine.torque_max_nm - c_low * low ** 2 - a_high * high_term


def friction_torque_nm(engine: Engine, omega_rad_s, *, xp=NUMPY):
    """Friction and pumping torque at zero fuel [N m]: fmep(n) V_d / (4 pi), n in krpm."""
    n_krpm = omega_rad_s / (1000.0 * RPM_TO_RAD_S)
    a, b, c = engine.fmep_bar
    fmep_pa = (a + b * n_krpm + c * n_krpm ** 2) * 1e5
    return fmep_pa * engine.displacement_l * 1e-3 / (4.0 * math.pi)


def motoring_torque_nm(engine: Engine, omega_rad_s, *, xp=NUMPY):
    """Lowest (most negative) engine torque, fuel cut [N m]."""
    return -friction_torque_nm(engine, omega_rad_s, xp=xp)


def _indicated_efficiency(engine: Engine, omega_rad_s, xp):
    log_ratio = xp.log(omega_rad_s / (engine.speed_best_efficiency_rpm * RPM_TO_RAD_S))
    return engine.indicated_efficiency_max - engine.indicated_efficiency_log_curvature * log_ratio ** 2


def fuel_power_w(engine: Engine, omega_rad_s, torque_nm, *, torque_wot_nm=None,
                 torque_friction_nm=None, xp=NUMPY):
    """Fuel chemical power [W] at engine speed [rad/s] and brake torque [N m].

    ``torque_wot_nm`` and ``torque_friction_nm`` [N m] may pass in the WOT and friction
    torques at ``omega_rad_s`` when the caller has them already (same values, no
    recomputation); the tabulated map ignores them.
    """
    if engine.fuel_map_csv:
        table = load_fuel_map_csv(engine.fuel_map_csv)
        return table.fuel_power_w(omega_rad_s, torque_nm, xp=xp)
    if torque_friction_nm is None:
        torque_friction_nm = friction_torque_nm(engine, omega_rad_s, xp=xp)
    if torque_wot_nm is None:
        torque_wot_nm = wot_torque_nm(engine, omega_rad_s, xp=xp)
    # No fuel below the friction torque (fuel cut); callers keep T >= T_motoring, so this
    # clamp only keeps the map's input in its domain.
    indicated_nm = xp.clip(torque_nm + torque_friction_nm, 0.0)
    load = torque_nm / torque_wot_nm
    enrichment = 1.0 + engine.enrichment_gain * xp.clip(load - engine.enrichment_onset, 0.0) ** 2
    return indicated_nm * omega_rad_s / _indicated_efficiency(engine, omega_rad_s, xp) * enrichment


def fuel_rate_g_s(engine: Engine, fuel: Fuel, omega_rad_s, torque_nm, *, xp=NUMPY):
    """Fuel mass rate [g/s]."""
    return (fuel_power_w(engine, omega_rad_s, torque_nm, xp=xp)
            / fuel.lower_heating_value_j_per_kg * 1e3)


def bsfc_g_kwh(engine: Engine, fuel: Fuel, omega_rad_s, torque_nm):
    """Brake-specific fuel consumption [g/kWh]; nan where the brake power is not positive
    (numpy only: a map for plots and reports)."""
    power_kw = np.asarray(omega_rad_s * torque_nm, dtype=float) / 1e3
    rate = np.asarray(fuel_rate_g_s(engine, fuel, omega_rad_s, torque_nm), dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(power_kw > 0, rate * 3600.0 / power_kw, np.nan)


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


def _lower_heating_value(frame, path: str) -> float:
    """The map's ``lhv_j_per_kg`` [J/kg] (default 42.6e6): one finite value > 0, at most
    the fuel's sanity bound (docs/assumptions.md, I1), the same on every row."""
    if "lhv_j_per_kg" not in frame:
        return 42.6e6
    values = frame["lhv_j_per_kg"].to_numpy(float)
    bound = 1.5e8  # as fuel.lower_heating_value_j_per_kg (psfhv_opt.params)
    bad = np.flatnonzero((values <= 0) | (values > bound))
    if bad.size:
        raise ValueError(f"fuel map {path!r}: lhv_j_per_kg = {float(values[bad[0]])!r} on data row "
                         f"{bad[0] + 1}: allowed range is (0, {bound:g}] J/kg")
    if np.any(values != values[0]):
        row = int(np.flatnonzero(values != values[0])[0]) + 1
        raise ValueError(f"fuel map {path!r}: lhv_j_per_kg differs between data rows 1 and "
                         f"{row} ({values[0]:g}, {values[row - 1]:g}); one fuel per map")
    return float(values[0])


@functools.lru_cache(maxsize=16)
def load_fuel_map_csv(path: str) -> FuelMapTable:
    """Load a fuel map from CSV in long form: columns ``speed_rpm``, ``torque_nm`` and either
    ``fuel_g_s`` (fuel rate [g/s]) or ``bsfc_g_kwh`` (with ``lhv_j_per_kg`` optional,
    default 42.6e6). The (speed, torque) points must fill a regular grid, each point once,
    in any row order; the first duplicate or hole is named in the error.
    """
    from psfhv_opt.components.tables import read_numeric_csv

    frame = read_numeric_csv(path, "engine.fuel_map_csv", "fuel map", ["speed_rpm", "torque_nm"],
                             one_of=("fuel_g_s", "bsfc_g_kwh"), optional=("lhv_j_per_kg",))
    value_column = next(c for c in ("fuel_g_s", "bsfc_g_kwh") if c in frame)
    lhv = _lower_heating_value(frame, path)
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
