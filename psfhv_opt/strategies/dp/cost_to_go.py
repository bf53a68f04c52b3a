"""The cost-to-go of one DP step: its values between the state nodes, and where it is
feasible.

Two representations share one interface (``nodes``, ``values``, ``feasible``, ``gather``,
``at``, ``value_at``, ``feasible_intervals``):

* :class:`LinearCostToGo` (method ``"linear"``): linear interpolation between the nodes; a
  node from which no feasible path starts holds BIG, so every cell next to it is
  infeasible. Near the edge of the feasible set this rounds the edge up to a node at every
  step, and the rounding accumulates backwards along the steps (docs/dp.md, "Where the
  coarse-grid bias came from");
* :class:`BoundaryCostToGo` (method ``"boundary"``, the default): each cell between two
  nodes holds the part of it from which a feasible path starts, as a weight interval
  [wlo, whi] in the cell (w = 0 at the lower node, 1 at the upper one), and a cubic in w
  on it. Cells with both nodes feasible are whole and interpolate with a monotone cubic
  (PCHIP, Fritsch-Carlson slopes: no overshoot). In a cell with one feasible node the edge
  of the feasible set is found from the stage at ``points`` points inside the cell and
  the linear next-state map of each candidate between them, with the value at the edge;
  the cost-to-go is linear from the edge to the feasible node. A narrow band from which
  the cycle can be followed between two infeasible nodes is kept the same way (from the
  stage at the two nodes) when the next feasible set has a part narrower than two cells.

:class:`TerminalCostToGo` is the exact terminal cost after the last step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from psfhv_opt.kernels.dp import (
    BIG,
    EMPTY_CELL,
    FEASIBLE_BELOW,
    cell_minima,
    cubic_at,
    cubic_cells,
    interpolate,
    locate,
    soc_to_state,
    state_to_soc,
)

__all__ = [
    "BIG",
    "FEASIBLE_BELOW",
    "METHODS",
    "LinearCostToGo",
    "BoundaryCostToGo",
    "TerminalCostToGo",
    "SocValueFunction",
    "soc_value_functions",
    "locate",
    "interpolate",
    "boundary_cost_to_go",
]

#: Cost-to-go representations (see the module docstring).
METHODS = ("boundary", "linear")
#: Weights [-] a state may lie outside a cell's feasible interval and still count as
#: inside: the edges come from a linear next-state map, the states from the exact one.
WEIGHT_TOL = 1e-6
_EMPTY = EMPTY_CELL  # (wlo, whi) of a cell with no feasible part


def _runs(lo: np.ndarray, hi: np.ndarray) -> list[tuple[float, float]]:
    """Merge per-cell closed intervals [lo, hi] (lo > hi: empty) into maximal runs."""
    out: list[list[float]] = []
    for a, b in zip(lo, hi):
        if a > b:
            continue
        if out and a <= out[-1][1] + 1e-12:
            out[-1][1] = max(out[-1][1], float(b))
        else:
            out.append([float(a), float(b)])
    return [(a, b) for a, b in out]


@dataclass(frozen=True)
class LinearCostToGo:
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

    def gather_lower(self, index: np.ndarray) -> np.ndarray:
        """A lower bound of :meth:`gather` in each cell ``index``: its smaller node value."""
        values = self.values
        return np.minimum(
            np.take(values, index, mode="clip"), np.take(values, index + 1, mode="clip")
        )

    def at(self, x) -> np.ndarray:
        """Cost-to-go at states ``x`` (float64), BIG off the grid."""
        inside, index, weight = locate(self.nodes, np.asarray(x, dtype=np.float64), np.float64)
        # only the two nodes each state needs, in float64
        return np.where(inside, interpolate(self.values, index, weight, np.float64), BIG)

    def value_at(self, x0: float) -> float:
        """Cost-to-go at one state (float; >= FEASIBLE_BELOW means infeasible)."""
        return float(np.interp(x0, self.nodes, self.values.astype(np.float64)))

    def feasible_intervals(self) -> list[tuple[float, float]]:
        """The states [-] from which a feasible path exists, as closed intervals (lo, hi):
        runs of feasible nodes (the interpolation between a feasible and an infeasible
        node is infeasible)."""
        f = self.feasible
        whole = f[:-1] & f[1:]
        lone = f & ~np.concatenate([[False], whole]) & ~np.concatenate([whole, [False]])
        lo = np.concatenate(
            [np.where(whole, self.nodes[:-1], np.inf), np.where(lone, self.nodes, np.inf)]
        )
        hi = np.concatenate(
            [np.where(whole, self.nodes[1:], -np.inf), np.where(lone, self.nodes, -np.inf)]
        )
        order = np.argsort(lo, kind="stable")
        return _runs(lo[order], hi[order])


@dataclass(frozen=True)
class TerminalCostToGo:
    """After the last step: the exact terminal cost on the grid's range [nodes[0],
    nodes[-1]] (every state there is feasible)."""

    nodes: np.ndarray
    terminal_cost: Callable

    @property
    def values(self) -> np.ndarray:
        return np.minimum(self.terminal_cost(self.nodes), BIG)

    @property
    def feasible(self) -> np.ndarray:
        return np.ones(self.nodes.size, dtype=bool)

    def at(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        on_grid = (x >= self.nodes[0]) & (x <= self.nodes[-1])
        return np.where(on_grid, self.terminal_cost(x), BIG)

    def clamped(self, x):
        """(cost-to-go at x clamped into the feasible set, x on the grid) (float64)."""
        x = np.asarray(x, dtype=np.float64)
        on_grid = (x >= self.nodes[0]) & (x <= self.nodes[-1])
        return self.terminal_cost(np.clip(x, self.nodes[0], self.nodes[-1])), on_grid

    def next_feasible(self, y):
        """Least feasible state >= y (inf if none)."""
        y = np.asarray(y, dtype=np.float64)
        return np.where(y <= self.nodes[-1], np.maximum(y, self.nodes[0]), np.inf)

    def prev_feasible(self, y):
        """Greatest feasible state <= y (-inf if none)."""
        y = np.asarray(y, dtype=np.float64)
        return np.where(y >= self.nodes[0], np.minimum(y, self.nodes[-1]), -np.inf)

    def value_at(self, x0: float) -> float:
        return float(self.at(np.array([x0]))[0])

    def feasible_intervals(self) -> list[tuple[float, float]]:
        return [(float(self.nodes[0]), float(self.nodes[-1]))]

    def narrowest(self) -> float:
        return float(self.nodes[-1] - self.nodes[0])


@dataclass(frozen=True)
class BoundaryCostToGo:
    """Cost-to-go of one step with the feasible part of each cell and a cubic on it.

    ``nodes`` (S,) float64; ``values`` (S,) at the nodes (BIG where infeasible); per cell c
    (S cells: the last one is the top node alone) the feasible weight interval
    [``wlo[c]``, ``whi[c]``] and the coefficients of V(w) = a + w (b + w (c + w d)), in the
    recursion's dtype.
    """

    nodes: np.ndarray
    values: np.ndarray
    wlo: np.ndarray
    whi: np.ndarray
    coef: tuple  # (a, b, c, d), each (S,)

    def __post_init__(self):
        # per-cell feasible interval in the state, and the nearest ones after / before
        h = (self.nodes[-1] - self.nodes[0]) / (self.nodes.size - 1)
        wlo, whi = self.wlo.astype(np.float64), self.whi.astype(np.float64)
        empty = wlo > whi
        lo = np.where(empty, np.inf, self.nodes + np.clip(wlo, 0.0, 1.0) * h)
        hi = np.where(
            empty, -np.inf, np.minimum(self.nodes + np.clip(whi, 0.0, 1.0) * h, self.nodes[-1])
        )
        first = np.minimum.accumulate(lo[::-1])[::-1]  # least lo of the cells >= c
        last = np.maximum.accumulate(hi)  # greatest hi of the cells <= c
        object.__setattr__(self, "_lo", lo)
        object.__setattr__(self, "_hi", hi)
        object.__setattr__(self, "_first_after", np.append(first[1:], np.inf))
        object.__setattr__(self, "_first", first)
        object.__setattr__(self, "_last", last)
        object.__setattr__(self, "_last_before", np.concatenate([[-np.inf], last[:-1]]))
        object.__setattr__(self, "_inv_h", 1.0 / h)
        object.__setattr__(self, "_cell_min", cell_minima(self.coef, self.wlo, self.whi))
        # a part ends where the next cell's feasible interval does not touch this one's
        has = lo <= hi
        if has.any():
            lo_h, hi_h = lo[has], hi[has]
            new = np.concatenate([[True], lo_h[1:] > hi_h[:-1] + 1e-12])
            starts = np.flatnonzero(new)
            width = np.maximum.reduceat(hi_h, starts) - lo_h[starts]
            # single feasible points (widened by WEIGHT_TOL) cannot start a band
            width = width[width > 4.0 * WEIGHT_TOL * h]
            narrowest = float(width.min()) if width.size else np.inf
        else:
            narrowest = np.inf
        object.__setattr__(self, "_narrowest", narrowest)

    @property
    def feasible(self) -> np.ndarray:
        return self.values < FEASIBLE_BELOW

    def gather(self, index: np.ndarray, weight: np.ndarray) -> np.ndarray:
        """Cost-to-go at located states (:func:`locate`) in the recursion's dtype, BIG where
        the state lies outside its cell's feasible part (callers mask off-grid states)."""
        return cubic_at(self.coef, self.wlo, self.whi, index, weight)

    def gather_lower(self, index: np.ndarray) -> np.ndarray:
        """A lower bound of :meth:`gather` in each cell ``index`` (clipped into range): the
        cell's least value (:func:`~psfhv_opt.kernels.dp.cell_minima`), in the values'
        dtype."""
        return np.take(self._cell_min, index, mode="clip")

    def at(self, x) -> np.ndarray:
        """Cost-to-go at states ``x`` (float64), BIG where infeasible or off the grid."""
        inside, index, weight = locate(self.nodes, np.asarray(x, dtype=np.float64), np.float64)
        return np.where(
            inside, cubic_at(self.coef, self.wlo, self.whi, index, weight, np.float64), BIG
        )

    def value_at(self, x0: float) -> float:
        return float(self.at(np.array([x0]))[0])

    def _cell(self, y: np.ndarray) -> np.ndarray:
        # nan positions (infeasible candidates' states) cast to any index; callers mask them
        with np.errstate(invalid="ignore"):
            cell = ((y - self.nodes[0]) * self._inv_h).astype(np.int64)
        return np.clip(cell, 0, self.nodes.size - 1)

    def clamped(self, x):
        """(cost-to-go at x clamped into its cell's feasible part, whether that part exists
        and x is on the grid) (float64)."""
        x = np.asarray(x, dtype=np.float64)
        c = self._cell(x)
        lo, hi = self._lo[c], self._hi[c]
        ok = (x >= self.nodes[0]) & (x <= self.nodes[-1]) & (lo <= hi)
        w = np.where(
            ok,
            (np.clip(x, np.where(ok, lo, 0.0), np.where(ok, hi, 0.0)) - self.nodes[c])
            * self._inv_h,
            0.0,
        )
        a, b, cc, d = (np.take(k, c).astype(np.float64) for k in self.coef)
        return a + w * (b + w * (cc + w * d)), ok

    def next_feasible(self, y):
        """Least feasible state >= y (inf if none)."""
        y = np.asarray(y, dtype=np.float64)
        c = self._cell(y)
        lo, hi = self._lo[c], self._hi[c]
        out = np.where(
            (y >= lo) & (y <= hi), y, np.where(y < lo, self._first[c], self._first_after[c])
        )
        return np.where(y > self.nodes[-1], np.inf, out)

    def prev_feasible(self, y):
        """Greatest feasible state <= y (-inf if none)."""
        y = np.asarray(y, dtype=np.float64)
        c = self._cell(y)
        lo, hi = self._lo[c], self._hi[c]
        out = np.where(
            (y >= lo) & (y <= hi), y, np.where(y > hi, self._last[c], self._last_before[c])
        )
        return np.where(y < self.nodes[0], -np.inf, out)

    def feasible_intervals(self) -> list[tuple[float, float]]:
        """The states [-] from which a feasible path exists, as closed intervals (lo, hi)."""
        return _runs(self._lo, self._hi)

    def narrowest(self) -> float:
        """Width [state] of the narrowest part of the feasible set that is more than a
        point (inf if none)."""
        return self._narrowest


