"""One ECMS pass over a drive cycle on the PS-FHV, and its Result.

:func:`run_pass` is the public building block of every ECMS law: tuned ECMS
(:mod:`psfhv_opt.strategies.ecms.tuned`) searches a constant factor over passes, adaptive
ECMS (:mod:`psfhv_opt.strategies.adaptive_ecms`) passes a SOC-feedback law. The factor
is a float, or a callable ``factor(step, soc, speed_mps, accel_mps2) -> s`` of the step
index, the SOC reached [-] and the step's mean speed [m/s] and acceleration [m/s^2].
An optional ``candidate_filter(step, soc, soc_next) -> mask`` narrows each step's
admissible candidates (the oracle's DP-feasible set, a causal law's reserve).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result, Status
from psfhv_opt.simulation import Replay, replay
from psfhv_opt.strategies.ecms.candidates import decode, held_ratios, is_held, ratio_grid
from psfhv_opt.strategies.ecms.exact import exact_block, stop_details
from psfhv_opt.strategies.ecms.linearised import PassCache, fast_block
from psfhv_opt.strategies.ecms.step_loop import CandidateFilter

__all__ = [
    "EcmsPass",
    "run_pass",
    "pass_replay",
    "pass_result",
    "law_pass_result",
    "factor_range",
    "from_batched",
    "METHODS",
    "BLOCK_STEPS",
]

#: Pass methods: "fast" (linearised blocks, a constant factor only) and "exact".
METHODS = ("fast", "exact")
#: Steps per block: the fast method linearises a block at a time; a progress bar counts blocks.
BLOCK_STEPS = 64


@dataclass
class EcmsPass:
    """One ECMS pass: the decisions, the SOC reached and, if it stopped, where and why."""

    equivalence_factor: float  # the constant s [-], or nan for a callable factor
    grid: np.ndarray  # the engine-on CVT ratio candidates [-] that ``choice`` indexes
    choice: np.ndarray  # candidate index per step (-1 from a stop on)
    soc: np.ndarray  # SOC [-] at the start of each step, and after the last one
    factor: np.ndarray  # s [-] used at each step (nan from a stop on)
    stopped_at: int = -1  # step with no admissible candidate, or -1
    reason: str = ""
    soc_bound: int = 0  # at a stop: -1 if the SOC would fall below 0, +1 above 1, else 0
    filter_released: int = 0  # steps at which the candidate filter kept nothing (released)
    held_n: np.ndarray | None = None  # the held candidates' N [-] per step (held_ratios)

    @property
    def ok(self) -> bool:
        return self.stopped_at < 0

    @property
    def soc_final(self) -> float:
        return float(self.soc[-1])

    def decisions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(engine_on, n_ratio [-] (nan where off), regen share [-]) per step; from a stop
        on, engine off with full regeneration (a replay then stops at the stuck step)."""
        return decode(self.grid, self._chosen(), self.held_n)

    def held(self) -> np.ndarray:
        """Whether each step holds the flywheel (engine drive, flywheel held)."""
        return is_held(self.grid, self._chosen())

    def _chosen(self) -> np.ndarray:
        return np.where(self.choice >= 0, self.choice, self.grid.size)


