"""The DP's JAX backend (``dp.solve(backend="jax")``, the default where jax is
installed): the compiled programs of :mod:`psfhv_opt.compiled.dp` fitted to this
package's recursion.

* :func:`run_scan`: the backward scan and the compiled policy, timed;
* :func:`cost_to_go`: the compiled scan's array as the numpy recursion's cost-to-go
  objects (:class:`~psfhv_opt.strategies.dp.core.LinearCostToGo` or, for the boundary
  method, :class:`~psfhv_opt.strategies.dp.core.BoundaryCostToGo` on whole cells);
* :func:`backward_boundary`: the boundary cost-to-go (or any ``problem.cost_to_go``) on
  compiled stages: each step's stage from :func:`psfhv_opt.compiled.dp.stage_function`,
  the recursion and the cost-to-go between the nodes by the numpy code itself (its edge
  search evaluates the numpy candidate set in the edge cells).

Importing this module imports jax.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from psfhv_opt.compiled import dp as compiled_dp
import psfhv_opt.strategies.dp.core as core
import psfhv_opt.strategies.dp.stages as stages
from psfhv_opt.strategies.dp.core import BIG, LinearCostToGo
from psfhv_opt.strategies.dp.problem import DPProblem

__all__ = ["ScanRun", "unsupported", "run_scan", "cost_to_go", "backward_boundary"]


def unsupported(problem: DPProblem) -> str:
    """Why the compiled scan cannot run ``problem`` ("" if it can)."""
    try:
        compiled_dp.layout(problem)
    except ValueError as error:
        return str(error)
    return ""


@dataclass
class ScanRun:
    """The compiled backward scan and policy of one problem."""

    values: np.ndarray  # (n_steps, fine_grid) cost-to-go [g] in the problem's dtype
    edge_steps: list  # steps with a node without a feasible path (an edge of the set)
    decisions: tuple  # (engine_on, n_ratio, regen_fraction, flywheel_held, soc) or None
    stranded: int  # forward steps that found no candidate into the next feasible set
    backward_s: float
    forward_s: float
    problem: DPProblem
    prune: object = None  # compiled_dp.PruneStats: what the pruned scan did per step

    @property
    def value0(self):
        """Step 0's cost-to-go (the numpy recursion's object)."""
        return cost_to_go(self.problem, self.values, steps=[0])[0]


def run_scan(problem: DPProblem, cycle, soc_initial: float, design=None) -> ScanRun:
    """The backward scan, then (where no step has an edge, or for the linear cost-to-go)
    the compiled policy from ``soc_initial`` [-]."""
    start = time.perf_counter()
    values, edges, prune = compiled_dp.backward(problem, cycle, design, with_stats=True)
    backward_s = time.perf_counter() - start
    edge_steps = [int(k) for k in np.flatnonzero(edges)]
    decisions, stranded = None, 0
    if not edge_steps or problem.cost_to_go == "linear":
        *decisions, stranded = compiled_dp.forward_decisions(
            problem, cycle, values, soc_initial, design
        )
    return ScanRun(
        values,
        edge_steps,
        decisions,
        stranded,
        backward_s,
        time.perf_counter() - start - backward_s,
        problem,
        prune,
    )


def cost_to_go(problem: DPProblem, values: np.ndarray, steps=None) -> list:
    """:func:`psfhv_opt.compiled.dp.backward`'s array as the numpy recursion's cost-to-go
    objects of ``steps`` (default every step 0 .. n_steps, the terminal cost last): the
    linear one, or the boundary one on whole cells (the scan's; it has no edge cells)."""
    n = problem.n_steps
    steps = range(n + 1) if steps is None else steps
    out = []
    for k in steps:
        nodes = problem.nodes_at(k)
        if k == n:
            node_values = problem.terminal_cost_g(nodes).astype(problem.dtype)
        else:
            node_values = np.asarray(values[k, : nodes.size])
        if problem.cost_to_go == "linear" or k == n:
            out.append(LinearCostToGo(nodes, node_values))
        else:
            out.append(
                core.boundary_cost_to_go(
                    nodes,
                    node_values,
                    _NO_NARROW_PART,
                    None,
                    k,
                    problem.boundary_points,
                    problem.dtype,
                )
            )
    return out


class _WholeNext:
    """The next step's feasible set as the scan sees it: no part narrower than the grid
    (its cost-to-go has no edge cell), so that no island search runs."""

    @staticmethod
    def narrowest() -> float:
        return np.inf


_NO_NARROW_PART = _WholeNext()


def backward_boundary(problem: DPProblem, cycle, design=None, progress: bool = False) -> list:
    """The backward recursion with ``problem.cost_to_go`` on compiled stages: what
    :func:`psfhv_opt.strategies.dp.backward` returns (its values to rounding: the stages
    here are dense, the numpy ones pruned to the feasible candidates, which give the same
    row minima). Steps at rest with equal keys share one stage."""
    if cycle.n_steps != problem.n_steps:
        raise ValueError(
            f"cycle has {cycle.n_steps} steps, the DP problem {problem.n_steps}: "
            "pass the cycle the problem was built from"
        )
    if problem.state != "uniform":
        # Its compiled stages read and return SOC, not the grid's state: on a speed-spaced
        # grid the values came out 19 % off the numpy recursion's (UDDS head, 61 nodes).
        raise ValueError(
            f"backward_boundary needs a grid equally spaced in SOC (soc_spacing='uniform'), "
            f"not {problem.state!r}: use dp.backward or dp.solve(backend='jax')"
        )
    dtype = problem.dtype
    compiled_stage = compiled_dp.stage_function(problem, cycle, design)
    shared: dict = {}

    def stage_parts(k: int, _following) -> list:
        key = stages.rest_key(problem, k) if problem.at_rest[k] else None
        parts = shared.get(key) if key is not None else None
        if parts is None:
            out = compiled_stage(k)
            next_nodes = problem.nodes_at(k + 1)
            parts = []
            for fuel, soc_next in zip(out[0::2], out[1::2]):
                inside, index, weight = core.locate(next_nodes, soc_next, dtype)
                parts.append((np.where(inside, fuel, dtype(BIG)), index, weight, soc_next, None))
            if key is not None:
                shared[key] = parts
        return parts

    return stages.recurse(problem, stage_parts, progress=progress, desc="DP backward (jax stages)")
