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
finite stand-in for +inf, as DPM's ``MyInf``). The cost-to-go of a step is one of the
representations of :mod:`psfhv_opt.strategies.dp.cost_to_go` (``cost_to_go=``):
``"boundary"`` (the feasible part of every cell with a monotone cubic on it) or
``"linear"`` (linear between the nodes, a cell next to an infeasible node infeasible).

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

from psfhv_opt.kernels import dp as kernels
from psfhv_opt.kernels.dp import row_min
from psfhv_opt.strategies.dp.cost_to_go import (
    BIG,
    FEASIBLE_BELOW,
    METHODS,
    BoundaryCostToGo,
    LinearCostToGo,
    SocValueFunction,
    soc_value_functions,
    TerminalCostToGo,
    boundary_cost_to_go,
    interpolate,
    locate,
)

__all__ = [
    "BIG",
    "FEASIBLE_BELOW",
    "METHODS",
    "CostToGo",
    "LinearCostToGo",
    "BoundaryCostToGo",
    "TerminalCostToGo",
    "SocValueFunction",
    "soc_value_functions",
    "DPSolution",
    "locate",
    "interpolate",
    "row_min",
    "step_values",
    "backward_parts",
    "reference_step",
    "make_cost_to_go",
    "check_method",
    "check_nodes",
    "dense_stage",
    "window_penalty",
    "backward",
    "forward",
    "solve",
    "DEFAULT_BOUNDARY_POINTS",
]

#: The linear representation (the name the DP's first version gave it).
CostToGo = LinearCostToGo
#: Points inside a cell at which the stage is evaluated to find an edge of the feasible set.
DEFAULT_BOUNDARY_POINTS = 8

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


def make_cost_to_go(
    method: str,
    nodes: np.ndarray,
    values: np.ndarray,
    following,
    dense: Callable,
    k: int,
    points: int,
    dtype,
):
    """The cost-to-go of step k in representation ``method`` from its node ``values``;
    ``following`` is step k + 1's and ``dense(k, x)`` the stage at states ``x`` (P,)
    (cost BIG where infeasible, next state; shape (P, U)), which the boundary method
    evaluates inside the cells at the edge of the feasible set."""
    if method == "linear":
        return LinearCostToGo(nodes, values)
    return boundary_cost_to_go(nodes, values, following, dense, k, points, dtype)


def check_method(method: str, points: int) -> None:
    if method not in METHODS:
        raise ValueError(f"cost_to_go = {method!r}: allowed values are {', '.join(METHODS)}")
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 1:
        raise ValueError(f"boundary_points = {points!r}: must be an integer >= 1")


def step_values(parts, cost_to_go: CostToGo | None, terminal_cost: Callable, dtype):
    """Fast path: cost-to-go at the nodes of one step from its stage ``parts``
    (:func:`psfhv_opt.kernels.dp.step_values`: each part is (cost, index, weight, x_next,
    bounds), the next state located on the next grid). ``cost_to_go`` is the next step's;
    at the last step it is None and ``terminal_cost`` is evaluated at the next state.
    """
    if cost_to_go is None:

        def to_go(_index, _weight, x_next):
            return terminal_cost(x_next).astype(dtype)
    else:

        def to_go(index, weight, _x_next):
            return cost_to_go.gather(index, weight)

    return kernels.step_values(parts, to_go, dtype)


def backward_parts(
    n_steps: int,
    nodes_at: Callable[[int], np.ndarray],
    stage_parts: Callable[[int, object], list],
    terminal_cost: Callable,
    dense: Callable,
    *,
    cost_to_go: str,
    boundary_points: int,
    dtype,
    progress: bool = False,
    desc: str = "DP backward",
) -> list:
    """Fast recursion: the cost-to-go of every step 0 .. n_steps (the last one the exact
    terminal cost) from the stage parts of each step, ``stage_parts(k, following)``
    (:func:`step_values`' parts; ``following`` is step k + 1's cost-to-go, for a stage
    that needs it). ``dense(k, x)`` is the stage the boundary method evaluates inside
    edge cells (:func:`make_cost_to_go`). Every fast backward pass (the serial one, the
    two-process pipeline, the compiled stages') is this loop with its own stage source.
    """
    from tqdm.auto import tqdm

    values: list = [None] * (n_steps + 1)
    values[n_steps] = TerminalCostToGo(nodes_at(n_steps), terminal_cost)
    bar = tqdm(total=n_steps, desc=desc, unit="step", disable=not progress, leave=False)
    try:
        for k in range(n_steps - 1, -1, -1):
            following = None if k == n_steps - 1 else values[k + 1]
            parts = stage_parts(k, values[k + 1])
            node_values = step_values(parts, following, terminal_cost, dtype)
            values[k] = make_cost_to_go(
                cost_to_go,
                nodes_at(k),
                node_values,
                values[k + 1],
                dense,
                k,
                boundary_points,
                dtype,
            )
            bar.update()
    finally:
        bar.close()
    return values


