"""The exact method of an ECMS pass on the PS-FHV: step by step, every candidate evaluated
through the powertrain model at the SOC reached so far (about one model call per step)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.params import PSFHV
from psfhv_opt.strategies.ecms.candidates import (
    admissible,
    evaluate_candidates,
    no_candidate_reason,
)
from psfhv_opt.strategies.ecms.step_loop import CandidateFilter, StepCandidates, choose_steps

__all__ = ["Block", "exact_block", "stop_details"]


@dataclass
class Block:
    """Decisions and SOC over steps [start, stop) of one pass."""

    choice: np.ndarray  # candidate index per step (-1 from a stop on)
    soc: np.ndarray  # SOC [-] at each step start, and after the last step
    factor: np.ndarray  # equivalence factor s [-] used at each step (nan from a stop on)
    n_last: float  # CVT ratio [-] of the last step taken
    stopped_at: int = -1  # step with no admissible candidate, or -1
    reason: str = ""
    soc_bound: int = 0  # at a stop: -1 if the SOC would fall below 0, +1 above 1, else 0
    released: int = 0  # steps at which the candidate filter kept nothing and was released


def stop_details(
    params: PSFHV, demand: pt.StepDemand, k: int, soc: float, n_prev: float, grid: np.ndarray
) -> tuple[str, int]:
    """Why step k has no admissible candidate at SOC ``soc`` [-] after CVT ratio ``n_prev``,
    and the SOC bound it hits (-1 below 0, +1 above 1, 0 if none)."""
    row = evaluate_candidates(params, demand, k, soc, grid, full=True)
    feasible = row["feasible"][0]
    dt = float(demand.dt_s[k])
    soc_next = soc + row["soc_rate_per_s"][0] * dt
    reason = no_candidate_reason(
        params,
        row,
        feasible,
        row["n_ratio"][0],
        soc_next,
        n_prev,
        params.design.dn_max_per_s * dt,
        grid.size,
        soc=soc,
        dt_s=dt,
    )
    bound = 0
    if feasible.any() and np.all(soc_next[feasible] < 0.0):
        bound = -1
    elif feasible.any() and np.all(soc_next[feasible] > 1.0):
        bound = 1
    return reason, bound


def exact_block(
    params: PSFHV,
    demand: pt.StepDemand,
    start: int,
    stop: int,
    soc_start: float,
    n_prev: float,
    factor: Callable[[int, float], float],
    grid: np.ndarray,
    allow: CandidateFilter | None = None,
) -> Block:
    """ECMS over steps [start, stop) from ``soc_start`` [-] after CVT ratio ``n_prev`` [-]
    (nan: no shift limit), each step evaluated at the SOC reached so far; ``factor(k,
    soc)`` gives s [-] at step k; ``allow`` filters the admissible candidates
    (:func:`~psfhv_opt.strategies.ecms.step_loop.choose_steps`)."""
    dn_max = params.design.dn_max_per_s

    def candidates(k: int, soc: float, n_last: float) -> StepCandidates:
        row = evaluate_candidates(params, demand, k, soc, grid)
        dt = float(demand.dt_s[k])
        soc_next = soc + row["soc_rate_per_s"][0] * dt
        n_ratio = row["n_ratio"][0]
        mask = admissible(row["feasible"][0], n_ratio, soc_next, n_last, dn_max * dt)
        return StepCandidates(
            row["pwr_fuel_w"][0], row["pwr_net_fw_w"][0], soc_next, mask, carry=n_ratio
        )

    chosen = choose_steps(
        range(start, stop), soc_start, candidates, factor, carry=n_prev, allow=allow
    )
    block = Block(chosen.choice, chosen.soc, chosen.factor, chosen.carry, released=chosen.released)
    if chosen.stopped_at >= 0:
        k = chosen.stopped_at
        block.stopped_at = k
        block.reason, block.soc_bound = stop_details(
            params, demand, k, chosen.soc[k - start], chosen.carry, grid
        )
    return block
