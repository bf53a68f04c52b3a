"""The PS-FHV DP's stages: fuel [g] and next SOC [-] of every candidate of a step, on the
shared backward model (:mod:`psfhv_opt.powertrain`).

Candidates per step: engine on at each ratio node (the recursion keeps only the feasible
ones, :func:`powertrain.engine_on_rates_feasible`; with the flywheel at rest, SOC <=
``powertrain.SOC_REST``, they start it from rest), then engine off with regen 1 and with
regen 0, then engine on with the flywheel held at each held ratio of the step
(:func:`held_part`: from every SOC the flywheel brake can stop, to SOC 0 exactly). A stage
does not depend on the cost-to-go, so stages can be computed ahead of the recursion
(:mod:`psfhv_opt.strategies.dp.pipeline`).
"""

from __future__ import annotations

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.backend import NUMPY
from psfhv_opt.kernels import dp as kernels
from psfhv_opt.strategies.dp.core import BIG, backward_parts, locate
from psfhv_opt.strategies.dp.problem import DPProblem

__all__ = [
    "engine_off_part",
    "engine_on_part",
    "held_part",
    "candidates",
    "candidates_at",
    "candidates_dense",
    "dense_stage_fn",
    "stage",
    "off_blocks",
    "rest_key",
    "stage_shared",
    "recurse",
    "OFF_BLOCK_STEPS",
]

#: Steps whose coarse-grid engine-off part is evaluated in one call.
OFF_BLOCK_STEPS = 256


def _demand_at(problem: DPProblem, k):
    """(omega_c3, torque_c3, pwr_wheel, dt) of step(s) k as floats or (B, 1, 1) arrays."""
    d = problem.demand
    if np.ndim(k) == 0:
        return (
            float(d.omega_c3_rad_s[k]),
            float(d.torque_c3_nm[k]),
            float(d.pwr_wheel_w[k]),
            float(d.dt_s[k]),
        )
    col = lambda a: np.asarray(a)[k][:, None, None]  # noqa: E731
    return col(d.omega_c3_rad_s), col(d.torque_c3_nm), col(d.pwr_wheel_w), col(d.dt_s)


def _start(problem: DPProblem, k: int, soc, dtype):
    """The starts from rest of step k's engine-on candidates (R,) [rad/s] in ``dtype``, or
    None when no SOC of ``soc`` is at rest (float64: the forward pass's, at the float64
    ratio nodes)."""
    if not np.any(np.asarray(soc) <= pt.SOC_REST):
        return None
    if problem.start_speeds is not None and dtype == problem.dtype:
        return problem.start_speeds[k].astype(dtype)
    w3, t3, _, dt = _demand_at(problem, k)
    return problem.candidate_set(dtype).start_speeds(problem.params, w3, t3, dt).astype(dtype)


def engine_off_part(problem: DPProblem, k, soc, dtype):
    """Engine off with regen 1 and 0: feasible mask, fuel [g] and next SOC [-].

    ``k`` is a step or an array of steps (then the result has a leading step axis).
    """
    w3, t3, _, dt = _demand_at(problem, k)
    soc = np.asarray(soc, dtype=dtype)[..., None]
    off = problem.candidate_set(dtype).engine_off(problem.params, w3, t3, soc)
    shape = np.broadcast_shapes(np.shape(off.soc_rate_per_s), np.shape(off.feasible))
    fuel = np.zeros(shape, dtype=dtype)  # the engine is off
    feasible = np.broadcast_to(off.feasible, shape)
    return feasible, fuel, (soc + off.soc_rate_per_s * dt).astype(dtype, copy=False)


def engine_on_part(problem: DPProblem, k: int, soc, dtype):
    """Engine on at every ratio node: feasible mask, fuel [g] and next SOC [-] (a free
    flywheel at rest started from rest)."""
    w3, t3, _, dt = _demand_at(problem, k)
    soc = np.asarray(soc, dtype=dtype)[..., None]
    on = problem.candidate_set(dtype).engine_on(
        problem.params, w3, t3, soc, _start(problem, k, soc, dtype)
    )
    # a start from rest without a consistent speed is nan (and infeasible): its next SOC
    # is kept finite, so that the interpolation never reads nan
    rate = np.where(on.feasible, on.soc_rate_per_s, 0.0)
    return on.feasible, on.fuel_rate_g_s * dtype(dt), soc + rate * dtype(dt)


def _held_engine(problem: DPProblem, k: int, dtype):
    """The engine side of step k's held candidates (the same from every SOC: carrier 2 at
    rest): feasible (H,) and fuel [g] (H,), from :func:`held_tables`."""
    engine_ok, fuel = held_tables(problem, dtype)
    return engine_ok[k], fuel[k]


