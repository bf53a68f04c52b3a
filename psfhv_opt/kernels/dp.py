"""DP kernels on an array namespace ``xp`` (numpy or JAX): the terminal cost, states
located on an equally spaced grid, the cost-to-go between the nodes (linear; the
monotone cubic of the boundary method), row minima, and the Bellman minimum of a step.

The numpy recursion (:mod:`psfhv_opt.strategies.dp`) and the compiled scan
(:mod:`psfhv_opt.compiled.dp`) both call these; the tests tie the two.
"""

from __future__ import annotations

import numpy as np

from psfhv_opt.backend import NUMPY

__all__ = [
    "BIG",
    "FEASIBLE_BELOW",
    "EMPTY_CELL",
    "STATES",
    "state_to_soc",
    "soc_to_state",
    "soc_per_state",
    "window_penalty_g",
    "locate",
    "interpolate",
    "row_min",
    "step_values",
    "BOUND_SLACK",
    "may_reach",
    "pchip_slopes",
    "cubic_cells",
    "cubic_at",
    "cell_minima",
]

#: Cost that stands for +inf (infeasible), as DPM's MyInf.
BIG = 1e30
#: Values at or above this are infeasible.
FEASIBLE_BELOW = 1e29
#: (wlo, whi) of a cell with no feasible part: an empty weight interval.
EMPTY_CELL = (2.0, -1.0)


#: The DP's state (the spacing of its grids): "uniform", the SOC itself; "speed",
#: sqrt(SOC), the flywheel speed as a share of its maximum (equally spaced nodes are
#: equally spaced in flywheel speed, dense where the value function bends at SOC 0).
STATES = ("uniform", "speed")


def state_to_soc(x, state: str):
    """SOC [-] at the DP state ``x`` (numpy or traced; in its dtype)."""
    return x if state == "uniform" else x * x


def soc_to_state(soc, state: str, *, xp=NUMPY):
    """The DP state at SOC [-] (in its dtype); for "speed" -1 below SOC 0 (off every grid,
    which starts at SOC >= 0) and nan stays nan."""
    if state == "uniform":
        return soc
    return xp.where(soc >= 0, xp.sqrt(xp.fmax(soc, 0.0)), -1.0 + 0.0 * soc)


def soc_per_state(x, state: str):
    """d SOC / d state [-] at the state ``x``."""
    return 1.0 + 0.0 * x if state == "uniform" else 2.0 * x


def window_penalty_g(x, target: float, half_width: float, penalty_per_unit: float, *, xp=NUMPY):
    """Terminal cost [g]: ``penalty_per_unit`` [g per unit state] times the distance of the
    state ``x`` outside [target - half_width, target + half_width]."""
    return penalty_per_unit * xp.fmax(xp.abs(x - target) - half_width, 0.0)


def locate(nodes, x, dtype):
    """Lower node index and weight of the states ``x`` on the equally spaced ``nodes`` (a
    numpy array), and whether each lies on the grid: (inside, index, weight), in ``dtype``
    (plain arithmetic: numpy and traced arrays alike).

    Off-grid indices are left unclipped; the gathers clip them, and callers mask them with
    ``inside``. States that are not finite (an infeasible candidate's rates may be) are
    off the grid.
    """
    lo, n_nodes = nodes[0], nodes.size
    pos = (x - dtype(lo)) * dtype((n_nodes - 1) / (nodes[-1] - lo))
    inside = (pos >= 0) & (pos <= n_nodes - 1)
    # nan or far off-grid positions cast to arbitrary indices; they are masked by inside
    with np.errstate(invalid="ignore"):
        index = pos.astype(np.int32)
    return inside, index, pos - index


