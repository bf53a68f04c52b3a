"""Deterministic dynamic programming over the flywheel SOC (the global-optimum reference).

Problem (same candidates and constraints as ECMS, on the shared backward model):

* state: flywheel SOC [-] on ``soc_grid`` equally spaced nodes in [``soc_min``, ``soc_max``];
* controls per step: engine on with the CVT ratio N on ``ratio_grid`` equally spaced values
  in [n_min, n_max]; engine off with regen_fraction 1; when braking also engine off with
  regen_fraction 0 (all braking on the friction brake);
* stage cost: fuel [g] over the step; infeasible candidates, and next states outside the
  SOC grid, cost ``BIG``;
* terminal cost: ``soc_penalty_g`` [g per unit SOC] times the distance of the final SOC
  outside the window [soc_final - soc_final_tol, soc_final + soc_final_tol], evaluated
  exactly at the continuous final SOC.

The CVT shift-rate limit is not a state: with the default dn_max = 2.0 1/s and 1 s steps
every ratio is reachable from every other, and :func:`solve` raises ValueError when
dn_max * dt is smaller than n_max - n_min on any step (docs/dp.md).

The forward pass starts at ``soc_initial`` and at each step takes the candidate that
minimises stage fuel + cost-to-go at the actual (off-grid) SOC, evaluated in float64; the
decisions are then replayed by :func:`psfhv_opt.simulation.simulate`, whose fuel is the
reported fuel.

Where each part lives:

* :mod:`.core` -- the one DP core (cost-to-go, reference recursion, the fast step, the
  policy), shared with the comparison vehicles;
* :mod:`.problem` -- options, grids, terminal cost;
* :mod:`.stages` -- the candidates' fuel and next SOC on the shared powertrain model;
* :mod:`.recursion` -- the backward pass (serial); :mod:`.pipeline` -- its two-process form;
* :mod:`.policy` -- the forward pass; :mod:`.solver` -- :func:`solve`.
"""

from psfhv_opt.strategies.dp.core import BIG, CostToGo
from psfhv_opt.strategies.dp.policy import forward
from psfhv_opt.strategies.dp.problem import (
    DEFAULT_RATIO_GRID,
    DEFAULT_SOC_GRID,
    DEFAULT_SOC_SPACING,
    SWEEP_SOC_GRID,
    DPProblem,
    build_problem,
)
from psfhv_opt.strategies.dp.recursion import backward, backward_reference
from psfhv_opt.strategies.dp.solver import solve

__all__ = [
    "solve",
    "DPProblem",
    "build_problem",
    "backward",
    "backward_reference",
    "forward",
    "CostToGo",
    "BIG",
    "DEFAULT_SOC_GRID",
    "DEFAULT_RATIO_GRID",
    "DEFAULT_SOC_SPACING",
    "SWEEP_SOC_GRID",
]
