"""The PS-FHV DP's forward pass: from soc_initial, each step takes the candidate with the
least stage fuel + cost-to-go at the actual (off-grid) SOC, in float64
(:func:`psfhv_opt.strategies.dp.core.forward` on :func:`stages.candidates`)."""

from __future__ import annotations

import numpy as np

from psfhv_opt.strategies.dp import core, stages
from psfhv_opt.strategies.dp.problem import DPProblem

__all__ = ["forward", "decisions"]


def decisions(problem: DPProblem, values: list, soc_initial: float):
    """(engine_on, n_ratio, regen_fraction, soc, stranded): the policy's decisions, the SOC
    trajectory (n_steps + 1) and the number of steps at which no candidate reached the
    next step's feasible set (:func:`core.forward`). n_ratio is nan where the engine is
    off."""
    ratio = problem.ratio_nodes
    choice, soc, stranded = core.forward(lambda k, x: stages.candidates(problem, k, x),
                                         values, soc_initial)
    engine_on = choice < ratio.size
    n_cmd = np.where(engine_on, ratio[np.minimum(choice, ratio.size - 1)], np.nan)
    regen = np.where(choice == ratio.size + 1, 0.0, 1.0)
    return engine_on, n_cmd, regen, soc, stranded


def forward(problem: DPProblem, values: list, soc_initial: float):
    """Policy from the cost-to-go (:func:`psfhv_opt.strategies.dp.recursion.backward`):
    (engine_on, n_ratio, regen_fraction, soc), soc of length n_steps + 1."""
    return decisions(problem, values, soc_initial)[:4]