def _cell_parts(cost: np.ndarray, x_next: np.ndarray, point_ok: np.ndarray, following, ends: str):
    """The feasible part of cells sampled at P points each (the first and the last are
    the cell's nodes): (w0, v0, w1, v1), float64, per cell: the part's ends as weights in
    the cell and the least cost [g] there (only at the ``ends`` asked for: "lo", "hi" or
    "both"; NaN elsewhere); w0 > w1 if the cell has no feasible part.

    ``cost`` (C, P, U) is the stage cost of every candidate at the points (BIG where the
    model rules it out), ``x_next`` its next state, ``point_ok`` (C, P) whether a point
    itself is feasible. Between two neighbouring points, a candidate feasible at both
    moves the state linearly; the part of that sub-cell from which it lands in the next
    feasible set follows from the set's nearest edges. The cell's part runs from the
    first such point to the last (the hull over sub-cells and candidates).
    """
    n_cells, n_points, _ = cost.shape
    m = n_points - 1  # sub-cells
    model_ok = cost < FEASIBLE_BELOW
    a_next, b_next = x_next[:, :-1], x_next[:, 1:]
    span = b_next - a_next
    low, high = np.minimum(a_next, b_next), np.maximum(a_next, b_next)
    first, last = following.next_feasible(low), following.prev_feasible(high)
    valid = model_ok[:, :-1] & model_ok[:, 1:] & (first <= high) & (last >= low)
    flat = np.abs(span) < 1e-15
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = np.where(flat, 0.0, (first - a_next) / span)
        t2 = np.where(flat, 1.0, (last - a_next) / span)
    t_lo = np.clip(np.minimum(t1, t2), 0.0, 1.0)
    t_hi = np.clip(np.maximum(t1, t2), 0.0, 1.0)
    ok_a, ok_b = point_ok[:, :-1], point_ok[:, 1:]
    sub_lo = np.where(ok_a, 0.0, np.where(valid, t_lo, np.inf).min(axis=-1))
    sub_lo = np.where(ok_b & np.isinf(sub_lo), 1.0, sub_lo)
    sub_hi = np.where(ok_b, 1.0, np.where(valid, t_hi, -np.inf).max(axis=-1))
    sub_hi = np.where(ok_a & np.isinf(sub_hi), 0.0, sub_hi)
    filled = sub_lo <= sub_hi
    any_filled = filled.any(axis=1)
    rows = np.arange(n_cells)
    j0 = np.argmax(filled, axis=1)
    j1 = m - 1 - np.argmax(filled[:, ::-1], axis=1)
    t0 = np.where(any_filled, sub_lo[rows, j0], 0.0)
    t1_ = np.where(any_filled, sub_hi[rows, j1], 0.0)

    def value(j, t):
        """Least cost [g] at weight t of sub-cell j: the exact cost at a feasible point,
        else the stage linear in the sub-cell with the exact next value."""
        y = a_next[rows, j] + t[:, None] * span[rows, j]
        fuel = cost[rows, j] + t[:, None] * (cost[rows, j + 1] - cost[rows, j])
        v_next, on = following.clamped(y)
        use = (
            valid[rows, j]
            & on
            & (t[:, None] >= t_lo[rows, j] - 1e-9)
            & (t[:, None] <= t_hi[rows, j] + 1e-9)
        )
        out = np.where(use, fuel + v_next, BIG).min(axis=-1)
        at_a, at_b = (t == 0.0) & ok_a[rows, j], (t == 1.0) & ok_b[rows, j]
        point = at_a | at_b
        if point.any():
            jp = np.where(at_a, j, j + 1)[point]
            r = rows[point]
            exact = (cost[r, jp] + following.at(x_next[r, jp])).min(axis=-1)
            out[point] = np.minimum(exact, out[point])
        return out

    unknown = np.full(n_cells, np.nan)
    v0 = value(j0, t0) if ends in ("lo", "both") else unknown
    v1 = value(j1, t1_) if ends in ("hi", "both") else unknown
    good = any_filled & ~(v0 >= FEASIBLE_BELOW) & ~(v1 >= FEASIBLE_BELOW)
    return (
        np.where(good, (j0 + t0) / m, _EMPTY[0]),
        v0,
        np.where(good, (j1 + t1_) / m, _EMPTY[1]),
        v1,
    )


