"""Engine drive with the flywheel held: the paper's "engine drive, flywheel off" (Sec. 3,
Eq. 17), getting into it, and out of it.

* **Held.** A brake holds carrier 2 at rest and reacts its lever torque f1 tau; the engine
  drives through the lever alone, f2 w_e = f3 w_c3. This is the engine-on evaluation
  (:func:`~psfhv_opt.powertrain.engine_on.evaluate_engine_on`) with w_c2 = 0: no
  flywheel power, no spin loss. At standstill the engine is decoupled (N = N_en) and
  idles, carrying the auxiliaries. The acceleration run's "engine_only" phase is the same
  physics (:mod:`psfhv_opt.performance.dynamics`, Eq. 17).
* **Getting in.** From SOC > 0 the flywheel brake stops the rotor within the step and
  dissipates its energy, SOC E_max [J], booked as ``pwr_fw_brake_w`` = SOC E_max / dt
  (the step ends at SOC 0). Its limits per engagement are ``flywheel.brake_energy_max_j``
  and ``flywheel.brake_power_max_w`` (A15); the step is evaluated held throughout (the
  stop is short beside the step, and its spin loss is part of the dissipated energy).
* **Getting out.** Releasing the brake at SOC 0 is an engine-on candidate with a free
  flywheel, evaluated at the mean speed of a start from rest
  (:func:`~psfhv_opt.powertrain.engine_on.omega_c2_from_rest_rad_s`): in recharge
  (N > N_fn) the lever spins the rotor up.

A flywheel whose SOC is at most :data:`SOC_REST` is at rest.
"""

from __future__ import annotations

import numpy as np

from psfhv_opt.backend import NUMPY
from psfhv_opt.params import PSFHV
from psfhv_opt.powertrain.engine_on import engine_on_rates_feasible, evaluate_engine_on

__all__ = [
    "SOC_REST",
    "HELD_SPEED_POINTS",
    "held_engine_speeds_rad_s",
    "held_ratio",
    "flywheel_brake_w",
    "flywheel_brake_ok",
    "flywheel_brake",
    "evaluate_held",
    "held_rates_feasible",
]

#: SOC [-] at or below which the flywheel is at rest (E <= 1 mJ, the rotor below 0.2 rad/s).
SOC_REST = 1e-9
#: Engine speeds of the held candidates of ECMS and DP (250 rpm apart for the default engine).
HELD_SPEED_POINTS = 23
_END_MARGIN = 1e-6  # [-] relative: the end speeds inside the engine's speed range


def held_engine_speeds_rad_s(params: PSFHV, points: int = HELD_SPEED_POINTS) -> np.ndarray:
    """Engine speeds [rad/s] at which ECMS and DP place their held candidates: ``points``
    evenly spaced from idle to the red line (docs/assumptions.md E8, D8), the two ends
    1e-6 inside: at the limit itself, the engine speed that the lever gives back from the
    held ratio is the limit to round-off, and its feasibility would depend on how the
    arithmetic was compiled (numpy and JAX disagreed at idle)."""
    eng = params.engine
    return np.linspace(
        eng.omega_idle_rad_s * (1.0 + _END_MARGIN),
        eng.omega_max_rad_s * (1.0 - _END_MARGIN),
        points,
    )


def held_ratio(params: PSFHV, omega_c3_rad_s, omega_e_rad_s, *, xp=NUMPY):
    """The CVT ratio N [-] at which the engine turns at ``omega_e_rad_s`` [rad/s] with
    carrier 2 held: f2(N) w_e = f3 w_c3. At standstill N_en (the engine decoupled). The
    held candidates of ECMS and DP are placed by engine speed with it, because the
    feasible window lies near N_en, where f2 -> 0 and w_e goes as 1 / (N - N_en)."""
    d = params.design
    f2 = (d.k3 + 1.0) * omega_c3_rad_s / omega_e_rad_s
    return (f2 * (d.k2 - d.k1) / (d.k1 + 1.0) + d.k3) / d.k2


def flywheel_brake_w(params: PSFHV, soc, dt_s, *, xp=NUMPY):
    """Power [W] the flywheel brake dissipates to stop the rotor from SOC [-] within a
    step of ``dt_s`` [s]: SOC E_max / dt (0 at rest)."""
    return xp.fmax(soc, 0.0) * params.flywheel.energy_max_j / dt_s


