"""The one deterministic DP over one state on a grid (DPM / DynaProg style).

The PS-FHV DP (:mod:`psfhv_opt.strategies.dp`, state = flywheel SOC) and the comparison
vehicles' DP (:mod:`psfhv_opt.vehicles.control`, state = battery SOC) both run on this
module. A problem is

* a grid of equally spaced state nodes per step;
* a stage: for step k and states x, the stage cost of every candidate control (e.g. fuel
  [g]), the next state, and whether the candidate is feasible;
* a terminal cost, evaluated exactly at the continuous final state (so a final window may
  be narrower than the node spacing).

Infeasible candidates, and next states off the next step's grid, cost :data:`BIG` (a
finite stand-in for +inf, as DPM's ``MyInf``, so that the interpolation never forms
inf - inf). The cost-to-go of a step, :class:`CostToGo`, holds the value at the nodes and
interpolates linearly between them.

Two paths compute the same cost-to-go:

* the **reference** :func:`backward`: a dense stage callback on every node, float64, one
  step after the other. It is the readable definition of the recursion (the comparison
  vehicles use it as is);
* the **fast** :func:`step_values`: the recursion of one step over stage parts computed
  beforehand (the next state already located on the next grid, sparse rows of feasible
  candidates only, any float dtype), which the PS-FHV recursion and its two-process
  pipeline run. A test ties it to the reference.

:func:`forward` is the policy of both: at each step, the candidate with the least stage
cost + cost-to-go at the actual (off-grid) state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["BIG", "FEASIBLE_BELOW", "CostToGo", "DPSolution", "locate", "interpolate",
           "row_min", "step_values", "reference_step", "window_penalty", "backward",
           "forward", "solve"]

#: Cost that stands for +inf (infeasible), as DPM's MyInf.
BIG = 1e30
#: Values at or above this are infeasible (a BIG node mixed into an interpolation stays far
#: above any physical cost).
FEASIBLE_BELOW = 1e29

#: stage(k, x) -> (cost, x_next, feasible), broadcasting to (S, U) for x of shape (S, 1)
StageFn = Callable[[int, np.ndarray], tuple]
#: candidates(k, x) -> (cost, x_next) of shape (U,) at one state x, cost BIG where infeasible
CandidatesFn = Callable[[int, float], tuple]


def check_nodes(nodes) -> np.ndarray:
    """The state nodes as float64: 1-D, at least two, increasing and equally spaced."""
    nodes = np.asarray(nodes, dtype=float)
    if nodes.ndim != 1 or nodes.size < 2 or np.any(np.diff(nodes) <= 0):
        raise ValueError("state_nodes must be a 1-D array of at least two increasing values")
    spacing = np.diff(nodes)
    if not np.allclose(spacing, spacing[0], rtol=1e-9, atol=0.0):
        raise ValueError("state_nodes must be equally spaced")
    return nodes


def locate(nodes: np.ndarray, x, dtype):
    """Lower node index and weight of the states ``x`` on equally spaced ``nodes``, and
    whether each lies on the grid: (inside, index, weight), in ``dtype``.

    Off-grid indices are left unclipped; :func:`interpolate` clips them, and callers mask
    them with ``inside``. States that are not finite (an infeasible candidate's rates may
    be) are off the grid.
    """
    lo, n_nodes = nodes[0], nodes.size
    pos = (x - dtype(lo)) * dtype((n_nodes - 1) / (nodes[-1] - lo))
    inside = (pos >= 0) & (pos <= n_nodes - 1)
    # nan or far off-grid positions cast to arbitrary indices; they are masked by inside
    with np.errstate(invalid="ignore"):
        index = pos.astype(np.int32)
    return inside, index, pos - index


def interpolate(values: np.ndarray, index: np.ndarray, weight: np.ndarray):
    """Linear interpolation between node ``values`` from node index and weight (see
    :func:`locate`), in the dtype of ``values``."""
    return (np.take(values, index, mode="clip")
            + weight * np.take(np.diff(values), index, mode="clip"))


def row_min(cost: np.ndarray, bounds, big):
    """Least cost per node: over the last axis (dense rows, ``bounds`` None) or per row
    segment (sparse: ``bounds`` (S + 1,) are the row boundaries in the flat ``cost``);
    ``big`` for a node without candidates."""
    if bounds is None:
        return cost.min(axis=-1)
    best = np.full(bounds.size - 1, big, dtype=cost.dtype)
    filled = bounds[1:] > bounds[:-1]
    if cost.size:
        best[filled] = np.minimum.reduceat(cost, bounds[:-1][filled])
    return best


@dataclass(frozen=True)
class CostToGo:
    """Cost-to-go of one step: ``values`` at the equally spaced ``nodes`` (float64 [-]),
    BIG where no feasible path starts; linear interpolation between the nodes."""

    nodes: np.ndarray
    values: np.ndarray

    @property
    def feasible(self) -> np.ndarray:
        """Nodes from which a feasible path exists (bool)."""
        return self.values < FEASIBLE_BELOW

    def gather(self, index: np.ndarray, weight: np.ndarray) -> np.ndarray:
        """Interpolated cost-to-go at located states (:func:`locate`), in the values' dtype
        (the fast path; callers mask the off-grid states)."""
        return interpolate(self.values, index, weight)

    def at(self, x) -> np.ndarray:
        """Cost-to-go at states ``x`` (float64), BIG off the grid."""
        inside, index, weight = locate(self.nodes, np.asarray(x, dtype=np.float64), np.float64)
        # only the two nodes each state needs, in float64 (the same numbers as np.diff)
        lower = np.take(self.values, index, mode="clip").astype(np.float64)
        upper = np.take(self.values, index + 1, mode="clip").astype(np.float64)
        return np.where(inside, lower + weight * (upper - lower), BIG)

    def value_at(self, x0: float) -> float:
        """Cost-to-go at one state (float; >= FEASIBLE_BELOW means infeasible)."""
        return float(np.interp(x0, self.nodes, self.values.astype(np.float64)))

    def feasible_intervals(self) -> list[tuple[float, float]]:
        """The states [-] from which a feasible path exists, as closed intervals (lo, hi):
        runs of feasible nodes (the interpolation between a feasible and an infeasible
        node is infeasible)."""
        feasible = np.concatenate([[False], self.feasible, [False]])
        edges = np.flatnonzero(np.diff(feasible.astype(np.int8)))
        return [(float(self.nodes[a]), float(self.nodes[b - 1]))
                for a, b in zip(edges[::2], edges[1::2])]


def step_values(parts, cost_to_go: CostToGo | None, terminal_cost: Callable, dtype):
    """Fast path: cost-to-go at the nodes of one step from its stage ``parts``.

    Each part is (cost, index, weight, x_next, bounds): stage cost [g] (BIG where the
    candidate is infeasible or leaves the next grid), the next state located on the next
    grid (:func:`locate`), the next state itself, and the row boundaries of a sparse part
    (None for dense rows). ``cost_to_go`` is the next step's; at the last step it is None
    and ``terminal_cost`` is evaluated at the next state.
    """
    best = None
    for cost, index, weight, x_next, bounds in parts:
        if cost_to_go is None:
            total = cost + terminal_cost(x_next).astype(dtype)
        else:
            total = cost + cost_to_go.gather(index, weight)
        part_best = row_min(total, bounds, dtype(BIG))
        best = part_best if best is None else np.minimum(best, part_best)
    return np.minimum(best, dtype(BIG))


def window_penalty(target: float, tol: float, penalty_per_unit: float) -> Callable:
    """Terminal cost: ``penalty_per_unit`` times the distance of x outside [target +- tol]."""
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol = {tol!r}: must be finite and >= 0")
    if not (np.isfinite(penalty_per_unit) and penalty_per_unit >= 0):
        raise ValueError(f"penalty_per_unit = {penalty_per_unit!r}: must be finite and >= 0")

    def terminal(x):
        return penalty_per_unit * np.maximum(np.abs(np.asarray(x) - target) - tol, 0.0)

    return terminal


def _nodes_fn(state_nodes) -> Callable[[int], np.ndarray]:
    if callable(state_nodes):
        return state_nodes
    nodes = check_nodes(state_nodes)
    return lambda k: nodes


def dense_stage(stage: StageFn, k: int, x: np.ndarray):
    """(cost, x_next) of ``stage`` at states ``x`` (S, 1), broadcast to (S, U), float64,
    cost BIG where infeasible."""
    cost, x_next, feasible = stage(k, x)
    shape = np.broadcast_shapes(np.shape(cost), np.shape(x_next), np.shape(feasible), x.shape)
    cost = np.broadcast_to(np.asarray(cost, dtype=float), shape)
    x_next = np.broadcast_to(np.asarray(x_next, dtype=float), shape)
    feasible = np.broadcast_to(np.asarray(feasible, dtype=bool), shape)
    return np.where(feasible, cost, BIG), x_next


def reference_step(nodes: np.ndarray, stage: StageFn, k: int, following: CostToGo,
                   terminal_cost: Callable | None = None) -> np.ndarray:
    """Reference: cost-to-go at the ``nodes`` of step k from the next step's ``following``
    (dense stage on every node, float64); at the last step pass ``terminal_cost``, which is
    then evaluated at the next state."""
    cost, x_next = dense_stage(stage, k, nodes[:, None])
    on_grid = (x_next >= following.nodes[0]) & (x_next <= following.nodes[-1])
    to_go = following.at(x_next) if terminal_cost is None else terminal_cost(x_next)
    total = np.where(on_grid, cost + to_go, BIG)
    return np.minimum(total.min(axis=-1), BIG)


def backward(n_steps: int, state_nodes, stage: StageFn, terminal_cost: Callable, *,
             progress: bool = False, desc: str = "DP backward") -> list[CostToGo]:
    """Reference recursion: the cost-to-go of every step 0 .. n_steps.

    ``state_nodes`` is one node array for every step, or a callable k -> nodes of step k
    (0 .. n_steps). The stage is evaluated densely on every node, in float64.
    """
    from tqdm.auto import tqdm

    nodes_at = _nodes_fn(state_nodes)
    last = nodes_at(n_steps)
    values: list[CostToGo] = [CostToGo(last, np.zeros(0))] * (n_steps + 1)
    values[n_steps] = CostToGo(last, np.minimum(terminal_cost(last), BIG))
    for k in tqdm(range(n_steps - 1, -1, -1), desc=desc, unit="step", disable=not progress,
                  leave=False):
        values[k] = CostToGo(nodes_at(k), reference_step(
            nodes_at(k), stage, k, values[k + 1],
            terminal_cost if k == n_steps - 1 else None))
    return values


def forward(candidates: CandidatesFn, cost_to_go: list[CostToGo], terminal_cost: Callable,
            x_initial: float) -> tuple[np.ndarray, np.ndarray]:
    """Policy from the cost-to-go at the actual (off-grid) state, in float64.

    ``candidates(k, x)`` gives the stage cost (BIG where infeasible) and the next state of
    every candidate at one state. Returns (choice[n_steps], x[n_steps + 1]): the index of
    the chosen candidate per step and the state trajectory.
    """
    n_steps = len(cost_to_go) - 1
    choice = np.zeros(n_steps, dtype=np.int64)
    x = np.empty(n_steps + 1)
    x[0] = x_initial
    for k in range(n_steps):
        cost, x_next = candidates(k, x[k])
        if k == n_steps - 1:
            to_go = terminal_cost(x_next)
        else:
            to_go = cost_to_go[k + 1].at(x_next)
        choice[k] = int(np.argmin(cost + to_go))
        x[k + 1] = x_next[choice[k]]
    return choice, x


@dataclass
class DPSolution:
    """Optimal choice per step, the state trajectory, the cost-to-go of every step and
    the value at the initial state."""

    choice: np.ndarray
    state: np.ndarray
    values: list
    value_at_initial: float

    @property
    def feasible(self) -> bool:
        return self.value_at_initial < FEASIBLE_BELOW


def solve(n_steps: int, state_nodes, stage: StageFn, terminal_cost: Callable, x_initial: float,
          *, progress: bool = False, desc: str = "DP backward") -> DPSolution:
    """Reference recursion (:func:`backward`), then the policy from ``x_initial``."""
    nodes = _nodes_fn(state_nodes)(0)
    if not nodes[0] <= x_initial <= nodes[-1]:
        raise ValueError(f"x_initial = {x_initial!r}: allowed range is [{nodes[0]}, {nodes[-1]}]")
    values = backward(n_steps, state_nodes, stage, terminal_cost, progress=progress, desc=desc)

    def candidates(k: int, x: float):
        cost, x_next = dense_stage(stage, k, np.array([[x]]))
        return cost[0], x_next[0]

    choice, state = forward(candidates, values, terminal_cost, x_initial)
    return DPSolution(choice, state, values, values[0].value_at(x_initial))
