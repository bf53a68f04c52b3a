"""ECMS's candidate set on the PS-FHV and its evaluation through :mod:`psfhv_opt.powertrain`.

The candidates of one step (docs/assumptions.md E1, E2, E8) are

* engine on at every CVT ratio N of :func:`ratio_grid` (columns 0 .. len(grid) - 1); with
  the flywheel at rest they start it from rest (a free rotor, recharge from rest);
* engine off with the flywheel taking all of a braking torque (regen share 1) or none of
  it (regen share 0, friction brake only, for a full flywheel), the next two columns;
* engine on with the flywheel held (:mod:`psfhv_opt.powertrain.held`), entered by the
  flywheel brake where it can stop the rotor, at the :data:`HELD_SPEED_POINTS` engine
  speeds of :func:`held_speeds` (the last columns; their N, :func:`held_ratios`, depend on
  the step's car speed: the feasible window lies near N_en).

A candidate is admissible if the model says it is feasible, the shift limit holds from
the previous step's N and the SOC stays in [0, 1] (:func:`admissible`).
"""

from __future__ import annotations

import math

import numpy as np

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.components import engine as engine_model
from psfhv_opt.params import PSFHV
from psfhv_opt.kernels import ecms as kernel
from psfhv_opt.kernels.ecms import SHIFT_TOL
from psfhv_opt.simulation import infeasibility_reason

__all__ = [
    "DEFAULT_RATIO_POINTS",
    "REGEN_FRACTIONS",
    "HELD_SPEED_POINTS",
    "ratio_grid",
    "held_speeds",
    "held_ratios",
    "evaluate_candidates",
    "decode",
    "is_held",
    "admissible",
    "no_candidate_reason",
]

#: CVT ratio grid points for the engine-on candidates (spacing 0.025 on 0.5..2.5).
DEFAULT_RATIO_POINTS = 81
#: Regeneration shares [-] of the two engine-off candidates, in column order (powertrain's).
REGEN_FRACTIONS = pt.REGEN_FRACTIONS
#: Engine speeds of the held candidates (E8): powertrain's, shared with DP.
HELD_SPEED_POINTS = pt.HELD_SPEED_POINTS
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


def held_speeds(params: PSFHV) -> np.ndarray:
    """Engine speeds [rad/s] of the held candidates, idle to the red line."""
    return pt.held_engine_speeds_rad_s(params, HELD_SPEED_POINTS)


def candidate_set(params: PSFHV, grid: np.ndarray) -> pt.CandidateSet:
    """ECMS's candidates on the engine-on ratios ``grid`` [-]: the shared
    :class:`powertrain.CandidateSet` (held at :func:`held_speeds`)."""
    return pt.CandidateSet.for_ratios(params, grid, HELD_SPEED_POINTS)


def held_ratios(params: PSFHV, demand: pt.StepDemand, steps) -> np.ndarray:
    """The held candidates' CVT ratios N [-] at the given steps, (len(steps), H)."""
    omega_c3 = np.asarray(demand.omega_c3_rad_s)[np.atleast_1d(steps)][:, None]
    return pt.held_ratio(params, omega_c3, held_speeds(params)[None, :])


def _fill(shape, index, fuel_rate, soc_rate, lhv_j_per_kg):
    """Dense (fuel power [W], SOC rate [1/s], feasible) tables from a lean evaluation."""
    fuel_w, rate = np.zeros(shape), np.zeros(shape)
    feasible = np.zeros(shape, dtype=bool)
    fuel_w.flat[index] = fuel_rate * lhv_j_per_kg / 1e3
    rate.flat[index] = soc_rate
    feasible.flat[index] = True
    return fuel_w, rate, feasible