def boundary_cost_to_go(
    nodes: np.ndarray, values: np.ndarray, following, dense: Callable, k: int, points: int, dtype
) -> BoundaryCostToGo:
    """The :class:`BoundaryCostToGo` of step k from its node ``values`` (BIG where
    infeasible) and the next step's cost-to-go ``following``.

    ``dense(k, x)`` gives the stage cost (BIG where infeasible) and next state of every
    candidate at the states ``x`` (P,), shape (P, U), float64. It is evaluated at the
    nodes and ``points`` points inside each cell where the feasibility of the two nodes
    differs (an edge), and, when the next feasible set has a part narrower than two cells
    (from which a narrow band can start between two infeasible nodes), at the nodes of
    every cell with two infeasible nodes (an island).
    """
    v = np.asarray(values, dtype=np.float64)
    feasible = v < FEASIBLE_BELOW
    v0 = np.where(feasible, v, 0.0)
    a, b, c, d, wlo, whi = cubic_cells(v)
    h = (nodes[-1] - nodes[0]) / (nodes.size - 1)
    edges = np.flatnonzero(feasible[:-1] != feasible[1:])
    islands = (
        np.flatnonzero(~feasible[:-1] & ~feasible[1:])
        if following.narrowest() < 2.0 * h
        else np.zeros(0, dtype=np.int64)
    )
    if edges.size + islands.size:
        m = points + 1
        x_edge = nodes[edges][:, None] + (np.arange(m + 1) / m)[None, :] * h
        x_edge[:, -1] = nodes[edges + 1]
        x_island = np.stack([nodes[islands], nodes[islands + 1]], axis=1)
        cost, x_next = dense(k, np.concatenate([x_edge.ravel(), x_island.ravel()]))
        n_cand = cost.shape[-1]
        split = x_edge.size
        cells, parts = [], []
        if edges.size:
            ce = cost[:split].reshape(edges.size, m + 1, n_cand)
            xe = x_next[:split].reshape(edges.size, m + 1, n_cand)
            ok = np.min(ce + following.at(xe), axis=-1) < FEASIBLE_BELOW
            ok[:, 0], ok[:, -1] = feasible[edges], feasible[edges + 1]  # the recursion's
            upper = feasible[edges + 1]  # the feasible node is the upper one: a lower edge
            for sel, ends in ((upper, "lo"), (~upper, "hi")):
                if sel.any():
                    lo, v_lo, hi, v_hi = _cell_parts(ce[sel], xe[sel], ok[sel], following, ends)
                    # the node end keeps the recursion's value (the cell meets its neighbour)
                    if ends == "lo":
                        v_hi = v0[edges[sel] + 1]
                    else:
                        v_lo = v0[edges[sel]]
                    cells.append(edges[sel])
                    parts.append((lo, v_lo, hi, v_hi))
        if islands.size:
            ci = cost[split:].reshape(islands.size, 2, n_cand)
            xi = x_next[split:].reshape(islands.size, 2, n_cand)
            parts.append(
                _cell_parts(ci, xi, np.zeros((islands.size, 2), dtype=bool), following, "both")
            )
            cells.append(islands)
        cells = np.concatenate(cells)
        lo, v_lo, hi, v_hi = (np.concatenate([part[i] for part in parts]) for i in range(4))
        # linear between the ends of the feasible part
        span = np.where(hi > lo, hi - lo, 1.0)
        slope_w = np.where(hi > lo, (v_hi - v_lo) / span, 0.0)
        keep = lo <= hi
        a[cells] = np.where(keep, v_lo - slope_w * lo, BIG)
        b[cells] = np.where(keep, slope_w, 0.0)
        wlo[cells] = np.where(keep, lo - WEIGHT_TOL, _EMPTY[0])
        whi[cells] = np.where(keep, hi + WEIGHT_TOL, _EMPTY[1])
    cast = lambda arr: np.asarray(arr, dtype=dtype)  # noqa: E731
    return BoundaryCostToGo(
        nodes, cast(np.minimum(v, BIG)), cast(wlo), cast(whi), (cast(a), cast(b), cast(c), cast(d))
    )


