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
from psfhv_opt.strategies.dp.core import BIG, locate
from psfhv_opt.strategies.dp.problem import DPProblem

__all__ = ["engine_off_part", "engine_on_part", "held_part", "candidates", "candidates_at",
           "candidates_dense", "dense_stage_fn", "stage", "off_blocks", "rest_key",
           "stage_shared", "OFF_BLOCK_STEPS"]

#: Steps whose coarse-grid engine-off part is evaluated in one call.
OFF_BLOCK_STEPS = 256
_REGEN_BOTH = np.array([1.0, 0.0])


def _demand_at(problem: DPProblem, k):
    """(omega_c3, torque_c3, pwr_wheel, dt) of step(s) k as floats or (B, 1, 1) arrays."""
    d = problem.demand
    if np.ndim(k) == 0:
        return (float(d.omega_c3_rad_s[k]), float(d.torque_c3_nm[k]), float(d.pwr_wheel_w[k]),
                float(d.dt_s[k]))
    col = lambda a: np.asarray(a)[k][:, None, None]  # noqa: E731
    return col(d.omega_c3_rad_s), col(d.torque_c3_nm), col(d.pwr_wheel_w), col(d.dt_s)


def engine_off_part(problem: DPProblem, k, soc, dtype):
    """Engine off with regen 1 and 0: feasible mask, fuel [g] and next SOC [-].

    ``k`` is a step or an array of steps (then the result has a leading step axis).
    """
    w3, t3, _, dt = _demand_at(problem, k)
    soc = np.asarray(soc, dtype=dtype)[..., None]
    omega_c2 = pt.omega_c2_rad_s_from_soc(problem.params, soc)
    off = pt.engine_off_rates(problem.params, w3, t3, omega_c2, np.array([1.0, 0.0], dtype=dtype))
    shape = np.broadcast_shapes(np.shape(off["soc_rate_per_s"]), np.shape(off["feasible"]))
    fuel = np.zeros(shape, dtype=dtype)  # the engine is off
    feasible = np.broadcast_to(off["feasible"], shape)
    return feasible, fuel, (soc + off["soc_rate_per_s"] * dt).astype(dtype, copy=False)


def _omega_c2(problem: DPProblem, k: int, soc, n_ratio):
    """Flywheel-carrier speed [rad/s] of engine-on candidates at SOC ``soc`` (..., 1): from
    the SOC, and where the flywheel is at rest the mean speed of a start from rest per
    ratio (..., R)."""
    omega_c2 = pt.omega_c2_rad_s_from_soc(problem.params, soc)
    rest = soc <= pt.SOC_REST
    if not np.any(rest):
        return omega_c2
    w3, t3, _, dt = _demand_at(problem, k)
    # in float64 whatever the working precision: the root test of the start needs it
    start = pt.omega_c2_from_rest_rad_s(problem.params, w3, t3,
                                        np.asarray(n_ratio, dtype=np.float64), dt)
    return np.where(rest, start.astype(soc.dtype), omega_c2)


def engine_on_part(problem: DPProblem, k: int, soc, dtype):
    """Engine on at every ratio node: feasible mask, fuel [g] and next SOC [-]."""
    w3, t3, _, dt = _demand_at(problem, k)
    soc = np.asarray(soc, dtype=dtype)[..., None]
    n_ratio = problem.ratio_nodes.astype(dtype)
    omega_c2 = _omega_c2(problem, k, soc, n_ratio)
    on = pt.engine_on_rates(problem.params, w3, t3, omega_c2, n_ratio)
    # a start from rest without a consistent speed is nan (and infeasible): its next SOC
    # is kept finite, so that the interpolation never reads nan
    rate = np.where(on["feasible"], on["soc_rate_per_s"], 0.0)
    return on["feasible"], on["fuel_rate_g_s"] * dtype(dt), soc + rate * dtype(dt)


def held_part(problem: DPProblem, k: int, soc, dtype):
    """Engine on with the flywheel held, at the step's held ratios: feasible mask (where the
    engine can and the flywheel brake can stop the rotor from ``soc``), fuel [g] (the same
    from every SOC: carrier 2 at rest) and next SOC [-], exactly 0."""
    w3, t3, _, dt = _demand_at(problem, k)
    n_held = problem.held_ratios[k].astype(dtype)
    index, fuel_rate, _ = pt.held_rates_feasible(problem.params, w3, t3, n_held, 0.0, dt)
    engine_ok = np.zeros(n_held.size, dtype=bool)
    engine_ok[index] = True
    fuel = np.zeros(n_held.size, dtype=dtype)
    fuel[index] = fuel_rate * dtype(dt)
    soc = np.asarray(soc, dtype=dtype)[..., None]
    brake_ok = np.asarray(pt.flywheel_brake_ok(problem.params, soc, dt), dtype=bool)
    shape = np.broadcast_shapes(soc.shape, n_held.shape)
    return (engine_ok & brake_ok, np.broadcast_to(fuel, shape),
            np.zeros(shape, dtype=dtype))


