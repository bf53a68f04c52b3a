"""ECMS's candidate set on the PS-FHV and its evaluation through :mod:`psfhv_opt.powertrain`.

The candidates of one step (docs/assumptions.md E1, E2) are

* engine on at every CVT ratio N of :func:`ratio_grid` (columns 0 .. len(grid) - 1),
* engine off with the flywheel taking all of a braking torque (regen share 1) or none of
  it (regen share 0, friction brake only, for a full flywheel), the last two columns.

A candidate is admissible if the model says it is feasible, the shift limit holds from
the previous step's N and the SOC stays in [0, 1] (:func:`admissible`).
"""

from __future__ import annotations

import math

import numpy as np

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.params import PSFHV
from psfhv_opt.simulation import SHIFT_TOL, SOC_TOL, infeasibility_reason

__all__ = ["DEFAULT_RATIO_POINTS", "REGEN_FRACTIONS", "ratio_grid", "evaluate_candidates",
           "decode", "admissible", "no_candidate_reason"]

#: CVT ratio grid points for the engine-on candidates (spacing 0.025 on 0.5..2.5).
DEFAULT_RATIO_POINTS = 81
#: Regeneration shares [-] of the two engine-off candidates, in column order.
REGEN_FRACTIONS = np.array([1.0, 0.0])
_NEAR_EN_POINTS = 16
_NEAR_EN_RATIO = 0.8


def ratio_grid(params: PSFHV, points: int) -> np.ndarray:
    """Engine-on CVT ratio candidates [-]: ``points`` evenly spaced on [N_min, N_max], plus
    16 geometrically closer to the engine-neutral point N_en.

    Near N_en the engine speed goes as 1/(N - N_en), so a uniform grid jumps over the
    whole engine speed range there; the extra points step the engine speed by ~25 %.
    """
    if not isinstance(points, (int, np.integer)) or isinstance(points, bool) or points < 2:
        raise ValueError(f"ratio_points = {points!r}: must be an integer >= 2")
    design = params.design
    uniform = np.linspace(design.n_min, design.n_max, int(points))
    n_en, _ = kinematics.mode_points(design.k1, design.k2, design.k3)
    spacing = (design.n_max - design.n_min) / (int(points) - 1)
    offsets = spacing * _NEAR_EN_RATIO ** np.arange(1, _NEAR_EN_POINTS + 1)
    near = np.concatenate([n_en + offsets, n_en - offsets])
    near = near[(near >= design.n_min) & (near <= design.n_max)]
    return np.unique(np.concatenate([uniform, near]))


def evaluate_candidates(params: PSFHV, demand: pt.StepDemand, steps, soc, grid: np.ndarray,
                        full: bool = False) -> dict:
    """All candidates at the given steps and SOCs [-]: arrays (len(steps), len(grid) + 2).

    Keys: ``pwr_fuel_w`` and ``pwr_net_fw_w`` (net power drawn from the flywheel,
    P_fw + P_spin) [W], ``soc_rate_per_s`` [1/s], ``n_ratio`` [-], ``feasible``. The lean
    evaluations :func:`powertrain.engine_on_rates_feasible` (only the feasible engine-on
    candidates) and :func:`powertrain.engine_off_rates` give them; ``full=True`` adds
    the complete evaluations ``detail_on`` and ``detail_off`` that an infeasibility
    report needs.
    """
    steps = np.atleast_1d(steps)
    soc = np.atleast_1d(np.asarray(soc, dtype=float))
    col = lambda x: np.asarray(x)[steps][:, None]  # noqa: E731
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc)[:, None]
    omega_c3, torque_c3 = col(demand.omega_c3_rad_s), col(demand.torque_c3_nm)
    off = pt.engine_off_rates(params, omega_c3, torque_c3, omega_c2, REGEN_FRACTIONS[None, :])
    shape_on = (steps.size, grid.size)
    fuel_w = np.zeros(shape_on)
    rate = np.zeros(shape_on)
    feasible_on = np.zeros(shape_on, dtype=bool)
    # Only feasible candidates come back (the WOT curve and the fuel map are evaluated
    # only where the engine speed and torque can be feasible); the rest stay masked.
    index, fuel_rate, soc_rate = pt.engine_on_rates_feasible(params, omega_c3, torque_c3,
                                                             omega_c2, grid)
    fuel_w.flat[index] = fuel_rate * params.fuel.lower_heating_value_j_per_kg / 1e3
    rate.flat[index] = soc_rate
    feasible_on.flat[index] = True
    shape_off = (steps.size, REGEN_FRACTIONS.size)
    off_of = lambda key: np.broadcast_to(off[key], shape_off)  # noqa: E731
    rate_all = np.concatenate([rate, off_of("soc_rate_per_s")], axis=1)
    out = {
        "pwr_fuel_w": np.concatenate([fuel_w, np.zeros(shape_off)], axis=1),
        "pwr_net_fw_w": -rate_all * params.flywheel.energy_max_j,
        "soc_rate_per_s": rate_all,
        "n_ratio": np.concatenate([np.broadcast_to(grid, shape_on), off_of("n_ratio")], axis=1),
        "feasible": np.concatenate([feasible_on, off_of("feasible").astype(bool)], axis=1),
    }
    if full:
        pwr_wheel = col(demand.pwr_wheel_w)
        out["detail_on"] = pt.evaluate_engine_on(params, omega_c3, torque_c3, pwr_wheel,
                                                 omega_c2, grid[None, :])
        out["detail_off"] = pt.evaluate_engine_off(params, omega_c3, torque_c3, pwr_wheel,
                                                   omega_c2, REGEN_FRACTIONS[None, :])
    return out