def evaluate_candidates(
    params: PSFHV, demand: pt.StepDemand, steps, soc, grid: np.ndarray, full: bool = False
) -> dict:
    """All candidates at the given steps and SOCs [-]: arrays (len(steps), len(grid) + 2 + H).

    Keys: ``pwr_fuel_w`` and ``pwr_net_fw_w`` (net power drawn from the flywheel,
    P_fw + P_spin) [W], ``soc_rate_per_s`` [1/s], ``n_ratio`` [-], ``feasible``; zeros
    where infeasible. The lean forms of the shared :class:`powertrain.CandidateSet`
    give them (only the feasible engine-on and held candidates are evaluated through the
    engine maps); ``full=True`` adds the complete evaluations ``detail_on``,
    ``detail_off`` and ``detail_held`` that an infeasibility report needs.
    """
    steps = np.atleast_1d(steps)
    soc = np.atleast_1d(np.asarray(soc, dtype=float))
    col = lambda x: np.asarray(x)[steps][:, None]  # noqa: E731
    cset = candidate_set(params, grid)
    omega_c3, torque_c3 = col(demand.omega_c3_rad_s), col(demand.torque_c3_nm)
    dt = col(demand.dt_s)
    soc_col = soc[:, None]
    off = cset.engine_off(params, omega_c3, torque_c3, soc_col)
    lhv = params.fuel.lower_heating_value_j_per_kg
    shape_on = (steps.size, grid.size)
    rest = np.flatnonzero(soc <= pt.SOC_REST)
    # a free flywheel at rest starts from rest: each ratio has its own mean speed
    omega_start = (
        cset.start_speeds(params, omega_c3[rest], torque_c3[rest], dt[rest]) if rest.size else None
    )
    fuel_w, rate, feasible_on = _fill(
        shape_on, *cset.engine_on_feasible(params, omega_c3, torque_c3, soc_col, omega_start), lhv
    )
    n_held = cset.held_ratios(params, omega_c3)
    fuel_held, rate_held, feasible_held = _fill(
        n_held.shape, *cset.held_feasible(params, omega_c3, torque_c3, n_held, soc_col, dt), lhv
    )
    shape_off = (steps.size, REGEN_FRACTIONS.size)
    off_of = lambda value: np.broadcast_to(value, shape_off)  # noqa: E731
    rate_all = np.concatenate([rate, off_of(off.soc_rate_per_s), rate_held], axis=1)
    out = {
        "pwr_fuel_w": np.concatenate([fuel_w, np.zeros(shape_off), fuel_held], axis=1),
        "pwr_net_fw_w": -rate_all * params.flywheel.energy_max_j,
        "soc_rate_per_s": rate_all,
        "n_ratio": np.concatenate(
            [np.broadcast_to(grid, shape_on), off_of(off.n_ratio), n_held], axis=1
        ),
        "feasible": np.concatenate(
            [feasible_on, off_of(off.feasible).astype(bool), feasible_held], axis=1
        ),
    }
    if full:
        pwr_wheel = col(demand.pwr_wheel_w)
        omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc_col)
        omega_c2_on = omega_c2 + 0.0 * grid[None, :]
        if rest.size:
            omega_c2_on[rest] = omega_start
        out["detail_on"] = pt.evaluate_engine_on(
            params, omega_c3, torque_c3, pwr_wheel, omega_c2_on, grid[None, :]
        )
        out["detail_off"] = pt.evaluate_engine_off(
            params, omega_c3, torque_c3, pwr_wheel, omega_c2, REGEN_FRACTIONS[None, :]
        )
        out["detail_held"] = pt.evaluate_held(
            params, omega_c3, torque_c3, pwr_wheel, n_held, soc_col, dt
        )
    return out