def interpolate(values, index, weight, dtype=None, *, xp=NUMPY):
    """Linear interpolation between node ``values`` from node index and weight (see
    :func:`locate`; the indices clipped into range): in the dtype of ``values``, or with
    the two nodes cast to ``dtype`` first (the policy's float64 evaluation)."""
    lower, upper = xp.take(values, index), xp.take(values, index + 1)
    if dtype is not None:
        lower, upper = lower.astype(dtype), upper.astype(dtype)
    return lower + weight * (upper - lower)


def row_min(cost, bounds=None, big=BIG, *, xp=NUMPY):
    """Least cost per node: over the last axis (dense rows, ``bounds`` None) or per row
    segment (numpy: ``bounds`` (S + 1,) are the row boundaries in the flat ``cost``);
    ``big`` for a node without candidates."""
    if bounds is None:
        return xp.min(cost, axis=-1)
    best = np.full(bounds.size - 1, big, dtype=cost.dtype)
    filled = bounds[1:] > bounds[:-1]
    if cost.size:
        best[filled] = np.minimum.reduceat(cost, bounds[:-1][filled])
    return best


def step_values(parts, to_go, dtype, *, xp=NUMPY):
    """The Bellman minimum of one step: the least stage cost + cost-to-go per node over
    every part, capped at BIG.

    Each part is (cost, index, weight, x_next, bounds): stage cost [g] (BIG where the
    candidate is infeasible or leaves the next grid), the next state located on the next
    grid (:func:`locate`), the next state itself, and the row boundaries of a sparse part
    (None for dense rows). ``to_go(index, weight, x_next)`` is the next step's cost-to-go
    at the located states (in ``dtype``).
    """
    big = dtype(BIG)
    best = None
    for cost, index, weight, x_next, bounds in parts:
        part_best = row_min(cost + to_go(index, weight, x_next), bounds, big, xp=xp)
        best = part_best if best is None else xp.minimum(best, part_best)
    return xp.minimum(best, big)


#: Relative slack [-] of :func:`may_reach`: a float32 total rounds by < 1e-7 relative.
BOUND_SLACK = 1e-6


def may_reach(lower, reached, *, xp=NUMPY):
    """Whether each candidate, whose stage cost + cost-to-go is at least ``lower`` [g]
    (..., U; >= 0, inf: infeasible), may still tie or beat ``reached`` [g] (...), a total
    some candidate of its node reaches already: lower (1 - s) - s <= reached, with s
    :data:`BOUND_SLACK` for rounding (one comparison per candidate). The others cannot be
    the node's best, so the Bellman minimum is the same without them."""
    threshold = (reached + BOUND_SLACK) / (1.0 - BOUND_SLACK)
    return lower <= threshold[..., None]


def _end_slope(near, far, *, xp=NUMPY):
    """PCHIP's shape-preserving three-point end slope on equal cells (secants ``near`` of
    the end cell and ``far`` of the one beyond)."""
    slope = 0.5 * (3.0 * near - far)
    slope = xp.where(slope * near <= 0, 0.0, slope)
    return xp.where((near * far < 0) & (xp.abs(slope) > 3.0 * xp.abs(near)), 3.0 * near, slope)


def pchip_slopes(values, whole, *, xp=NUMPY):
    """Node slopes [value per cell] of the monotone cubic (PCHIP) on the whole cells
    (``whole`` (S - 1,): both nodes feasible).

    Inside a run of whole cells: the harmonic mean of the two secants where they agree in
    sign, else 0 (Fritsch-Carlson). At the end of a run: the three-point one-sided slope,
    limited so that the cubic stays monotone; the secant where the run is one cell long.
    """
    zero = xp.zeros_like(values[:1])
    false = zero > 0
    secant = xp.where(whole, values[1:] - values[:-1], 0.0)
    left = xp.concatenate([zero, secant])  # the cell below node i
    right = xp.concatenate([secant, zero])  # the cell above node i
    has_left = xp.concatenate([false, whole])
    has_right = xp.concatenate([whole, false])
    with np.errstate(divide="ignore", invalid="ignore"):
        harmonic = 2.0 * left * right / (left + right)
    interior = xp.where(left * right > 0, harmonic, 0.0)
    # one-sided ends: the next secant beyond the end cell, if that cell is whole too
    right2 = xp.concatenate([secant[1:], zero, zero])
    has_right2 = xp.concatenate([whole[1:], false, false])
    left2 = xp.concatenate([zero, zero, secant[:-1]])
    has_left2 = xp.concatenate([false, false, whole[:-1]])
    start = xp.where(has_right2, _end_slope(right, right2, xp=xp), right)
    end = xp.where(has_left2, _end_slope(left, left2, xp=xp), left)
    return xp.where(
        has_left & has_right, interior, xp.where(has_right, start, xp.where(has_left, end, 0.0))
    )


