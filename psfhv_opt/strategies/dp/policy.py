"""The PS-FHV DP's forward pass: from soc_initial, each step takes the candidate with the
least stage fuel + cost-to-go at the actual (off-grid) SOC, in float64
(:func:`psfhv_opt.strategies.dp.core.forward` on :func:`stages.candidates`)."""

from __future__ import annotations

import psfhv_opt.strategies.dp.core as core
import psfhv_opt.strategies.dp.stages as stages
from psfhv_opt.strategies.dp.problem import DPProblem

__all__ = ["forward", "decisions"]


def decisions(problem: DPProblem, values: list, soc_initial: float):
    """Policy from the cost-to-go (:func:`psfhv_opt.strategies.dp.recursion.backward`).

    Returns (engine_on, n_ratio, regen_fraction, flywheel_held, soc, stranded): soc of
    length n_steps + 1; n_ratio is nan where the engine is off and the step's held ratio
    where the flywheel is held (engine_on includes the held steps); stranded is the number
    of steps at which no candidate reached the next step's feasible set (:func:`core.forward`).
    """
    choice, x, stranded = core.forward(
        lambda k, x: stages.candidates(problem, k, x), values, float(problem.to_state(soc_initial))
    )
    engine_on, n_cmd, regen, held = problem.candidate_set().decode(choice, problem.held_ratios)
    soc = problem.to_soc(x)
    soc[0] = soc_initial  # exactly (a state round trip rounds)
    return engine_on, n_cmd, regen, held, soc, stranded


def forward(problem: DPProblem, values: list, soc_initial: float):
    """(engine_on, n_ratio, regen_fraction, soc) of :func:`decisions`."""
    engine_on, n_cmd, regen, _, soc, _ = decisions(problem, values, soc_initial)
    return engine_on, n_cmd, regen, soc
