"""The DP's JAX backend (``dp.solve(backend="jax")``, the extra ``fast``): the compiled
programs of :mod:`psfhv_opt.compiled.dp` fitted to this package's recursion.

* :func:`cost_to_go`: the compiled scan's array as the numpy recursion's list of
  :class:`~psfhv_opt.strategies.dp.core.LinearCostToGo`;
* :func:`backward_boundary`: the boundary cost-to-go (or any ``problem.cost_to_go``) on
  compiled stages: each step's stage from :func:`psfhv_opt.compiled.dp.stage_function`,
  the recursion and the cost-to-go between the nodes by the numpy code itself (its edge
  search evaluates the numpy candidate set in the edge cells).

Importing this module imports jax.
"""

from __future__ import annotations

import numpy as np

from psfhv_opt.compiled import dp as compiled_dp
from psfhv_opt.strategies.dp import core, stages
from psfhv_opt.strategies.dp.core import BIG, LinearCostToGo
from psfhv_opt.strategies.dp.problem import DPProblem

__all__ = ["cost_to_go", "backward_boundary"]


def cost_to_go(problem: DPProblem, values: np.ndarray) -> list[LinearCostToGo]:
    """:func:`psfhv_opt.compiled.dp.backward`'s array as the numpy recursion's list of
    :class:`LinearCostToGo` (steps 0 .. n_steps, the terminal cost last)."""
    n = problem.n_steps
    out = [LinearCostToGo(problem.nodes_at(k), np.asarray(values[k, :problem.nodes_at(k).size]))
           for k in range(n)]
    end = problem.nodes_at(n)
    return out + [LinearCostToGo(end, problem.terminal_cost_g(end).astype(problem.dtype))]


def backward_boundary(problem: DPProblem, cycle, design=None, progress: bool = False) -> list:
    """The backward recursion with ``problem.cost_to_go`` on compiled stages: what
    :func:`psfhv_opt.strategies.dp.backward` returns (its values to rounding: the stages
    here are dense, the numpy ones pruned to the feasible candidates, which give the same
    row minima). Steps at rest with equal keys share one stage."""
    from tqdm.auto import tqdm

    if cycle.n_steps != problem.n_steps:
        raise ValueError(f"cycle has {cycle.n_steps} steps, the DP problem {problem.n_steps}: "
                         "pass the cycle the problem was built from")
    n, dtype = problem.n_steps, problem.dtype
    values: list = [None] * (n + 1)
    values[n] = core.TerminalCostToGo(problem.nodes_at(n), problem.terminal_cost_g)
    dense = stages.dense_stage_fn(problem)
    compiled_stage = compiled_dp.stage_function(problem, cycle, design)
    shared: dict = {}
    bar = tqdm(total=n, desc="DP backward (jax stages)", unit="step", disable=not progress,
               leave=False)
    for k in range(n - 1, -1, -1):
        key = stages.rest_key(problem, k) if problem.at_rest[k] else None
        parts = shared.get(key) if key is not None else None
        if parts is None:
            out = compiled_stage(k)
            next_nodes = problem.nodes_at(k + 1)
            parts = []
            for fuel, soc_next in zip(out[0::2], out[1::2]):
                inside, index, weight = core.locate(next_nodes, soc_next, dtype)
                parts.append((np.where(inside, fuel, dtype(BIG)), index, weight, soc_next,
                              None))
            if key is not None:
                shared[key] = parts
        following = None if k == n - 1 else values[k + 1]
        node_values = core.step_values(parts, following, problem.terminal_cost_g, dtype)
        values[k] = core.make_cost_to_go(problem.cost_to_go, problem.nodes_at(k), node_values,
                                         values[k + 1], dense, k, problem.boundary_points,
                                         dtype)
        bar.update()
    bar.close()
    return values