def decode(grid: np.ndarray, choice, held_n=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate indices -> (engine_on, n_ratio [-] (nan where off), regen share [-]) per
    step (:meth:`powertrain.CandidateSet.decode`); ``held_n`` [-] (steps, H), the held
    candidates' ratios at those steps (:func:`held_ratios`), is needed when a held column
    is chosen (:func:`is_held`)."""
    engine_on, n_ratio, regen, _ = pt.CandidateSet(grid).decode(choice, held_n)
    return engine_on, n_ratio, regen


def is_held(grid: np.ndarray, choice) -> np.ndarray:
    """Whether each candidate index is a held column (engine on, flywheel held)."""
    return pt.CandidateSet(grid).is_held(choice)


def admissible(feasible, n_ratio, soc_next, n_prev: float, dn_limit: float):
    """Candidate mask: feasible, reachable from ``n_prev`` within ``dn_limit`` [-] (no
    limit if ``n_prev`` is nan, at the first step), SOC [-] kept in [0, 1]
    (:func:`psfhv_opt.kernels.ecms.admissible`)."""
    return kernel.admissible(feasible, n_ratio, soc_next, n_prev, dn_limit)


def _nearest_engine_on(params: PSFHV, detail: dict) -> int:
    """The engine-on candidate of row 0 of ``detail`` nearest to feasible: the least
    torque beyond WOT among those at a legal speed, else the nearest to that range."""
    eng = params.engine
    omega_e = np.asarray(detail["omega_e_rad_s"], dtype=float)[0]
    speed_ok = (omega_e >= eng.omega_idle_rad_s) & (omega_e <= eng.omega_max_rad_s)
    if speed_ok.any():
        excess = np.asarray(detail["torque_e_nm"], dtype=float)[0] - engine_model.wot_torque_nm(
            eng, np.clip(omega_e, eng.omega_idle_rad_s, eng.omega_max_rad_s)
        )
        return int(np.flatnonzero(speed_ok)[np.argmin(excess[speed_ok])])
    distance = np.maximum(eng.omega_idle_rad_s - omega_e, omega_e - eng.omega_max_rad_s)
    return int(np.argmin(np.where(np.isfinite(distance), distance, np.inf)))


def no_candidate_reason(
    params: PSFHV,
    row: dict,
    feasible,
    n_ratio,
    soc_next,
    n_prev: float,
    dn_limit: float,
    n_grid: int,
    soc: float = 0.0,
    dt_s: float = 1.0,
) -> str:
    """Why no candidate of one step is admissible (limits, shift rate or SOC range);
    ``row`` is that step's :func:`evaluate_candidates` with ``full=True`` at SOC ``soc``
    [-] over ``dt_s`` [s]. The engine-on and held candidates reported are the nearest
    to feasible (the least engine torque beyond WOT at a legal engine speed)."""
    if feasible.any():
        reachable = feasible
        if math.isfinite(n_prev):
            reachable = feasible & (np.abs(n_ratio - n_prev) <= dn_limit + SHIFT_TOL)
        if not reachable.any():
            return (
                f"no feasible candidate is reachable from N = {n_prev:.3f} within the "
                f"shift limit {dn_limit:g}"
            )
        text = (
            f"every feasible candidate would push the flywheel SOC outside [0, 1] "
            f"(reachable range {soc_next[reachable].min():.4f}..{soc_next[reachable].max():.4f})"
        )
        if "detail_held" in row and not feasible[-HELD_SPEED_POINTS:].any():
            # the flywheel cannot give what it would take, and the engine cannot do without it
            held = row["detail_held"]
            text += "; flywheel held (best of {} engine speeds): {}".format(
                HELD_SPEED_POINTS,
                infeasibility_reason(
                    params, held, (0, _nearest_engine_on(params, held)), soc=soc, dt_s=dt_s
                ),
            )
        return text
    off_reason = infeasibility_reason(params, row["detail_off"], (0, 0))
    on_reason = infeasibility_reason(
        params, row["detail_on"], (0, _nearest_engine_on(params, row["detail_on"]))
    )
    held = row["detail_held"]
    held_reason = infeasibility_reason(
        params, held, (0, _nearest_engine_on(params, held)), soc=soc, dt_s=dt_s
    )
    return (
        f"no feasible candidate: engine off: {off_reason}; engine on (best of {n_grid} "
        f"ratios): {on_reason}; flywheel held (best of {HELD_SPEED_POINTS} engine speeds): "
        f"{held_reason}"
    )