def candidates(problem: DPProblem, k: int, soc: float):
    """Fuel [g] and next SOC [-] of every candidate at step k for one SOC [-] (float64;
    the forward pass's hot path, with the demand and the flywheel speed computed once).

    Returns arrays of length R + 2 + H: engine on at each ratio node, then engine off with
    regen 1 and with regen 0, then held. Infeasible candidates have fuel ``BIG``. The values
    are those :func:`engine_on_part`, :func:`engine_off_part` and :func:`held_part` give in
    float64.
    """
    params, d = problem.params, problem.demand
    omega_c3, torque_c3, dt = float(d.omega_c3_rad_s[k]), float(d.torque_c3_nm[k]), float(d.dt_s[k])
    soc_now = np.array([float(soc)])
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc_now)
    omega_c2_on = _omega_c2(problem, k, soc_now, problem.ratio_nodes)
    on = pt.engine_on_rates(params, omega_c3, torque_c3, omega_c2_on, problem.ratio_nodes)
    off = pt.engine_off_rates(params, omega_c3, torque_c3, omega_c2, _REGEN_BOTH)
    held_ok, held_fuel, held_next = held_part(problem, k, soc_now, np.float64)
    r, h = problem.ratio_nodes.size, problem.held_ratios.shape[1]
    fuel, soc_next = np.empty(r + 2 + h), np.empty(r + 2 + h)
    # slice assignment broadcasts the engine-off parts (shape (1,) when not braking)
    fuel[:r] = np.where(on["feasible"], on["fuel_rate_g_s"] * dt, BIG)
    fuel[r:r + 2] = np.where(off["feasible"], 0.0, BIG)
    fuel[r + 2:] = np.where(held_ok[0], held_fuel[0], BIG)
    soc_next[:r] = soc_now + np.where(on["feasible"], on["soc_rate_per_s"], 0.0) * dt
    soc_next[r:r + 2] = soc_now + off["soc_rate_per_s"] * dt
    soc_next[r + 2:] = held_next[0]
    return fuel, soc_next


def candidates_at(problem: DPProblem, k: int, soc) -> tuple[np.ndarray, np.ndarray]:
    """:func:`candidates` at several SOC values ``soc`` (P,) at once: fuel [g] (BIG where
    infeasible) and next SOC [-], float64, shape (P, R + 2); the same values row by row."""
    params, d = problem.params, problem.demand
    omega_c3, torque_c3, dt = float(d.omega_c3_rad_s[k]), float(d.torque_c3_nm[k]), float(d.dt_s[k])
    soc_now = np.asarray(soc, dtype=np.float64)[:, None]
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc_now)
    on = pt.engine_on_rates(params, omega_c3, torque_c3, omega_c2, problem.ratio_nodes)
    off = pt.engine_off_rates(params, omega_c3, torque_c3, omega_c2, _REGEN_BOTH)
    r = problem.ratio_nodes.size
    fuel, soc_next = np.empty((soc_now.size, r + 2)), np.empty((soc_now.size, r + 2))
    fuel[:, :r] = np.where(on["feasible"], on["fuel_rate_g_s"] * dt, BIG)
    fuel[:, r:] = np.where(off["feasible"], 0.0, BIG)
    soc_next[:, :r] = soc_now + on["soc_rate_per_s"] * dt
    soc_next[:, r:] = soc_now + off["soc_rate_per_s"] * dt
    return fuel, soc_next


def candidates_dense(problem: DPProblem, k: int, soc, dtype=np.float64):
    """Every candidate at the SOC values ``soc`` (S,): fuel [g] (BIG where infeasible) and
    next SOC [-], shape (S, R + 2 + H), in ``dtype`` (the reference recursion's stage)."""
    parts = (engine_on_part(problem, k, soc, dtype), engine_off_part(problem, k, soc, dtype),
             held_part(problem, k, soc, dtype))
    shape = (np.size(soc), problem.n_candidates)
    feasible, fuel, soc_next = (np.concatenate(
        [np.broadcast_to(part[i], shape[:1] + np.shape(part[i])[-1:]) for part in parts],
        axis=-1) for i in range(3))
    return np.where(feasible, fuel, dtype(BIG)), soc_next


def dense_stage_fn(problem: DPProblem):
    """dense(k, soc) -> (fuel [g], next SOC [-]) of every candidate at the SOC values (P,),
    float64, shape (P, R + 2): the stage the boundary cost-to-go evaluates inside a cell."""
    return lambda k, soc: candidates_at(problem, k, soc)


