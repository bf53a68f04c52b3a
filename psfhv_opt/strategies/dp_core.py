"""A generic deterministic DP over one state on a grid (DPM / DynaProg style).

The model is a stage callback

    stage(k, x) -> (cost, x_next, feasible)

for step k and an array of states ``x`` of shape (S, 1); the three outputs broadcast to
(S, U) over U candidate controls (a state-independent stage may return shape (1, U)).
``cost`` is the stage cost (e.g. fuel [g]), ``x_next`` the state after the step and
``feasible`` a bool mask. Infeasible candidates, and next states off the grid, cost
:data:`BIG` (a finite stand-in for +inf, as DPM's ``MyInf``, so that linear
interpolation never forms inf - inf). The cost-to-go is interpolated linearly in the
state between the nodes; the terminal cost is a callable evaluated exactly at the
continuous final state, so a final window may be narrower than the node spacing.

Used by the comparison vehicles (:mod:`psfhv_opt.vehicles`) with battery SOC as the
state; the PS-FHV DP's candidate function has the same shape (fuel, next SOC, BIG where
infeasible) and can be passed as a stage callback.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["BIG", "DPSolution", "window_penalty", "backward", "forward", "solve"]

#: Cost that stands for +inf (infeasible).
BIG = 1e30
_FEASIBLE_BELOW = 1e29

StageFn = Callable[[int, np.ndarray], tuple]


def window_penalty(target: float, tol: float, penalty_per_unit: float) -> Callable:
    """Terminal cost: ``penalty_per_unit`` times the distance of x outside [target +- tol]."""
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol = {tol!r}: must be finite and >= 0")
    if not (np.isfinite(penalty_per_unit) and penalty_per_unit >= 0):
        raise ValueError(f"penalty_per_unit = {penalty_per_unit!r}: must be finite and >= 0")

    def terminal(x):
        return penalty_per_unit * np.maximum(np.abs(np.asarray(x) - target) - tol, 0.0)

    return terminal


def _checked_nodes(nodes) -> np.ndarray:
    nodes = np.asarray(nodes, dtype=float)
    if nodes.ndim != 1 or nodes.size < 2 or np.any(np.diff(nodes) <= 0):
        raise ValueError("state_nodes must be a 1-D array of at least two increasing values")
    spacing = np.diff(nodes)
    if not np.allclose(spacing, spacing[0], rtol=1e-9, atol=0.0):
        raise ValueError("state_nodes must be equally spaced")
    return nodes


def _stage_full(stage: StageFn, k: int, x: np.ndarray):
    cost, x_next, feasible = stage(k, x)
    shape = np.broadcast_shapes(np.shape(cost), np.shape(x_next), np.shape(feasible))
    cost = np.broadcast_to(np.asarray(cost, dtype=float), shape)
    x_next = np.broadcast_to(np.asarray(x_next, dtype=float), shape)
    feasible = np.broadcast_to(np.asarray(feasible, dtype=bool), shape)
    return np.where(feasible, cost, BIG), x_next


def _cost_to_go(nodes: np.ndarray, values_next: np.ndarray, x_next: np.ndarray) -> np.ndarray:
    pos = (x_next - nodes[0]) * ((nodes.size - 1) / (nodes[-1] - nodes[0]))
    inside = (pos >= -1e-9) & (pos <= nodes.size - 1 + 1e-9)
    index = np.clip(np.floor(pos).astype(np.int64), 0, nodes.size - 2)
    weight = np.clip(pos - index, 0.0, 1.0)
    slopes = np.diff(values_next)
    interp = np.take(values_next, index) + weight * np.take(slopes, index)
    return np.where(inside, interp, BIG)


def backward(n_steps: int, state_nodes, stage: StageFn, terminal_cost: Callable, *,
             progress: bool = False, desc: str = "DP backward") -> np.ndarray:
    """Cost-to-go at the nodes, shape (n_steps + 1, S); entries >= 1e29 are infeasible."""
    from tqdm.auto import tqdm

    nodes = _checked_nodes(state_nodes)
    values = np.empty((n_steps + 1, nodes.size))
    values[n_steps] = np.minimum(terminal_cost(nodes), BIG)
    x = nodes[:, None]
    for k in tqdm(range(n_steps - 1, -1, -1), desc=desc, unit="step", disable=not progress,
                  leave=False):
        cost, x_next = _stage_full(stage, k, x)
        if k == n_steps - 1:
            total = cost + terminal_cost(x_next)
        else:
            total = cost + _cost_to_go(nodes, values[k + 1], x_next)
        values[k] = np.minimum(total.min(axis=-1), BIG)
    return values


def forward(state_nodes, stage: StageFn, terminal_cost: Callable, values: np.ndarray,
            x_initial: float) -> tuple[np.ndarray, np.ndarray]:
    """Policy from the cost-to-go at the actual (off-grid) state; (choice[n], x[n + 1])."""
    nodes = _checked_nodes(state_nodes)
    n_steps = values.shape[0] - 1
    choice = np.zeros(n_steps, dtype=np.int64)
    x = np.empty(n_steps + 1)
    x[0] = x_initial
    for k in range(n_steps):
        cost, x_next = _stage_full(stage, k, np.array([[x[k]]]))
        cost, x_next = cost[0], x_next[0]
        if k == n_steps - 1:
            to_go = terminal_cost(x_next)
        else:
            to_go = _cost_to_go(nodes, values[k + 1], x_next)
        choice[k] = int(np.argmin(cost + to_go))
        x[k + 1] = x_next[choice[k]]
    return choice, x


@dataclass
class DPSolution:
    """Optimal choice per step, the state trajectory and the value function at x0."""

    choice: np.ndarray
    state: np.ndarray
    values: np.ndarray
    value_at_initial: float

    @property
    def feasible(self) -> bool:
        return self.value_at_initial < _FEASIBLE_BELOW


def solve(n_steps: int, state_nodes, stage: StageFn, terminal_cost: Callable, x_initial: float,
          *, progress: bool = False, desc: str = "DP backward") -> DPSolution:
    """Backward recursion, then the forward policy from ``x_initial``."""
    nodes = _checked_nodes(state_nodes)
    if not nodes[0] <= x_initial <= nodes[-1]:
        raise ValueError(f"x_initial = {x_initial!r}: allowed range is [{nodes[0]}, {nodes[-1]}]")
    values = backward(n_steps, nodes, stage, terminal_cost, progress=progress, desc=desc)
    choice, state = forward(nodes, stage, terminal_cost, values, x_initial)
    value0 = float(np.interp(x_initial, nodes, values[0]))
    return DPSolution(choice, state, values, value0)