def run_pass(
    params: PSFHV,
    demand: pt.StepDemand,
    soc_initial: float,
    equivalence_factor: float | Callable,
    grid: np.ndarray,
    *,
    method: str = "fast",
    cache: PassCache | None = None,
    progress: bool = False,
    desc: str = "ECMS pass",
    candidate_filter: CandidateFilter | None = None,
) -> EcmsPass:
    """ECMS over the steps of ``demand`` (:func:`powertrain.cycle_demand`) from
    ``soc_initial`` [-], on the engine-on ratios ``grid`` (:func:`ratio_grid`).

    ``equivalence_factor`` is s [-], or a callable ``factor(step, soc, speed_mps,
    accel_mps2)`` of the SOC reached [-], the step's speed [m/s] and acceleration
    [m/s^2]. With ``method="exact"`` it is called once per step in step order; the fast
    method may call it again at the same arguments, so a law must be a function of its
    arguments (state it keeps must not depend on how often it is called).

    ``candidate_filter(step, soc, soc_next)``, if given, returns a bool mask over the
    step's candidates (``soc_next`` [-] is the SOC each would reach); only admissible
    candidates it keeps compete. Where it keeps none, the step takes the best admissible
    candidate and the pass counts the release (``EcmsPass.filter_released``), so a filter
    never makes a pass infeasible.

    ``method="fast"`` gives the exact method's decisions at a fraction of the cost
    (docs/assumptions.md E6); ``cache`` carries its trajectory and tables between the
    passes of one tuning.
    """
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: allowed values are 'fast' and 'exact'")
    if not (isinstance(soc_initial, (int, float)) and 0.0 <= soc_initial <= 1.0):
        raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
    if not callable(equivalence_factor) and not (
        isinstance(equivalence_factor, (int, float)) and 0.0 <= equivalence_factor < math.inf
    ):
        raise ValueError(
            f"equivalence_factor = {equivalence_factor!r}: must be a finite "
            "s >= 0 or a callable factor(step, soc, speed_mps, accel_mps2)"
        )
    if candidate_filter is not None and not callable(candidate_filter):
        raise ValueError(
            f"candidate_filter = {candidate_filter!r}: must be None or a callable "
            "allow(step, soc, soc_next) -> bool mask"
        )
    if callable(equivalence_factor):
        law = equivalence_factor
        speed, accel = demand.speed_mps.tolist(), demand.accel_mps2.tolist()
        factor = lambda k, soc: law(k, float(soc), speed[k], accel[k])  # noqa: E731
        s_constant = math.nan
    else:
        s_constant = float(equivalence_factor)
        factor = lambda _k, _soc: s_constant  # noqa: E731
    cache = PassCache() if cache is None else cache
    n = demand.n_steps
    held_n = held_ratios(params, demand, np.arange(n))
    choice = np.full(n, -1, dtype=int)
    soc = np.full(n + 1, np.nan)
    used = np.full(n, np.nan)
    soc[0] = soc_initial
    n_prev = math.nan
    released = 0
    fast_law = factor if callable(equivalence_factor) else None
    previous = cache.trajectory
    starts = range(0, n, BLOCK_STEPS)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc=desc, unit="block", leave=False)
    for start in starts:
        stop = min(start + BLOCK_STEPS, n)
        if method == "exact":
            block = exact_block(
                params,
                demand,
                start,
                stop,
                soc[start],
                n_prev,
                factor,
                grid,
                allow=candidate_filter,
            )
        else:
            # Start from the previous pass's trajectory, shifted to the SOC reached here.
            guess = (
                np.full(stop - start, soc[start])
                if previous is None
                else previous[start:stop] + (soc[start] - previous[start])
            )
            block = fast_block(
                params,
                demand,
                start,
                stop,
                soc[start],
                n_prev,
                s_constant,
                grid,
                guess,
                cache,
                law=fast_law,
                allow=candidate_filter,
            )
        choice[start:stop] = block.choice
        soc[start : stop + 1] = block.soc
        used[start:stop] = block.factor
        released += block.released
        if block.stopped_at >= 0:
            return EcmsPass(
                s_constant,
                grid,
                choice,
                soc,
                used,
                stopped_at=block.stopped_at,
                reason=block.reason,
                soc_bound=block.soc_bound,
                filter_released=released,
                held_n=held_n,
            )
        n_prev = block.n_last
    cache.trajectory = soc
    return EcmsPass(s_constant, grid, choice, soc, used, filter_released=released, held_n=held_n)


def from_batched(params: PSFHV, demand: pt.StepDemand, passes, i: int, grid) -> EcmsPass:
    """Pass ``i`` of a compiled batch (:func:`psfhv_opt.compiled.ecms.batched_passes`) as
    an :class:`EcmsPass` (a stop's reason and SOC bound from the numpy model, as the exact
    method reports them)."""
    k = int(passes.stopped_at[i])
    s = float(passes.factors[i])
    soc = passes.soc[i].copy()
    factor = np.full(passes.choice.shape[1], s)
    grid = np.asarray(grid)
    held_n = held_ratios(params, demand, np.arange(demand.n_steps))
    if k < 0:
        return EcmsPass(s, grid, passes.choice[i].copy(), soc, factor, held_n=held_n)
    soc[k + 1 :] = np.nan
    factor[k:] = np.nan
    n_prev = math.nan if k == 0 else float(passes.n_ratio[i, k - 1])
    reason, bound = stop_details(params, demand, k, float(soc[k]), n_prev, grid)
    return EcmsPass(
        s,
        grid,
        passes.choice[i].copy(),
        soc,
        factor,
        stopped_at=k,
        reason=reason,
        soc_bound=bound,
        held_n=held_n,
    )