def flywheel_brake_ok(params: PSFHV, soc, dt_s, *, xp=NUMPY):
    """Whether the flywheel brake can stop the rotor from SOC [-] within ``dt_s`` [s]: its
    energy per engagement and its mean power within ``flywheel.brake_energy_max_j`` and
    ``flywheel.brake_power_max_w`` (1e-9 relative tolerance)."""
    fw = params.flywheel
    energy_j = xp.fmax(soc, 0.0) * fw.energy_max_j
    return xp.logical_and(
        energy_j <= fw.brake_energy_max_j * (1.0 + 1e-9),
        energy_j / dt_s <= fw.brake_power_max_w * (1.0 + 1e-9),
    )


def flywheel_brake(params: PSFHV, soc, dt_s, *, xp=NUMPY):
    """Entering the held mode from SOC [-] within ``dt_s`` [s]: (whether the flywheel brake
    can stop the rotor, :func:`flywheel_brake_ok`; the SOC rate [1/s] its dissipation
    adds, :func:`flywheel_brake_w` / E_max). The held candidates of every optimiser and
    the replay compose the engine with carrier 2 at rest and this."""
    return (
        flywheel_brake_ok(params, soc, dt_s, xp=xp),
        flywheel_brake_w(params, soc, dt_s, xp=xp) / params.flywheel.energy_max_j,
    )


def evaluate_held(
    params: PSFHV, omega_c3_rad_s, torque_c3_nm, pwr_wheel_w, n_ratio, soc, dt_s, *, xp=NUMPY
) -> dict:
    """Engine on with the flywheel held, entered from SOC [-] (0: already held) over a step
    of ``dt_s`` [s]; the keys of :func:`evaluate_engine_on`, with ``pwr_fw_brake_w`` [W] the
    flywheel brake's dissipation, ``soc_rate_per_s`` = -SOC / dt and ``flywheel_held``
    (True). ``feasible`` adds the brake's limits to the engine's."""
    zero = 0.0 * omega_c3_rad_s
    brake_w = flywheel_brake_w(params, soc, dt_s, xp=xp)
    out = evaluate_engine_on(
        params,
        omega_c3_rad_s,
        torque_c3_nm,
        pwr_wheel_w,
        zero,
        n_ratio,
        pwr_fw_brake_w=brake_w,
        xp=xp,
    )
    out["feasible"] = xp.logical_and(out["feasible"], flywheel_brake_ok(params, soc, dt_s, xp=xp))
    out["flywheel_held"] = 1.0 + 0.0 * out["tau_nm"]
    if xp.is_numpy:
        out["feasible"] = np.asarray(out["feasible"], dtype=bool)
        out["flywheel_held"] = np.asarray(out["flywheel_held"], dtype=bool)
    return out


def held_rates_feasible(params: PSFHV, omega_c3_rad_s, torque_c3_nm, n_ratio, soc, dt_s):
    """The feasible held candidates, lean (numpy), as
    :func:`~psfhv_opt.powertrain.engine_on.engine_on_rates_feasible`: ``omega_c3_rad_s``,
    ``torque_c3_nm``, ``soc`` [-] and ``dt_s`` [s] are columns of shape (S, 1) (or
    scalars), ``n_ratio`` [-] has shape (R,) or (S, R). Returns ``(index, fuel_rate_g_s,
    soc_rate_per_s)`` into the flat (S, R) grid, with the values of :func:`evaluate_held`."""
    soc = np.asarray(soc, dtype=float)
    rows = np.broadcast_shapes(np.shape(omega_c3_rad_s), np.shape(soc), (1, 1))[:-1]
    zero = np.zeros(rows + (1,), dtype=np.asarray(n_ratio).dtype)
    index, fuel_rate, soc_rate = engine_on_rates_feasible(
        params, omega_c3_rad_s, torque_c3_nm, zero, n_ratio
    )
    row = index // np.shape(n_ratio)[-1]
    soc_row = np.broadcast_to(soc, rows + (1,)).reshape(-1)[row]
    dt_row = np.broadcast_to(np.asarray(dt_s, dtype=float), rows + (1,)).reshape(-1)[row]
    ok, brake_rate = flywheel_brake(params, soc_row, dt_row)
    ok = np.asarray(ok, dtype=bool)
    keep = np.flatnonzero(ok)
    return index[keep], fuel_rate[keep], (soc_rate - brake_rate)[keep]
