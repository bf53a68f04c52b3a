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

# the tabulated map is read and checked on the data floor (psfhv_opt.map_files)
from psfhv_opt.map_files import FuelMapTable, load_fuel_map_csv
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
        raise ValueError(
            f"engine: torque at maximum power {t_p:.1f} N m must be below "
            f"torque_max_nm = {engine.torque_max_nm}"
        )
    c_low = (engine.torque_max_nm - engine.torque_low_end_nm) / (x_peak - x_idle) ** 2
    d = x_p - x_peak
    m_high = (t_p / x_p) * d / (engine.torque_max_nm - t_p)
    if m_high <= 1.0:
        raise ValueError(
            "engine: the WOT anchors give a power-law exponent <= 1 past the "
            "torque peak; move speed_torque_max_rpm away from speed_power_max_rpm"
        )
    a_high = (engine.torque_max_nm - t_p) / d**m_high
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
        high_term = xp.where(high > 0.0, high**m_high, 0.0)
    else:
        # The power only where it is not zero: few operating points lie past the peak,
        # and a float power is the dearest operation of the curve.
        high = np.asarray(high)
        high_term = np.zeros_like(high)
        past = high > 0.0
        high_term[past] = high[past] ** m_high
    return engine.torque_max_nm - c_low * low**2 - a_high * high_term


def friction_torque_nm(engine: Engine, omega_rad_s, *, xp=NUMPY):
    """Friction and pumping torque at zero fuel [N m]: fmep(n) V_d / (4 pi), n in krpm."""
    n_krpm = omega_rad_s / (1000.0 * RPM_TO_RAD_S)
    a, b, c = engine.fmep_bar
    fmep_pa = (a + b * n_krpm + c * n_krpm**2) * 1e5
    return fmep_pa * engine.displacement_l * 1e-3 / (4.0 * math.pi)


def motoring_torque_nm(engine: Engine, omega_rad_s, *, xp=NUMPY):
    """Lowest (most negative) engine torque, fuel cut [N m]."""
    return -friction_torque_nm(engine, omega_rad_s, xp=xp)


def _indicated_efficiency(engine: Engine, omega_rad_s, xp):
    log_ratio = xp.log(omega_rad_s / (engine.speed_best_efficiency_rpm * RPM_TO_RAD_S))
    return (
        engine.indicated_efficiency_max - engine.indicated_efficiency_log_curvature * log_ratio**2
    )


def fuel_power_w(
    engine: Engine, omega_rad_s, torque_nm, *, torque_wot_nm=None, torque_friction_nm=None, xp=NUMPY
):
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
    return (
        fuel_power_w(engine, omega_rad_s, torque_nm, xp=xp)
        / fuel.lower_heating_value_j_per_kg
        * 1e3
    )


def bsfc_g_kwh(engine: Engine, fuel: Fuel, omega_rad_s, torque_nm):
    """Brake-specific fuel consumption [g/kWh]; nan where the brake power is not positive
    (numpy only: a map for plots and reports)."""
    power_kw = np.asarray(omega_rad_s * torque_nm, dtype=float) / 1e3
    rate = np.asarray(fuel_rate_g_s(engine, fuel, omega_rad_s, torque_nm), dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(power_kw > 0, rate * 3600.0 / power_kw, np.nan)