def cubic_cells(values, *, xp=NUMPY):
    """The monotone cubic on the whole cells of node ``values`` (S,) (BIG where
    infeasible): per cell c (S cells: the last one is the top node alone) the
    coefficients of V(w) = a + w (b + w (c + w d)) in the weight w in [0, 1] and the
    feasible weight interval [wlo, whi]. A cell whose lower node alone is feasible holds
    that node, [0, 0], as the top cell does (so the values of a coarser grid padded with
    BIG give the same cells); a cell whose lower node is infeasible is empty
    (:data:`EMPTY_CELL`). Returns (a, b, c, d, wlo, whi), in the dtype of ``values``."""
    feasible = values < FEASIBLE_BELOW
    v0 = xp.where(feasible, values, 0.0)
    whole = feasible[:-1] & feasible[1:]
    slope = pchip_slopes(v0, whole, xp=xp)
    delta, s0, s1 = v0[1:] - v0[:-1], slope[:-1], slope[1:]
    zero = xp.zeros_like(v0[:1])
    a = xp.where(feasible, v0, BIG)
    b = xp.concatenate([xp.where(whole, s0, 0.0), zero])
    c = xp.concatenate([xp.where(whole, 3.0 * delta - 2.0 * s0 - s1, 0.0), zero])
    d = xp.concatenate([xp.where(whole, s0 + s1 - 2.0 * delta, 0.0), zero])
    whole_cell = xp.concatenate([whole, zero > 0])
    wlo = xp.where(feasible, 0.0, EMPTY_CELL[0])
    whi = xp.where(whole_cell, 1.0, xp.where(feasible, 0.0, EMPTY_CELL[1]))
    return a, b, c, d, wlo, whi


def cubic_at(coef, wlo, whi, index, weight, dtype=None, *, xp=NUMPY):
    """The cubic cost-to-go of :func:`cubic_cells` at located states (cell ``index``,
    ``weight``; indices clipped into range), BIG where the state lies outside its cell's
    feasible interval; in the coefficients' dtype, or with them cast to ``dtype``."""
    a, b, c, d = (xp.take(k, index) for k in coef)
    if dtype is not None:
        a, b, c, d = (k.astype(dtype) for k in (a, b, c, d))
    value = a + weight * (b + weight * (c + weight * d))
    ok = (weight >= xp.take(wlo, index)) & (weight <= xp.take(whi, index))
    return xp.where(ok, value, value.dtype.type(BIG))


def cell_minima(coef, wlo, whi, *, xp=NUMPY):
    """The least cost-to-go of each cell of :func:`cubic_cells` (or of the boundary
    method's linear edge cells) on its feasible weights [wlo, whi]: the smaller of its two
    ends, since the cubic is monotone on every cell (PCHIP's slopes) and an edge cell
    linear; BIG for an empty cell. In the coefficients' dtype."""
    a, b, c, d = coef
    ends = [xp.clip(w, 0.0, 1.0).astype(a.dtype) for w in (wlo, whi)]
    lo, hi = (a + w * (b + w * (c + w * d)) for w in ends)
    return xp.where(wlo <= whi, xp.minimum(lo, hi), a.dtype.type(BIG))