def _sparse_on_part(problem: DPProblem, k: int, soc, dtype):
    """Feasible engine-on candidates of step k at the SOC values ``soc`` (S,): fuel [g],
    next SOC [-], flat index into the (S, R) grid and the row boundaries (S + 1,) of each
    SOC's candidates in the flat arrays."""
    w3, t3, _, dt = _demand_at(problem, k)
    soc = np.asarray(soc, dtype=dtype)
    omega_c2 = pt.omega_c2_rad_s_from_soc(problem.params, soc[:, None])
    n_ratio = problem.ratio_nodes.astype(dtype)
    index, fuel_rate, soc_rate = pt.engine_on_rates_feasible(problem.params, w3, t3, omega_c2,
                                                             n_ratio)
    rest = int(np.count_nonzero(soc <= pt.SOC_REST))  # the leading nodes (soc ascends)
    if rest:
        # a free flywheel at rest starts from rest: those rows at their own speeds
        start = _omega_c2(problem, k, soc[:rest, None], n_ratio)
        index_rest, fuel_rest, rate_rest = pt.engine_on_rates_feasible(
            problem.params, w3, t3, start, n_ratio)
        moving = index >= rest * n_ratio.size
        index = np.concatenate([index_rest, index[moving]])
        fuel_rate = np.concatenate([fuel_rest, fuel_rate[moving]])
        soc_rate = np.concatenate([rate_rest, soc_rate[moving]])
    bounds = np.searchsorted(index, np.arange(soc.size + 1) * n_ratio.size)
    soc_start = np.repeat(soc, np.diff(bounds))
    return fuel_rate * dtype(dt), soc_start + soc_rate * dtype(dt), index, bounds


def stage(problem: DPProblem, k: int, off=None, nodes=None) -> list:
    """Stage parts of step k on its grid (or on the SOC values ``nodes``): for engine on
    and engine off, fuel [g] (BIG where infeasible or off the next grid), next-grid node
    index and weight, next SOC, and for a sparse part the row boundaries of each SOC
    node's candidates (else None) -- the parts :func:`core.step_values` takes.

    Moving steps keep only the feasible engine-on candidates (about half the grid).
    ``off`` is the engine-off part when computed beforehand (:func:`off_blocks`).
    """
    dtype = problem.dtype
    nodes = problem.nodes_at(k) if nodes is None else nodes
    if problem.at_rest[k] and not problem.params.vehicle.standstill_charging:
        feasible, fuel, soc_next = engine_on_part(problem, k, nodes, dtype)
        # At rest tau = 0 (no standstill charging), so every engine-on ratio gives the same
        # next SOC (spin loss only): the least-fuel feasible ratio dominates the others.
        best = np.where(feasible, fuel, BIG).argmin(axis=-1)[..., None]
        on = tuple(np.take_along_axis(a, best, axis=-1) for a in (feasible, fuel, soc_next))
        on += (None,)
    else:
        fuel, soc_next, _, bounds = _sparse_on_part(problem, k, nodes, dtype)
        on = (True, fuel, soc_next, bounds)
    off = off if off is not None else engine_off_part(problem, k, nodes, dtype)
    held = held_part(problem, k, nodes, dtype)
    out = []
    for feasible, fuel, soc_next, bounds in (on, off + (None,), held + (None,)):
        inside, index, weight = locate(problem.nodes_at(k + 1), soc_next, dtype)
        out.append((np.where(feasible & inside, fuel, dtype(BIG)), index, weight, soc_next,
                    bounds))
    return out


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
        ks = coarse[first:first + OFF_BLOCK_STEPS]
        feasible, fuel, soc_next = engine_off_part(problem, ks, nodes, dtype)
        for i, k in enumerate(ks):
            off[k] = (feasible[i], fuel[i], soc_next[i])
    return off


def rest_key(problem: DPProblem, k: int) -> tuple:
    """Steps at rest with equal keys have identical stages (same demand and grids)."""
    fine = problem.fine_steps
    return (float(problem.demand.dt_s[k]), bool(fine[k]), bool(fine[k + 1]),
            k == problem.n_steps - 1)


def stage_shared(problem: DPProblem, k: int, off: list, shared: dict) -> list:
    """:func:`stage` of step k, evaluated once for all steps at rest with equal keys
    (``shared`` holds them)."""
    key = rest_key(problem, k) if problem.at_rest[k] else None
    parts = shared.get(key) if key is not None else None
    if parts is None:
        parts = stage(problem, k, off[k])
        if key is not None:
            shared[key] = parts
    return parts