@dataclass(frozen=True)
class SocValueFunction:
    """A step's cost-to-go seen in SOC [-] where the DP's state is not the SOC
    (``state`` "speed": the state is sqrt(SOC)): ``nodes`` in SOC, ``values`` [g] at them,
    and ``at``, ``value_at``, ``feasible_intervals`` taking and giving SOC."""

    inner: object
    state: str

    @property
    def nodes(self) -> np.ndarray:
        return state_to_soc(self.inner.nodes, self.state)

    @property
    def values(self) -> np.ndarray:
        return self.inner.values

    @property
    def feasible(self) -> np.ndarray:
        return self.inner.feasible

    def at(self, soc) -> np.ndarray:
        return self.inner.at(soc_to_state(np.asarray(soc, dtype=np.float64), self.state))

    def value_at(self, soc0: float) -> float:
        return float(self.at(np.array([soc0]))[0])

    def feasible_intervals(self) -> list[tuple[float, float]]:
        return [
            (float(state_to_soc(lo, self.state)), float(state_to_soc(hi, self.state)))
            for lo, hi in self.inner.feasible_intervals()
        ]


def soc_value_functions(values: list, state: str) -> list:
    """The cost-to-go of every step seen in SOC (:class:`SocValueFunction`); the list
    itself where the state is the SOC ("uniform")."""
    if state == "uniform":
        return values
    return [SocValueFunction(value, state) for value in values]