def held_tables(problem: DPProblem, dtype):
    """The engine side of every step's held candidates, evaluated once for all steps in
    ``dtype`` (kept on the problem): feasible (n_steps, H) and fuel [g] (n_steps, H). The
    demand enters in the working precision, as the scalars of one step would (elementwise:
    each step's values are those of one step at a time)."""
    cache = problem.held_cache
    key = np.dtype(dtype).name
    if key not in cache:
        d = problem.demand
        col = lambda a: np.asarray(a, dtype=np.float64).astype(dtype)[:, None]  # noqa: E731
        w3, t3, dt = col(d.omega_c3_rad_s), col(d.torque_c3_nm), col(d.dt_s)
        n_held = problem.held_ratios.astype(dtype)
        index, fuel_rate, _ = problem.candidate_set(dtype).held_feasible(
            problem.params, w3, t3, n_held, 0.0, dt
        )
        engine_ok = np.zeros(n_held.shape, dtype=bool)
        engine_ok.flat[index] = True
        fuel = np.zeros(n_held.shape, dtype=dtype)
        fuel.flat[index] = fuel_rate * dt[index // n_held.shape[1], 0]
        cache[key] = (engine_ok, fuel)
    return cache[key]


def held_part(problem: DPProblem, k: int, soc, dtype):
    """Engine on with the flywheel held, at the step's held ratios: feasible mask (where the
    engine can and the flywheel brake can stop the rotor from ``soc``), fuel [g] (the same
    from every SOC: carrier 2 at rest, so the engine side is evaluated once per step) and
    next SOC [-], exactly 0."""
    engine_ok, fuel = _held_engine(problem, k, dtype)
    soc = np.asarray(soc, dtype=dtype)[..., None]
    brake_ok = np.asarray(
        pt.flywheel_brake_ok(problem.params, soc, problem.demand.dt_s[k]), dtype=bool
    )
    shape = np.broadcast_shapes(soc.shape, fuel.shape)
    return (engine_ok & brake_ok, np.broadcast_to(fuel, shape), np.zeros(shape, dtype=dtype))


def held_best(problem: DPProblem, k: int, soc, dtype):
    """The held part as one candidate per node: every held candidate ends at SOC 0 with a
    fuel that does not depend on the SOC, so at every node the least-fuel held ratio of
    the step is the only one the recursion needs (the row minima of :func:`held_part` to
    the bit: the cost-to-go added is the same for all). Feasible mask (the engine can at
    some held ratio, the flywheel brake can stop the rotor from ``soc``), fuel [g], next
    SOC (0), each (S, 1)."""
    engine_ok, fuel = _held_engine(problem, k, dtype)
    least = np.min(np.where(engine_ok, fuel, dtype(BIG)), initial=dtype(BIG))
    soc = np.asarray(soc, dtype=dtype)[..., None]
    brake_ok = np.asarray(
        pt.flywheel_brake_ok(problem.params, soc, problem.demand.dt_s[k]), dtype=bool
    )
    return (
        brake_ok & bool(engine_ok.any()),
        np.full(soc.shape, least, dtype=dtype),
        np.zeros(soc.shape, dtype=dtype),
    )


def candidates(problem: DPProblem, k: int, x: float):
    """Fuel [g] and next state of every candidate at step k for one state (float64; the
    forward pass's hot path).

    Returns arrays of length R + 2 + H: engine on at each ratio node, then engine off with
    regen 1 and with regen 0, then held (the columns of :meth:`DPProblem.candidate_set`).
    Infeasible candidates have fuel ``BIG``. The values are those :func:`engine_on_part`,
    :func:`engine_off_part` and :func:`held_part` give in float64.
    """
    fuel, x_next = candidates_dense(problem, k, np.array([float(x)]))
    return fuel[0], x_next[0]


def candidates_at(problem: DPProblem, k: int, x) -> tuple[np.ndarray, np.ndarray]:
    """:func:`candidates` at several states ``x`` (P,) at once: fuel [g] (BIG where
    infeasible) and next state, float64, shape (P, R + 2 + H), every candidate of the set
    (held and started from rest included); the same values row by row."""
    return candidates_dense(problem, k, x, np.float64)


def candidates_dense(problem: DPProblem, k: int, x, dtype=np.float64):
    """Every candidate at the states ``x`` (S,) (:meth:`DPProblem.to_soc`): fuel [g] (BIG
    where infeasible) and next state, shape (S, R + 2 + H), in ``dtype`` (the reference
    recursion's stage)."""
    soc = problem.to_soc(np.asarray(x, dtype=np.float64))
    parts = (
        engine_on_part(problem, k, soc, dtype),
        engine_off_part(problem, k, soc, dtype),
        held_part(problem, k, soc, dtype),
    )
    shape = (np.size(soc), problem.n_candidates)
    feasible, fuel, soc_next = (
        np.concatenate(
            [np.broadcast_to(part[i], shape[:1] + np.shape(part[i])[-1:]) for part in parts],
            axis=-1,
        )
        for i in range(3)
    )
    return np.where(feasible, fuel, dtype(BIG)), problem.to_state(soc_next)


def dense_stage_fn(problem: DPProblem):
    """dense(k, soc) -> (fuel [g], next SOC [-]) of every candidate at the SOC values (P,),
    float64, shape (P, R + 2 + H): the stage the boundary cost-to-go evaluates inside a
    cell (:func:`candidates_at`, the whole candidate set)."""
    return lambda k, soc: candidates_at(problem, k, soc)


def _sparse_on_part(problem: DPProblem, k: int, soc, dtype, bound=None):
    """Feasible engine-on candidates of step k at the SOC values ``soc`` (S,): fuel [g],
    next SOC [-], flat index into the (S, R) grid and the row boundaries (S + 1,) of each
    SOC's candidates in the flat arrays. ``bound``: (the next step's cost-to-go, the least
    total [g] per node the other parts reach): then only the candidates that may beat it
    are evaluated (:func:`_bounded_candidates`), with the same row minima."""
    w3, t3, _, dt = _demand_at(problem, k)
    soc = np.asarray(soc, dtype=dtype)
    cset = problem.candidate_set(dtype)
    start = _start(problem, k, soc, dtype)
    rest = int(np.count_nonzero(soc <= pt.SOC_REST))
    if start is not None:
        start = np.broadcast_to(start, (rest, cset.n_on))
    candidates = None if bound is None else _bounded_candidates(problem, k, soc, start, *bound)
    index, fuel_rate, soc_rate = cset.engine_on_feasible(
        problem.params, w3, t3, soc[:, None], start, candidates=candidates
    )
    count = problem.evaluations
    count["engine_on_grid"] = count.get("engine_on_grid", 0) + soc.size * cset.n_on
    evaluated = soc.size * cset.n_on if candidates is None else candidates.size + rest * cset.n_on
    count["engine_on_evaluated"] = count.get("engine_on_evaluated", 0) + evaluated
    bounds = np.searchsorted(index, np.arange(soc.size + 1) * cset.n_on)
    soc_start = np.repeat(soc, np.diff(bounds))
    return fuel_rate * dtype(dt), soc_start + soc_rate * dtype(dt), index, bounds


def _bounded_candidates(problem: DPProblem, k: int, soc, start, following, reached_g):
    """The engine-on candidates of step k, rows of SOC ``soc`` (S,) above rest, that may
    still be a node's best (flat indices into the (S, R) grid), or None (every one) where
    no bound holds (:meth:`~psfhv_opt.powertrain.CandidateSet.engine_on_bound`).

    Each candidate's fuel lower bound plus its exact cost-to-go is a lower bound of its
    total; the exact total of each row's most promising candidate and ``reached_g``
    (S,) [g], the other parts' least totals, are totals the row reaches. A candidate
    whose lower bound exceeds them cannot be the row's minimum
    (:func:`psfhv_opt.kernels.dp.may_reach`), so leaving it out changes no value."""
    dtype = soc.dtype.type
    w3, t3, _, dt = _demand_at(problem, k)
    cset = problem.candidate_set(dtype)
    bound = cset.engine_on_bound(problem.params, w3, t3, soc[:, None])
    if bound is None:
        return None
    soc_rate, fuel_lower = bound
    x_next = problem.to_state(soc[:, None] + soc_rate * dtype(dt))
    inside, index, weight = locate(problem.nodes_at(k + 1), x_next, dtype)
    # the cell's least cost-to-go: a lower bound of the exact one, one gather
    lower = fuel_lower * dtype(dt) + np.where(inside, following.gather_lower(index), dtype(BIG))
    rest = int(np.count_nonzero(soc <= pt.SOC_REST))  # the leading rows (SOC ascending)
    lower[:rest] = np.inf  # rows at rest start from rest: evaluated whole
    n_on = cset.n_on
    best = np.argmin(lower, axis=1)
    hopeful = np.flatnonzero(np.isfinite(lower[np.arange(soc.size), best]))
    first, fuel_rate, _ = cset.engine_on_feasible(
        problem.params,
        w3,
        t3,
        soc[rest:, None],
        candidates=(hopeful - rest) * n_on + best[hopeful],
    )
    first = first + rest * n_on
    # the exact totals of the recursion at these candidates
    total = fuel_rate * dtype(dt) + following.gather(
        index.reshape(-1)[first], weight.reshape(-1)[first]
    )
    total = np.where(inside.reshape(-1)[first], total, dtype(BIG))
    reached = np.array(reached_g, dtype=dtype)
    rows = first // n_on
    reached[rows] = np.minimum(reached[rows], total)
    return np.flatnonzero(kernels.may_reach(lower, reached))


def stage(problem: DPProblem, k: int, off=None, nodes=None, following=None) -> list:
    """Stage parts of step k on its grid (or at the states ``nodes``): for engine on,
    engine off and held, fuel [g] (BIG where infeasible or off the next grid), next-grid
    node index and weight, next state, and for a sparse part the row boundaries of each
    node's candidates (else None) -- the parts :func:`core.step_values` takes.

    Moving steps keep only the feasible engine-on candidates (about half the grid).
    ``off`` is the engine-off part when computed beforehand (:func:`off_blocks`).
    ``following`` (step k + 1's cost-to-go, not the terminal one) lets a moving step that
    does not brake evaluate only the engine-on candidates that may be a node's best
    (with ``problem.prune_candidates``; the row minima are the same).
    """
    dtype = problem.dtype
    nodes = problem.to_soc(problem.nodes_at(k) if nodes is None else nodes)
    off = off if off is not None else engine_off_part(problem, k, nodes, dtype)
    held = held_best(problem, k, nodes, dtype)
    others = []
    for feasible, fuel, soc_next in (off, held):
        x_next = problem.to_state(soc_next)
        inside, index, weight = locate(problem.nodes_at(k + 1), x_next, dtype)
        others.append((np.where(feasible & inside, fuel, dtype(BIG)), index, weight, x_next, None))
    if problem.at_rest[k] and not problem.params.vehicle.standstill_charging:
        feasible, fuel, soc_next = engine_on_part(problem, k, nodes, dtype)
        # At rest tau = 0 (no standstill charging), so every engine-on ratio gives the same
        # next SOC (spin loss only): the least-fuel feasible ratio dominates the others.
        best = np.where(feasible, fuel, BIG).argmin(axis=-1)[..., None]
        feasible, fuel, soc_next = (
            np.take_along_axis(a, best, axis=-1) for a in (feasible, fuel, soc_next)
        )
        bounds = None
    else:
        bound = None
        if problem.prune_candidates and hasattr(following, "gather"):
            reached = kernels.step_values(
                others, lambda i, w, _x: following.gather(i, w), dtype, xp=NUMPY
            )
            bound = (following, reached)
        fuel, soc_next, _, bounds = _sparse_on_part(problem, k, nodes, dtype, bound)
        feasible = True
    x_next = problem.to_state(soc_next)
    inside, index, weight = locate(problem.nodes_at(k + 1), x_next, dtype)
    on = (np.where(feasible & inside, fuel, dtype(BIG)), index, weight, x_next, bounds)
    return [on, *others]


def off_blocks(problem: DPProblem, steps=None) -> list:
    """Engine-off part of every coarse step (of ``steps``, if given; None elsewhere) on
    the coarse grid, evaluated for blocks of steps at once."""
    n, dtype = problem.n_steps, problem.dtype
    nodes = problem.soc_nodes
    coarse = np.flatnonzero(~problem.fine_steps[:n])
    if steps is not None:
        coarse = np.intersect1d(coarse, np.asarray(sorted(steps), dtype=int))
    off = [None] * n
    for first in range(0, coarse.size, OFF_BLOCK_STEPS):
        ks = coarse[first : first + OFF_BLOCK_STEPS]
        feasible, fuel, soc_next = engine_off_part(problem, ks, nodes, dtype)
        for i, k in enumerate(ks):
            off[k] = (feasible[i], fuel[i], soc_next[i])
    return off


def rest_key(problem: DPProblem, k: int) -> tuple:
    """Steps at rest with equal keys have identical stages (same demand and grids)."""
    fine = problem.fine_steps
    return (
        float(problem.demand.dt_s[k]),
        bool(fine[k]),
        bool(fine[k + 1]),
        k == problem.n_steps - 1,
    )


def stage_shared(problem: DPProblem, k: int, off: list, shared: dict, following=None) -> list:
    """:func:`stage` of step k, evaluated once for all steps at rest with equal keys
    (``shared`` holds them); ``following`` as :func:`stage` takes it."""
    key = rest_key(problem, k) if problem.at_rest[k] else None
    parts = shared.get(key) if key is not None else None
    if parts is None:
        parts = stage(problem, k, off[k], following=following)
        if key is not None:
            shared[key] = parts
    return parts


def recurse(problem: DPProblem, stage_parts, *, progress: bool = False, desc: str = "DP backward"):
    """The fast backward recursion of ``problem`` (:func:`core.backward_parts`) on the stage
    parts ``stage_parts(k, following)`` of each step: the cost-to-go of every step on its
    grid, in the DP's state."""
    return backward_parts(
        problem.n_steps,
        problem.nodes_at,
        stage_parts,
        problem.terminal_cost_g,
        dense_stage_fn(problem),
        cost_to_go=problem.cost_to_go,
        boundary_points=problem.boundary_points,
        dtype=problem.dtype,
        progress=progress,
        desc=desc,
    )