def pass_replay(
    params: PSFHV,
    cycle: DriveCycle,
    chosen: EcmsPass,
    soc_initial: float,
    *,
    regen=None,
    soc_trajectory=None,
) -> Replay:
    """The pass's decisions replayed (:func:`simulation.replay`); the strategy builds its
    Result from it (:meth:`~psfhv_opt.simulation.Replay.result`).

    ``regen`` [-] per step overrides the pass's regeneration shares (the trim);
    ``soc_trajectory`` [-] is the SOC the replay should meet (checked, else the replay
    loops). A pass that stopped is replayed up to the stuck step, with status
    ``infeasible`` and a message that says where and why.
    """
    engine_on, n_ratio, pass_regen = chosen.decisions()
    if not chosen.ok:
        k = chosen.stopped_at
        run = replay(
            params,
            cycle,
            soc_initial,
            engine_on,
            np.nan_to_num(n_ratio, nan=1.0),
            pass_regen,
            flywheel_held=chosen.held(),
        )
        demand_speed_kmh = pt.cycle_demand(params, cycle).speed_mps[k] * 3.6
        where = f"step {k} (t = {cycle.time_s[k]:g} s, v = {demand_speed_kmh:.1f} km/h)"
        return dataclasses.replace(
            run, status=Status.INFEASIBLE, message=f"{where}: {chosen.reason}"
        )
    return replay(
        params,
        cycle,
        soc_initial,
        engine_on,
        np.nan_to_num(n_ratio, nan=1.0),
        pass_regen if regen is None else regen,
        soc_trajectory=soc_trajectory,
        flywheel_held=chosen.held(),
    )


def pass_result(
    params: PSFHV,
    cycle: DriveCycle,
    chosen: EcmsPass,
    soc_initial: float,
    *,
    strategy: str,
    diagnostics: dict | None = None,
    regen=None,
    soc_final_target: float | None = None,
    soc_trajectory=None,
) -> Result:
    """The Result of a pass as it stands (:func:`pass_replay`, then the summary)."""
    run = pass_replay(
        params, cycle, chosen, soc_initial, regen=regen, soc_trajectory=soc_trajectory
    )
    return run.result(strategy=strategy, diagnostics=diagnostics, soc_final_target=soc_final_target)


def factor_range(factors: np.ndarray) -> dict:
    """The least, largest, mean and median of the finite factors s [-] a pass used (nan
    where there are none)."""
    used = np.asarray(factors, dtype=float)
    used = used[np.isfinite(used)]
    stats = {"min": np.min, "max": np.max, "mean": np.mean, "median": np.median}
    return {
        f"equivalence_factor_{name}": float(f(used)) if used.size else math.nan
        for name, f in stats.items()
    }


def law_pass_result(
    params: PSFHV,
    cycle: DriveCycle,
    soc_initial: float,
    factor: Callable,
    *,
    strategy: str,
    desc: str,
    ratio_points: int,
    method: str = "fast",
    demand: pt.StepDemand | None = None,
    candidate_filter: CandidateFilter | None = None,
    diagnostics: dict | Callable[[EcmsPass], dict] | None = None,
    follow_soc: bool = True,
    soc_final_target: float | None = None,
    correct_soc: Callable[[float, float], dict] | None = None,
    started_s: float | None = None,
    progress: bool = False,
) -> Result:
    """A factor law's one pass over ``cycle`` from ``soc_initial`` [-] (:func:`run_pass`
    on :func:`ratio_grid` of ``ratio_points``), replayed to its Result: the one place
    where the ECMS laws (adaptive, launch-reserve, the costate oracle) turn a pass into a
    summary. ``factor(step, soc, speed_mps, accel_mps2)`` is s [-]; ``demand`` reuses the
    cycle's :func:`powertrain.cycle_demand`. The diagnostics add the factor range
    (:func:`factor_range`) and, with a filter, ``filter_released_steps`` to
    ``diagnostics`` (a dict, or a callable of the pass). ``follow_soc`` checks the replay
    against the pass's SOC (:func:`pass_replay`). ``soc_final_target`` [-] adds the
    final SOC error, ``correct_soc(fuel_g, soc_final)`` the fuel at equal final SOC
    (:func:`psfhv_opt.result.summarize`)."""
    demand = pt.cycle_demand(params, cycle) if demand is None else demand
    chosen = run_pass(
        params,
        demand,
        soc_initial,
        factor,
        ratio_grid(params, ratio_points),
        method=method,
        progress=progress,
        desc=desc,
        candidate_filter=candidate_filter,
    )
    extra = dict(diagnostics(chosen) if callable(diagnostics) else diagnostics or {})
    extra.update(factor_range(chosen.factor))
    if candidate_filter is not None:
        extra["filter_released_steps"] = int(chosen.filter_released)
    trajectory = chosen.soc if follow_soc and chosen.ok else None
    run = pass_replay(params, cycle, chosen, soc_initial, soc_trajectory=trajectory)
    return run.result(
        strategy=strategy,
        diagnostics=extra,
        soc_final_target=soc_final_target,
        correct_soc=correct_soc,
        started_s=started_s,
    )