def decode(grid: np.ndarray, choice) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate indices -> (engine_on, n_ratio [-] (nan where off), regen share [-]) per step."""
    choice = np.asarray(choice, dtype=int)
    engine_on = choice < grid.size
    n_ratio = np.where(engine_on, grid[np.minimum(choice, grid.size - 1)], np.nan)
    regen = np.where(engine_on, 1.0, REGEN_FRACTIONS[np.maximum(choice - grid.size, 0)])
    return engine_on, n_ratio, regen


def admissible(feasible, n_ratio, soc_next, n_prev: float, dn_limit: float):
    """Candidate mask: feasible, reachable from ``n_prev`` within ``dn_limit`` [-] (no
    limit if ``n_prev`` is nan, at the first step), SOC [-] kept in [0, 1]."""
    mask = feasible & (soc_next >= -SOC_TOL) & (soc_next <= 1.0 + SOC_TOL)
    if math.isfinite(n_prev):
        mask &= np.abs(n_ratio - n_prev) <= dn_limit + SHIFT_TOL
    return mask


def no_candidate_reason(params: PSFHV, row: dict, feasible, n_ratio, soc_next, n_prev: float,
                        dn_limit: float, n_grid: int) -> str:
    """Why no candidate of one step is admissible (limits, shift rate or SOC range);
    ``row`` is that step's :func:`evaluate_candidates` with ``full=True``."""
    if feasible.any():
        reachable = feasible
        if math.isfinite(n_prev):
            reachable = feasible & (np.abs(n_ratio - n_prev) <= dn_limit + SHIFT_TOL)
        if not reachable.any():
            return (f"no feasible candidate is reachable from N = {n_prev:.3f} within the "
                    f"shift limit {dn_limit:g}")
        return (f"every feasible candidate would push the flywheel SOC outside [0, 1] "
                f"(reachable range {soc_next[reachable].min():.4f}..{soc_next[reachable].max():.4f})")
    off_reason = infeasibility_reason(params, row["detail_off"], (0, 0))
    on = row["detail_on"]
    # Report the engine-on candidate nearest to feasible: the one with the most torque headroom
    # among those at a legal speed, else the one nearest the legal speed range.
    eng = params.engine
    omega_e = np.asarray(on["omega_e_rad_s"])[0]
    speed_ok = (omega_e >= eng.omega_idle_rad_s) & (omega_e <= eng.omega_max_rad_s)
    if speed_ok.any():
        torque = np.asarray(on["torque_e_nm"])[0]
        j = int(np.flatnonzero(speed_ok)[np.argmin(torque[speed_ok])])
    else:
        distance = np.maximum(eng.omega_idle_rad_s - omega_e, omega_e - eng.omega_max_rad_s)
        distance = np.where(np.isfinite(distance), distance, np.inf)
        j = int(np.argmin(distance))
    on_reason = infeasibility_reason(params, on, (0, j))
    return (f"no feasible candidate: engine off: {off_reason}; engine on (best of {n_grid} "
            f"ratios): {on_reason}")