def window_penalty(target: float, tol: float, penalty_per_unit: float) -> Callable:
    """Terminal cost: ``penalty_per_unit`` times the distance of x outside [target +- tol]
    (:func:`psfhv_opt.kernels.dp.window_penalty_g`)."""
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol = {tol!r}: must be finite and >= 0")
    if not (np.isfinite(penalty_per_unit) and penalty_per_unit >= 0):
        raise ValueError(f"penalty_per_unit = {penalty_per_unit!r}: must be finite and >= 0")

    def terminal(x):
        return kernels.window_penalty_g(np.asarray(x), target, tol, penalty_per_unit)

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


def reference_step(nodes: np.ndarray, stage: StageFn, k: int, following) -> np.ndarray:
    """Reference: cost-to-go at the ``nodes`` of step k from the next step's cost-to-go
    ``following`` (dense stage on every node, float64)."""
    cost, x_next = dense_stage(stage, k, nodes[:, None])
    total = cost + following.at(x_next)
    return np.minimum(total.min(axis=-1), BIG)


def backward(
    n_steps: int,
    state_nodes,
    stage: StageFn,
    terminal_cost: Callable,
    *,
    cost_to_go: str = "boundary",
    boundary_points: int = DEFAULT_BOUNDARY_POINTS,
    progress: bool = False,
    desc: str = "DP backward",
) -> list:
    """Reference recursion: the cost-to-go of every step 0 .. n_steps (the last one the
    exact terminal cost).

    ``state_nodes`` is one node array for every step, or a callable k -> nodes of step k
    (0 .. n_steps). The stage is evaluated densely on every node, in float64.
    """
    from tqdm.auto import tqdm

    check_method(cost_to_go, boundary_points)
    nodes_at = _nodes_fn(state_nodes)
    values: list = [None] * (n_steps + 1)
    values[n_steps] = TerminalCostToGo(nodes_at(n_steps), terminal_cost)

    def dense(k: int, x: np.ndarray):
        return dense_stage(stage, k, np.asarray(x, dtype=float)[:, None])

    for k in tqdm(
        range(n_steps - 1, -1, -1), desc=desc, unit="step", disable=not progress, leave=False
    ):
        nodes = nodes_at(k)
        node_values = reference_step(nodes, stage, k, values[k + 1])
        values[k] = make_cost_to_go(
            cost_to_go, nodes, node_values, values[k + 1], dense, k, boundary_points, np.float64
        )
    return values


def _distance_to_feasible(following, x_next: np.ndarray) -> np.ndarray:
    """Distance [state] of each next state to the nearest feasible state of ``following``."""
    up = np.abs(following.next_feasible(x_next) - x_next)
    down = np.abs(x_next - following.prev_feasible(x_next))
    return np.minimum(up, down)


def forward(
    candidates: CandidatesFn, cost_to_go: list, x_initial: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Policy from the cost-to-go at the actual (off-grid) state, in float64.

    ``candidates(k, x)`` gives the stage cost (BIG where infeasible) and the next state of
    every candidate at one state. Returns (choice[n_steps], x[n_steps + 1], stranded):
    the index of the chosen candidate per step, the state trajectory, and the number of
    steps at which no candidate reached the next step's feasible set. There (a boundary
    cost-to-go only) the candidate closest to it is taken: the edges inside a cell come
    from a linear next-state map, so an exact next state may miss one by a hair.
    """
    n_steps = len(cost_to_go) - 1
    choice = np.zeros(n_steps, dtype=np.int64)
    x = np.empty(n_steps + 1)
    x[0] = x_initial
    stranded = 0
    for k in range(n_steps):
        cost, x_next = candidates(k, x[k])
        following = cost_to_go[k + 1]
        total = cost + following.at(x_next)
        best = int(np.argmin(total))
        if (
            total[best] >= FEASIBLE_BELOW
            and isinstance(following, BoundaryCostToGo)
            and np.any(cost < FEASIBLE_BELOW)
        ):
            stranded += 1
            distance = np.where(
                cost < FEASIBLE_BELOW, _distance_to_feasible(following, x_next), np.inf
            )
            best = int(np.argmin(distance))
        choice[k] = best
        x[k + 1] = x_next[best]
    return choice, x, stranded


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


def solve(
    n_steps: int,
    state_nodes,
    stage: StageFn,
    terminal_cost: Callable,
    x_initial: float,
    *,
    cost_to_go: str = "boundary",
    boundary_points: int = DEFAULT_BOUNDARY_POINTS,
    progress: bool = False,
    desc: str = "DP backward",
) -> DPSolution:
    """Reference recursion (:func:`backward`), then the policy from ``x_initial``."""
    nodes = _nodes_fn(state_nodes)(0)
    if not nodes[0] <= x_initial <= nodes[-1]:
        raise ValueError(f"x_initial = {x_initial!r}: allowed range is [{nodes[0]}, {nodes[-1]}]")
    values = backward(
        n_steps,
        state_nodes,
        stage,
        terminal_cost,
        cost_to_go=cost_to_go,
        boundary_points=boundary_points,
        progress=progress,
        desc=desc,
    )

    def candidates(k: int, x: float):
        cost, x_next = dense_stage(stage, k, np.array([[x]]))
        return cost[0], x_next[0]

    choice, state, _ = forward(candidates, values, x_initial)
    return DPSolution(choice, state, values, values[0].value_at(x_initial))
