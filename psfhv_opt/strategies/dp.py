"""Deterministic dynamic programming over the flywheel SOC (the global-optimum reference).

Problem (same candidates and constraints as ECMS, on the shared backward model):

* state: flywheel SOC [-] on ``soc_grid`` equally spaced nodes in [``soc_min``, ``soc_max``];
* controls per step: engine on with the CVT ratio N on ``ratio_grid`` equally spaced values
  in [n_min, n_max]; engine off with regen_fraction 1; when braking also engine off with
  regen_fraction 0 (all braking on the friction brake);
* stage cost: fuel [g] over the step; infeasible candidates, and next states outside the
  SOC grid, cost ``BIG`` (a finite stand-in for +inf, as DPM's ``MyInf``, so that the
  linear interpolation never forms inf - inf);
* cost-to-go: linear interpolation in SOC between the nodes;
* terminal cost: ``soc_penalty_g`` [g per unit SOC] times the distance of the final SOC
  outside the window [soc_final - soc_final_tol, soc_final + soc_final_tol], evaluated
  exactly at the continuous final SOC (not interpolated), so the window may be narrower
  than the SOC spacing.

The CVT shift-rate limit is not a state: with the default dn_max = 2.0 1/s and 1 s steps
every ratio is reachable from every other, and :func:`solve` raises ValueError when
dn_max * dt is smaller than n_max - n_min on any step (docs/dp.md).

The forward pass starts at ``soc_initial`` and at each step takes the candidate that
minimises stage fuel + interpolated cost-to-go at the actual (off-grid) SOC, evaluated in
float64; the decisions are then replayed by :func:`psfhv_opt.simulation.simulate`, whose
fuel is the reported fuel. The value-function fuel, grids and timings go into the summary.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result
from psfhv_opt.simulation import simulate

__all__ = ["solve", "DPProblem", "build_problem", "backward", "forward", "BIG",
           "DEFAULT_SOC_GRID", "DEFAULT_RATIO_GRID"]

#: Default grids: inside the range where halving the spacing changes the UDDS and HWFET
#: fuel by < 0.3 % (studies/dp_grid_convergence.py, docs/dp.md).
DEFAULT_SOC_GRID = 2401
DEFAULT_RATIO_GRID = 101

#: Cost [g] that stands for +inf (infeasible), as DPM's MyInf.
BIG = 1e30
_FEASIBLE_BELOW = 1e29
_DTYPES = {"float32": np.float32, "float64": np.float64}
_WINDOW_AIM = 0.98  # share of the final-SOC window the terminal cost treats as free


@dataclass(frozen=True)
class DPProblem:
    """Grids, per-step demand and terminal window of one DP run (SI units, SOC in [-])."""

    params: PSFHV
    demand: pt.StepDemand
    soc_nodes: np.ndarray  # (S,) float64, the coarse grid
    ratio_nodes: np.ndarray  # (R,) float64
    endgame_nodes: np.ndarray  # the fine grid (steps at rest, the endgame and the end)
    endgame_steps: int
    fine_steps: np.ndarray  # (n_steps + 1,) bool: the state of step k lives on the fine grid
    at_rest: np.ndarray  # (n_steps,) bool: the car stands still (no wheel torque)
    soc_final: float
    soc_final_tol: float
    soc_penalty_g: float  # [g per unit SOC] outside the window
    dtype: type

    @property
    def n_steps(self) -> int:
        return self.demand.n_steps

    @property
    def n_candidates(self) -> int:
        return self.ratio_nodes.size + 2

    def nodes_at(self, k: int) -> np.ndarray:
        """The SOC grid [-] of step k (0 .. n_steps)."""
        return self.endgame_nodes if self.fine_steps[k] else self.soc_nodes

    def terminal_cost_g(self, soc):
        """Terminal cost [g]: linear penalty outside the final-SOC window."""
        # The optimum hugs the window edge; aiming _WINDOW_AIM inside it keeps round-off
        # differences between the recursion and the replay from landing just outside.
        half_width = self.soc_final_tol * _WINDOW_AIM
        excess = np.maximum(np.abs(np.asarray(soc) - self.soc_final) - half_width, 0.0)
        return self.soc_penalty_g * excess


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} = {value!r}: must be an integer >= {minimum}")
    return int(value)


def _check_range(name: str, value, lo: float, hi: float) -> float:
    if not isinstance(value, (int, float, np.floating)) or not lo <= float(value) <= hi:
        raise ValueError(f"{name} = {value!r}: allowed range is [{lo}, {hi}]")
    return float(value)


def build_problem(params: PSFHV, cycle: DriveCycle, soc_initial: float, *,
                  soc_grid: int = DEFAULT_SOC_GRID, ratio_grid: int = DEFAULT_RATIO_GRID,
                  soc_min: float = 0.0, soc_max: float = 1.0,
                  soc_final: float | None = None, soc_final_tol: float = 1e-3,
                  soc_penalty_g: float = 1e4, endgame_steps: int = 10,
                  fine_at_rest: bool = True, dtype: str = "float32") -> DPProblem:
    """Validate the options and set up the grids (see :func:`solve` for their meaning)."""
    soc_grid = _check_int("soc_grid", soc_grid, 2)
    ratio_grid = _check_int("ratio_grid", ratio_grid, 2)
    soc_min = _check_range("soc_min", soc_min, 0.0, 1.0)
    soc_max = _check_range("soc_max", soc_max, 0.0, 1.0)
    if soc_min >= soc_max:
        raise ValueError(f"soc_min = {soc_min} must be below soc_max = {soc_max}")
    soc_initial = _check_range("soc_initial", soc_initial, soc_min, soc_max)
    soc_final = soc_initial if soc_final is None else _check_range("soc_final", soc_final,
                                                                   soc_min, soc_max)
    soc_final_tol = _check_range("soc_final_tol", soc_final_tol, 0.0, 1.0)
    soc_penalty_g = _check_range("soc_penalty_g", soc_penalty_g, 0.0, 1e12)
    endgame_steps = _check_int("endgame_steps", endgame_steps, 0)
    if dtype not in _DTYPES:
        raise ValueError(f"dtype = {dtype!r}: allowed values are {', '.join(_DTYPES)}")
    design = params.design
    demand = pt.cycle_demand(params, cycle)
    dn_reach = design.dn_max_per_s * float(np.min(demand.dt_s))
    if dn_reach < design.n_max - design.n_min:
        raise ValueError(
            f"design.dn_max_per_s = {design.dn_max_per_s} with a {np.min(demand.dt_s):g} s step "
            f"reaches only dN = {dn_reach:g} < n_max - n_min = {design.n_max - design.n_min:g}; "
            "this DP treats N as a free control and needs dn_max_per_s * dt >= n_max - n_min")
    soc_nodes = np.linspace(soc_min, soc_max, soc_grid)
    # Endgame grid: at most half the window per spacing, so the window holds >= 4 nodes.
    fine = max(soc_grid, int(np.ceil((soc_max - soc_min) / max(soc_final_tol / 2, 1e-6))) + 1)
    endgame_nodes = np.linspace(soc_min, soc_max, fine)
    endgame_steps = min(endgame_steps, demand.n_steps)
    at_rest = (demand.omega_c3_rad_s == 0) & (demand.torque_c3_nm == 0)
    fine_steps = np.zeros(demand.n_steps + 1, dtype=bool)
    fine_steps[demand.n_steps - endgame_steps:] = endgame_steps > 0
    if fine_at_rest:
        fine_steps[:-1] |= at_rest
    return DPProblem(params=params, demand=demand, soc_nodes=soc_nodes,
                     endgame_nodes=endgame_nodes, endgame_steps=endgame_steps,
                     fine_steps=fine_steps, at_rest=at_rest,
                     ratio_nodes=np.linspace(design.n_min, design.n_max, ratio_grid),
                     soc_final=soc_final, soc_final_tol=soc_final_tol,
                     soc_penalty_g=soc_penalty_g, dtype=_DTYPES[dtype])


def _demand_at(problem: DPProblem, k):
    """(omega_c3, torque_c3, pwr_wheel, dt) of step(s) k as floats or (B, 1, 1) arrays."""
    d = problem.demand
    if np.ndim(k) == 0:
        return (float(d.omega_c3_rad_s[k]), float(d.torque_c3_nm[k]), float(d.pwr_wheel_w[k]),
                float(d.dt_s[k]))
    col = lambda a: np.asarray(a)[k][:, None, None]  # noqa: E731
    return col(d.omega_c3_rad_s), col(d.torque_c3_nm), col(d.pwr_wheel_w), col(d.dt_s)


def _engine_off_part(problem: DPProblem, k, soc, dtype):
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


def _engine_on_part(problem: DPProblem, k: int, soc, dtype):
    """Engine on at every ratio node: feasible mask, fuel [g] and next SOC [-]."""
    w3, t3, _, dt = _demand_at(problem, k)
    soc = np.asarray(soc, dtype=dtype)[..., None]
    omega_c2 = pt.omega_c2_rad_s_from_soc(problem.params, soc)
    on = pt.engine_on_rates(problem.params, w3, t3, omega_c2, problem.ratio_nodes.astype(dtype))
    return on["feasible"], on["fuel_rate_g_s"] * dtype(dt), soc + on["soc_rate_per_s"] * dtype(dt)


_REGEN_BOTH = np.array([1.0, 0.0])


def _candidates(problem: DPProblem, k: int, soc: float):
    """Fuel [g] and next SOC [-] of every candidate at step k for one SOC [-] (float64;
    the forward pass's hot path, with the demand and the flywheel speed computed once).

    Returns arrays of length R + 2: engine on at each ratio node, then engine off with
    regen 1 and with regen 0. Infeasible candidates have fuel ``BIG``. The values are
    those :func:`_engine_on_part` and :func:`_engine_off_part` give in float64.
    """
    params, d = problem.params, problem.demand
    omega_c3, torque_c3, dt = float(d.omega_c3_rad_s[k]), float(d.torque_c3_nm[k]), float(d.dt_s[k])
    soc_now = np.array([float(soc)])
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc_now)
    on = pt.engine_on_rates(params, omega_c3, torque_c3, omega_c2, problem.ratio_nodes)
    off = pt.engine_off_rates(params, omega_c3, torque_c3, omega_c2, _REGEN_BOTH)
    r = problem.ratio_nodes.size
    fuel, soc_next = np.empty(r + 2), np.empty(r + 2)
    # slice assignment broadcasts the engine-off parts (shape (1,) when not braking)
    fuel[:r] = np.where(on["feasible"], on["fuel_rate_g_s"] * dt, BIG)
    fuel[r:] = np.where(off["feasible"], 0.0, BIG)
    soc_next[:r] = soc_now + on["soc_rate_per_s"] * dt
    soc_next[r:] = soc_now + off["soc_rate_per_s"] * dt
    return fuel, soc_next


def _locate(nodes: np.ndarray, soc, dtype):
    """Lower node index and weight of ``soc`` on equally spaced ``nodes``, and in-grid mask.

    Off-grid indices are left unclipped; :func:`_interp` clips them, and callers mask them.
    """
    lo, n_nodes = nodes[0], nodes.size
    pos = (soc - dtype(lo)) * dtype((n_nodes - 1) / (nodes[-1] - lo))
    inside = (pos >= 0) & (pos <= n_nodes - 1)
    index = pos.astype(np.int32)
    return inside, index, pos - index


def _interp(values: np.ndarray, index: np.ndarray, weight: np.ndarray):
    """Linear interpolation on the SOC nodes from node index and weight (see _locate)."""
    return (np.take(values, index, mode="clip")
            + weight * np.take(np.diff(values), index, mode="clip"))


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
    bounds = np.searchsorted(index, np.arange(soc.size + 1) * n_ratio.size)
    soc_start = np.repeat(soc, np.diff(bounds))
    return fuel_rate * dtype(dt), soc_start + soc_rate * dtype(dt), index, bounds


def _stage(problem: DPProblem, k: int, off=None, nodes=None):
    """Stage data of step k on its grid (or on the SOC values ``nodes``), per part (engine
    on, engine off): fuel [g] (BIG where infeasible or off the next grid), next-grid node
    index and weight, next SOC, and for a sparse part the row boundaries of each SOC
    node's candidates (else None).

    Moving steps keep only the feasible engine-on candidates (about half the grid).
    """
    dtype = problem.dtype
    nodes = problem.nodes_at(k) if nodes is None else nodes
    if problem.at_rest[k]:
        feasible, fuel, soc_next = _engine_on_part(problem, k, nodes, dtype)
        # At rest tau = 0, so every engine-on ratio gives the same next SOC (spin loss only):
        # the least-fuel feasible ratio dominates the others exactly.
        best = np.where(feasible, fuel, BIG).argmin(axis=-1)[..., None]
        on = tuple(np.take_along_axis(a, best, axis=-1) for a in (feasible, fuel, soc_next))
        on += (None,)
    else:
        fuel, soc_next, _, bounds = _sparse_on_part(problem, k, nodes, dtype)
        on = (True, fuel, soc_next, bounds)
    off = off if off is not None else _engine_off_part(problem, k, nodes, dtype)
    out = []
    for feasible, fuel, soc_next, bounds in (on, off + (None,)):
        inside, index, weight = _locate(problem.nodes_at(k + 1), soc_next, dtype)
        out.append((np.where(feasible & inside, fuel, dtype(BIG)), index, weight, soc_next,
                    bounds))
    return out


def _row_min(cost: np.ndarray, bounds, big):
    """Least cost per SOC node: over the last axis (dense) or per row segment (sparse);
    ``big`` for a node without candidates (the recursion's BIG in its dtype)."""
    if bounds is None:
        return cost.min(axis=-1)
    best = np.full(bounds.size - 1, big, dtype=cost.dtype)
    filled = bounds[1:] > bounds[:-1]
    if cost.size:
        best[filled] = np.minimum.reduceat(cost, bounds[:-1][filled])
    return best


_OFF_BLOCK_STEPS = 256
_PIPE_AHEAD_STEPS = 32  # stages the second process may compute ahead of the recursion


def _step_values(problem: DPProblem, k: int, stage, values_next: np.ndarray) -> np.ndarray:
    """Cost-to-go [g] of step k at the nodes of ``stage`` from the next step's values."""
    dtype = problem.dtype
    best = None
    for fuel, index, weight, soc_next, bounds in stage:
        if k == problem.n_steps - 1:
            cost = fuel + problem.terminal_cost_g(soc_next).astype(dtype)
        else:
            cost = fuel + _interp(values_next, index, weight)
        part_best = _row_min(cost, bounds, dtype(BIG))
        best = part_best if best is None else np.minimum(best, part_best)
    return np.minimum(best, dtype(BIG))


def _off_blocks(problem: DPProblem, steps=None) -> list:
    """Engine-off part of every coarse step (of ``steps``, if given; None elsewhere) on
    the coarse grid, evaluated for blocks of steps at once."""
    n, dtype = problem.n_steps, problem.dtype
    nodes = problem.soc_nodes
    coarse = np.flatnonzero(~problem.fine_steps[:n])
    if steps is not None:
        coarse = np.intersect1d(coarse, np.asarray(sorted(steps), dtype=int))
    off = [None] * n
    for first in range(0, coarse.size, _OFF_BLOCK_STEPS):
        ks = coarse[first:first + _OFF_BLOCK_STEPS]
        feasible, fuel, soc_next = _engine_off_part(problem, ks, nodes, dtype)
        for i, k in enumerate(ks):
            off[k] = (feasible[i], fuel[i], soc_next[i])
    return off


def _rest_key(problem: DPProblem, k: int) -> tuple:
    """Steps at rest with equal keys have identical stages (same demand and grids)."""
    fine = problem.fine_steps
    return (float(problem.demand.dt_s[k]), bool(fine[k]), bool(fine[k + 1]),
            k == problem.n_steps - 1)


def _stage_shared(problem: DPProblem, k: int, off: list, shared: dict):
    """:func:`_stage` of step k, evaluated once for all steps at rest with equal keys
    (``shared`` holds them)."""
    key = _rest_key(problem, k) if problem.at_rest[k] else None
    stage = shared.get(key) if key is not None else None
    if stage is None:
        stage = _stage(problem, k, off[k])
        if key is not None:
            shared[key] = stage
    return stage


def _second_process_available(workers: int) -> bool:
    """Whether the two-process backward pass can fork its second process here (Linux)."""
    import multiprocessing as mp

    return (workers > 1 and sys.platform.startswith("linux")
            and "fork" in mp.get_all_start_methods() and not mp.current_process().daemon)


def _backward_pipelined(problem: DPProblem, progress: bool) -> list[np.ndarray]:
    """Backward recursion with a forked second process (Linux) that computes the stages of
    three in five moving steps ahead of the recursion and sends them through a pipe; this
    process computes the others and runs the recursion. Stages do not depend on the
    cost-to-go, and every stage is the serial computation, so the values are the serial
    ones to the bit. An error in the second process stops the run with its traceback.
    """
    import multiprocessing as mp
    import queue
    import threading
    import traceback

    from tqdm.auto import tqdm

    n, dtype = problem.n_steps, problem.dtype
    moving = [k for k in range(n - 1, -1, -1) if not problem.at_rest[k]]
    # This process also runs the recursion and unpickles the stages it receives, so the
    # other one takes three of every five moving steps (measured balance on UDDS).
    theirs = {k for i, k in enumerate(moving) if i % 5 in (0, 2, 4)}
    ctx = mp.get_context("fork")
    receiver, sender = ctx.Pipe(duplex=False)

    def produce() -> None:
        ahead: queue.Queue = queue.Queue(maxsize=_PIPE_AHEAD_STEPS)

        def pump() -> None:  # sends while the main thread computes (the write frees the GIL)
            while True:
                item = ahead.get()
                sender.send(item)
                if item[0] is None or item[0] == "error":
                    return

        thread = threading.Thread(target=pump, daemon=True)
        thread.start()
        try:
            off = _off_blocks(problem, theirs)
            for k in moving:
                if k in theirs:
                    stage = _stage(problem, k, off[k])
                    if k != n - 1:  # the recursion needs the next SOC only at the last step
                        stage = [part[:3] + (None, part[4]) for part in stage]
                    ahead.put((k, stage))
            ahead.put((None, None))
        except BaseException:
            ahead.put(("error", traceback.format_exc()))
        thread.join()

    # Fork with no tqdm monitor thread alive: a forked child must not inherit held locks.
    monitor, tqdm.monitor_interval = tqdm.monitor_interval, 0
    try:
        process = ctx.Process(target=produce, daemon=True)
        process.start()
    finally:
        tqdm.monitor_interval = monitor
    sender.close()
    values: list[np.ndarray] = [np.empty(0, dtype=dtype)] * (n + 1)
    values[n] = problem.terminal_cost_g(problem.nodes_at(n)).astype(dtype)
    off = _off_blocks(problem, set(range(n)) - theirs)
    shared: dict[tuple, list] = {}
    bar = tqdm(total=n, desc="DP backward", unit="step", disable=not progress, leave=False)
    try:
        for k in range(n - 1, -1, -1):
            if k in theirs:
                try:
                    got, stage = receiver.recv()
                except EOFError:
                    raise RuntimeError("DP backward: the second process died") from None
                if got == "error":
                    raise RuntimeError(f"DP backward: the second process failed:\n{stage}")
                assert got == k, (got, k)
            else:
                stage = _stage_shared(problem, k, off, shared)
            values[k] = _step_values(problem, k, stage, values[k + 1])
            bar.update()
    finally:
        bar.close()
        receiver.close()
        process.join(timeout=10)
        if process.is_alive():
            process.terminate()
    return values


def backward(problem: DPProblem, *, workers: int | None = None,
             progress: bool = False) -> list[np.ndarray]:
    """Backward recursion; returns the cost-to-go [g] per step 0 .. n_steps on the grid of
    that step (:meth:`DPProblem.nodes_at`); ``BIG`` marks states with no feasible path.

    With ``workers`` > 1 on Linux a forked second process computes most stages ahead of
    the recursion (:func:`_backward_pipelined`; the stage code is bound by the
    interpreter lock, so threads do not help; more than 2 workers use 2). Otherwise one
    process runs the steps in turn. The
    engine-off part is evaluated for blocks of steps at once; steps at rest share one
    stage evaluation (their demand is identical). Both paths give the same values to
    the bit.
    """
    from tqdm.auto import tqdm

    n, dtype = problem.n_steps, problem.dtype
    workers = max(1, min(2, os.cpu_count() or 1)) if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers = {workers!r}: must be >= 1")
    if _second_process_available(workers):
        return _backward_pipelined(problem, progress)
    values: list[np.ndarray] = [np.empty(0, dtype=dtype)] * (n + 1)
    values[n] = problem.terminal_cost_g(problem.nodes_at(n)).astype(dtype)
    off = _off_blocks(problem)
    shared: dict[tuple, list] = {}
    bar = tqdm(total=n, desc="DP backward", unit="step", disable=not progress, leave=False)
    for k in range(n - 1, -1, -1):
        values[k] = _step_values(problem, k, _stage_shared(problem, k, off, shared),
                                 values[k + 1])
        bar.update()
    bar.close()
    return values


def forward(problem: DPProblem, values: list[np.ndarray], soc_initial: float):
    """Policy from the cost-to-go at the actual SOC (float64); returns decision arrays.

    Returns (engine_on, n_ratio, regen_fraction, soc) with soc of length n_steps + 1;
    n_ratio is nan where the engine is off.
    """
    n, ratio = problem.n_steps, problem.ratio_nodes
    engine_on = np.zeros(n, dtype=bool)
    n_cmd = np.full(n, np.nan)
    regen = np.ones(n)
    soc = np.empty(n + 1)
    soc[0] = soc_initial
    for k in range(n):
        fuel, soc_next = _candidates(problem, k, soc[k])
        if k == n - 1:
            cost_to_go = problem.terminal_cost_g(soc_next)
        else:
            inside, index, weight = _locate(problem.nodes_at(k + 1), soc_next, np.float64)
            # _interp on the float64 values, taking only the two nodes each candidate needs
            # (the same numbers: the difference of the two is what np.diff gives).
            lower = np.take(values[k + 1], index, mode="clip").astype(np.float64)
            upper = np.take(values[k + 1], index + 1, mode="clip").astype(np.float64)
            cost_to_go = np.where(inside, lower + weight * (upper - lower), BIG)
        best = int(np.argmin(fuel + cost_to_go))
        if best < ratio.size:
            engine_on[k], n_cmd[k] = True, ratio[best]
        else:
            regen[k] = 1.0 if best == ratio.size else 0.0
        soc[k + 1] = soc_next[best]
    return engine_on, n_cmd, regen, soc


def _backward_evaluations(problem: DPProblem) -> int:
    """Candidates [-] the backward pass covers: nodes x candidates per step, those pruned
    as infeasible before their evaluation included (steps at rest share one)."""
    n, fine, dt = problem.n_steps, problem.fine_steps, problem.demand.dt_s
    rest_keys = {(float(dt[k]), bool(fine[k]), bool(fine[k + 1]), k == n - 1)
                 for k in range(n) if problem.at_rest[k]}
    moving = sum(problem.nodes_at(k).size for k in range(n) if not problem.at_rest[k])
    return int((moving + len(rest_keys) * problem.endgame_nodes.size) * problem.n_candidates)


def solve(params: PSFHV, cycle: DriveCycle, soc_initial: float, *,
          soc_grid: int = DEFAULT_SOC_GRID, ratio_grid: int = DEFAULT_RATIO_GRID,
          soc_min: float = 0.0, soc_max: float = 1.0, soc_final: float | None = None,
          soc_final_tol: float = 1e-3, soc_penalty_g: float = 1e4, endgame_steps: int = 10,
          fine_at_rest: bool = True, dtype: str = "float32", workers: int | None = None,
          progress: bool = False, **unknown) -> Result:
    """Globally optimal engine on/off and CVT ratio by DP; the Result of the forward replay.

    ``soc_grid``, ``ratio_grid``: number of SOC nodes in [soc_min, soc_max] and of ratio
    candidates in [n_min, n_max] (>= 2 each). The final SOC must lie within
    ``soc_final_tol`` of ``soc_final`` (default: ``soc_initial``), enforced by a linear
    penalty of ``soc_penalty_g`` grams per unit SOC outside the window. ``dtype`` is the
    precision of the backward recursion (the forward pass is always float64).
    """
    if unknown:
        raise ValueError(f"dp: unknown option(s) {sorted(unknown)}; allowed: soc_grid, "
                         "ratio_grid, soc_min, soc_max, soc_final, soc_final_tol, "
                         "soc_penalty_g, endgame_steps, fine_at_rest, dtype, workers, progress")
    start = time.perf_counter()
    problem = build_problem(params, cycle, soc_initial, soc_grid=soc_grid, ratio_grid=ratio_grid,
                            soc_min=soc_min, soc_max=soc_max, soc_final=soc_final,
                            soc_final_tol=soc_final_tol, soc_penalty_g=soc_penalty_g,
                            endgame_steps=endgame_steps, fine_at_rest=fine_at_rest,
                            dtype=dtype)
    values = backward(problem, workers=workers, progress=progress)
    t_backward = time.perf_counter() - start
    engine_on, n_cmd, regen, soc = forward(problem, values, soc_initial)
    t_forward = time.perf_counter() - start - t_backward
    v0 = values[0].astype(np.float64)
    value_g = float(np.interp(soc_initial, problem.nodes_at(0), v0))
    extra = {
        "dp_value_function_fuel_g": value_g if value_g < _FEASIBLE_BELOW else float("inf"),
        "dp_soc_grid": int(problem.soc_nodes.size),
        "dp_ratio_grid": int(problem.ratio_nodes.size),
        "dp_soc_range": [float(problem.soc_nodes[0]), float(problem.soc_nodes[-1])],
        "dp_soc_spacing": float(problem.soc_nodes[1] - problem.soc_nodes[0]),
        "dp_dtype": dtype,
        "soc_final_target": problem.soc_final,
        "soc_final_tol": problem.soc_final_tol,
        "dp_backward_s": t_backward,
        "dp_forward_s": t_forward,
        "dp_endgame_steps": problem.endgame_steps,
        "dp_endgame_soc_grid": int(problem.endgame_nodes.size),
        "dp_model_evaluations": _backward_evaluations(problem),
    }
    result = simulate(params, cycle, soc_initial, engine_on, np.nan_to_num(n_cmd, nan=1.0), regen,
                      strategy="dp", wall_s=None, extra=extra, soc_final_target=problem.soc_final,
                      soc_trajectory=soc)
    summary = result.summary
    summary["wall_s"] = time.perf_counter() - start
    in_window = abs(summary["soc_final"] - problem.soc_final) <= problem.soc_final_tol + 1e-9
    summary["soc_final_in_window"] = bool(in_window)
    if summary["status"] == "ok" and not in_window:
        summary["status"] = "soc_window_missed"
        summary["message"] = (f"final SOC {summary['soc_final']:.5f} outside "
                              f"{problem.soc_final} +- {problem.soc_final_tol}")
    if value_g >= _FEASIBLE_BELOW and summary["status"] == "ok":
        summary["status"] = "infeasible"
        summary["message"] = "no feasible decision sequence on the DP grids"
    return result
