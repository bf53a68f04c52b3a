"""The outer loop of the co-design: DP gives each round's on/off schedule at the current
design, the co-design NLP moves the design and the controls on it, and DP runs again at
the new design, until the combined fuel settles.

Feasibility when the design moves: within a round the schedule is fixed and the NLP's
rows keep every step of it feasible at the new design (the engine-off N inside the CVT
range, the engine speed and torque limits), so the round's design always admits its
schedule. A trust region on z = theta / reference bounds each round's step, because the
schedule is DP's optimum only near the design it was computed at. A round is accepted
only if it lowers the combined fuel; the loop stops when the gain falls below
``fuel_rtol``, when DP's schedule at the new design does not improve on the previous
round's (the schedule has settled to DP's resolution), or after ``max_rounds``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from psfhv_opt.strategies import run_strategy
from psfhv_opt.strategies.nlp.schedule import SCHEDULE_USABLE
from psfhv_opt.codesign.config import CodesignConfig
from psfhv_opt.codesign.constraints import SteadyPoint
from psfhv_opt.codesign.launch import LaunchConstraint, LaunchLinear, launch_time
from psfhv_opt.codesign.problem import CodesignProblem, CycleTerm, RoundSettings

__all__ = [
    "Round",
    "CodesignRun",
    "cycle_terms",
    "config_fingerprint",
    "launch_spec",
    "round_settings",
    "launch_reference",
    "run_codesign",
    "run_starts",
    "start_slug",
    "checkpoint_stem",
    "best_run",
    "LAUNCH_TOL_S",
]

#: A round's design passes the launch check if its launch OCP is at most this much slower
#: than the reference [s] (the OCP's own tolerance is far below).
LAUNCH_TOL_S = 1e-3
#: Cost of 1 s of launch-row slack in the scaled objective (100 x L/100 km) in the
#: feasibility phase: 1 L/100 km per second, a quarter of the fuel, so any reachable
#: restoration pays.
ELASTIC_WEIGHT = 100.0
#: The feasibility phase asks the launch row for this share of the gap to the floor
#: beyond it, so that one round usually restores the floor despite the linearisation.
RESTORE_OVERSHOOT = 0.25
MIN_TRUST_REGION = 0.02  # below this a failing round ends the loop


@dataclass
class Round:
    """One round: the design it started at, DP there, the NLP's design and fuel."""

    index: int
    theta_start: np.ndarray
    trust_region: float
    dp_fuel_l_per_100km: dict  # cycle -> DP fuel at theta_start [L/100 km]
    dp_combined_l_per_100km: float
    schedule_changes: dict  # cycle -> steps whose on/off differs from the previous round
    theta: np.ndarray  # the NLP's design
    nlp_combined_l_per_100km: float  # re-simulated at theta
    nlp_fuel_l_per_100km: dict
    status: str
    ipopt_status: str
    iterations: int
    accepted: bool
    dp_s: float
    nlp_s: float
    launch_s: float | None = None  # the launch OCP's time at theta [s] (linearised mode)
    message: str = ""


@dataclass
class CodesignRun:
    """The co-design from one start: the best design, its fuel and the rounds."""

    start: str
    theta_start: np.ndarray
    theta: np.ndarray
    combined_l_per_100km: float
    fuel_l_per_100km: dict
    rounds: list
    stop_reason: str
    wall_s: float
    launch_reference_s: float | None
    status: str = "ok"
    results: dict = field(default_factory=dict)  # cycle -> re-simulated Result at theta

    @property
    def iterations(self) -> int:
        return sum(r.iterations for r in self.rounds)


def cycle_terms(config: CodesignConfig) -> list:
    """The objective's cycles with their weights normalised to sum to 1 (the combined fuel
    is then a weighted mean in L/100 km)."""
    total = sum(c.weight for c in config.cycles)
    return [CycleTerm(c.label, c.load(), c.weight / total) for c in config.cycles]


def launch_spec(config: CodesignConfig, time_max_s: float | None = None) -> LaunchConstraint:
    c = config.constraints
    return LaunchConstraint(
        soc_initial=c.launch_soc,
        time_max_s=time_max_s,
        intervals_per_s=c.launch_intervals_per_s,
        substeps=c.launch_substeps,
    )


def launch_reference(config: CodesignConfig) -> dict | None:
    """The launch OCP at the base design on the co-design's grid (the 0-100 reference), or
    None when the constraint is off; a number in the config is taken as given."""
    c = config.constraints
    if c.launch_0_100 is None:
        return None
    if c.launch_0_100 == "paper":
        return launch_time(config.base, launch_spec(config), config.space.fields)
    return {"t_s": float(c.launch_0_100), "ipopt_status": "given", "iterations": 0}


def round_settings(
    config: CodesignConfig,
    trust_region: float | None,
    reference: dict | None,
    fix_design: bool = False,
    launch_at: dict | None = None,
    theta=None,
) -> RoundSettings:
    """The settings of one round. ``launch_at`` (:func:`launch_time` at ``theta``) makes
    the linearised launch row; in ``phase`` mode the launch is a phase of the NLP."""
    c, outer = config.constraints, config.outer
    points = []
    if c.top_speed_kmh is not None:
        points.append(SteadyPoint("top_speed", c.top_speed_kmh, 0.0))
    if c.gradeability_pct is not None:
        points.append(SteadyPoint("gradeability", c.gradeability_speed_kmh, c.gradeability_pct))
    launch = None
    if reference is not None and not fix_design:
        if c.launch_mode == "phase":
            launch = launch_spec(config, reference["t_s"])
        elif launch_at is not None:
            launch = LaunchLinear(
                launch_at["t_s"],
                np.asarray(launch_at["gradient_s"]),
                np.asarray(theta, dtype=float),
                reference["t_s"],
            )
    return RoundSettings(
        soc_initial=config.soc_initial,
        trust_region=trust_region,
        steady_points=() if fix_design else tuple(points),
        launch=launch,
        max_iter=outer.max_iter,
        tol=outer.tol,
        branch_passes=outer.branch_passes,
        fix_design=fix_design,
    )


def _schedules(config, params, terms):
    out = {}
    for term in terms:
        out[term.name] = run_strategy("dp", params, term.cycle, config.soc_initial, **config.dp)
    return out


def config_fingerprint(config: CodesignConfig) -> str:
    """A digest of everything in ``config`` that the outer loop's rounds depend on (a
    checkpoint is resumed only under the same digest)."""
    space = config.space
    text = repr(
        (
            config.name,
            space.fields,
            space.lower.tolist(),
            space.upper.tolist(),
            space.reference.tolist(),
            config.cycles,
            config.soc_initial,
            config.constraints,
            config.outer,
            sorted(config.dp.items()),
        )
    )
    return hashlib.sha256(text.encode()).hexdigest()


#: The dataclasses a checkpoint holds (psfhv_opt.codesign.checkpoint rebuilds only these).
_CHECKPOINT_CLASSES = {"Round": Round, "CodesignRun": CodesignRun}


def _read_checkpoint(path: Path, key: tuple) -> dict | None:
    """The state of the newest readable checkpoint at the stem ``path`` if it was written
    for ``key`` (fingerprint, start, theta), else None (a stale one is superseded by the
    next write; an unreadable one is set aside with a warning and the one before it used:
    :mod:`psfhv_opt.codesign.checkpoint`)."""
    from psfhv_opt.codesign.checkpoint import read_checkpoint

    state = read_checkpoint(path, _CHECKPOINT_CLASSES)
    if state is None or state.get("key") != key:
        return None
    return state


def _write_checkpoint(path: Path, state: dict) -> None:
    from psfhv_opt.codesign.checkpoint import write_checkpoint

    write_checkpoint(path, state, _CHECKPOINT_CLASSES)  # JSON + npz, atomic, no pickle


def run_codesign(
    config: CodesignConfig,
    theta_start,
    start: str = "start",
    *,
    reference: dict | None = None,
    models: dict | None = None,
    progress: bool = False,
    verbose: bool = False,
    checkpoint=None,
) -> CodesignRun:
    """The outer loop from ``theta_start``. ``reference`` is :func:`launch_reference`
    (computed here when None and the constraint is on); ``models`` caches the step
    functions across runs. ``checkpoint`` (a path stem, e.g. ``DIR/paper.checkpoint``;
    :mod:`psfhv_opt.codesign.checkpoint`) is written after every round; a run started
    again with the same config, start and stem resumes after the last round written that
    reads (a finished run is returned as it was)."""
    wall = time.perf_counter()
    space, outer = config.space, config.outer
    terms = cycle_terms(config)
    if reference is None and config.constraints.launch_0_100 is not None:
        reference = launch_reference(config)
    linear = reference is not None and config.constraints.launch_mode == "linearised"
    models = {} if models is None else models
    theta = np.asarray(theta_start, dtype=float)
    best = None  # (combined, theta, fuels, results)
    rounds, previous_on, trust = [], None, outer.trust_region
    schedules, launch_at = None, None
    stop = "max_rounds"
    first, wall_before = 0, 0.0
    path = None if checkpoint is None else Path(checkpoint)
    key = (config_fingerprint(config), start, tuple(np.asarray(theta_start, float).tolist()))
    state = None if path is None else _read_checkpoint(path, key)
    if state is not None:
        if state["run"] is not None:
            return state["run"]
        (theta, best, rounds, previous_on, trust, schedules, launch_at, first, wall_before) = (
            state[k]
            for k in (
                "theta",
                "best",
                "rounds",
                "previous_on",
                "trust",
                "schedules",
                "launch_at",
                "next_index",
                "wall_s",
            )
        )

    def save(next_index: int, run: CodesignRun | None = None) -> None:
        if path is None:
            return
        _write_checkpoint(
            path,
            {
                "key": key,
                "run": run,
                "theta": theta,
                "best": best,
                "rounds": rounds,
                "previous_on": previous_on,
                "trust": trust,
                "schedules": schedules,
                "launch_at": launch_at,
                "next_index": next_index,
                "wall_s": wall_before + time.perf_counter() - wall,
            },
        )

    bar = tqdm(
        total=outer.max_rounds,
        initial=first,
        desc=f"co-design from {start}",
        unit="round",
        disable=not progress,
        leave=False,
    )
    for index in range(first, outer.max_rounds):
        started = time.perf_counter()
        params = space.params(theta)
        if schedules is None:  # DP at a new design; a rejected round keeps its schedules
            schedules = _schedules(config, params, terms)
        dp_s = time.perf_counter() - started
        dp_fuel = {name: r.summary["fuel_l_per_100km"] for name, r in schedules.items()}
        bad = [
            name for name, r in schedules.items() if r.summary.get("status") not in SCHEDULE_USABLE
        ]
        on = {name: r.timeseries["engine_on"].to_numpy(bool) for name, r in schedules.items()}
        changes = {
            name: int(np.count_nonzero(on[name] != previous_on[name]))
            if previous_on is not None
            else -1
            for name in on
        }
        if bad:
            rounds.append(
                Round(
                    index,
                    theta,
                    trust,
                    dp_fuel,
                    np.nan,
                    changes,
                    theta,
                    np.nan,
                    {},
                    "dp_failed",
                    "not_run",
                    0,
                    False,
                    dp_s,
                    0.0,
                    message=f"DP failed on {', '.join(bad)}",
                )
            )
            stop = "dp_failed"
            break
        if linear and launch_at is None:
            launch_at = launch_time(params, launch_spec(config), space.fields)
        # Feasibility phase: from a design slower than the 0-100 floor the launch row is
        # elastic (its slack costs ELASTIC_WEIGHT per second), so the round minimises the
        # violation first and is accepted when the launch gets faster; fuel counts again
        # once the floor holds (``best`` holds only feasible designs).
        restoring = linear and launch_at["t_s"] > reference["t_s"] + LAUNCH_TOL_S
        settings = round_settings(config, trust, reference, launch_at=launch_at, theta=theta)
        if restoring:
            # aim past the floor by a share of the gap: the linear model's error at the new
            # design (0.022 s of a 0.17 s gap on 805 s of UDDS + HWFET) would leave it short
            gap_s = launch_at["t_s"] - reference["t_s"]
            settings = dataclasses.replace(
                settings,
                launch=dataclasses.replace(
                    settings.launch,
                    elastic_weight=ELASTIC_WEIGHT,
                    time_max_s=reference["t_s"] - RESTORE_OVERSHOOT * gap_s,
                ),
            )
        problem = CodesignProblem(space, terms, schedules, theta, settings, models)
        result = problem.solve(verbose=verbose)
        launch_new, status, message = None, result.status, result.message
        if linear and result.status == "ok":
            # The linearised row holds at the new design; the OCP there is the check.
            launch_new = launch_time(space.params(result.theta), launch_spec(config), space.fields)
            limit_s = launch_at["t_s"] - LAUNCH_TOL_S if restoring else reference["t_s"]
            if launch_new["t_s"] > limit_s + LAUNCH_TOL_S * (not restoring):
                status = "launch_violated"
                message = (
                    f"launch OCP {launch_new['t_s']:.4f} s > {limit_s:.4f} s at the new design"
                    + (" (feasibility phase: no faster)" if restoring else "")
                )
        elif result.launch:
            launch_new = {"t_s": result.launch.get("t_0_100_s")}
        nlp_s = time.perf_counter() - started - dp_s
        dp_combined = sum(t.weight * dp_fuel[t.name] for t in terms)
        feasible = not restoring or (
            status == "ok" and launch_new["t_s"] <= reference["t_s"] + LAUNCH_TOL_S
        )
        if restoring and status == "ok":
            message = message or f"feasibility phase: launch {launch_new['t_s']:.4f} s"
        improved = status == "ok" and (
            restoring or best is None or result.combined_l_per_100km < best[0]
        )
        rounds.append(
            Round(
                index,
                theta,
                trust,
                dp_fuel,
                dp_combined,
                changes,
                result.theta,
                result.combined_l_per_100km,
                result.fuel_l_per_100km,
                status,
                result.ipopt_status,
                result.iterations,
                improved,
                dp_s,
                nlp_s,
                None if launch_new is None else launch_new["t_s"],
                message,
            )
        )
        bar.update()
        bar.set_postfix_str(f"{result.combined_l_per_100km:.4f} L/100 km")
        if status != "ok":
            if trust <= MIN_TRUST_REGION:
                stop = "nlp_failed" if status != "launch_violated" else "launch_violated"
                break
            trust = 0.5 * trust  # a smaller step from the same design and schedule
            save(index + 1)
            continue
        if not improved:
            stop = "schedule_settled"  # DP's schedule at the best design does not improve it
            break
        gain = np.inf if best is None else (best[0] - result.combined_l_per_100km) / best[0]
        step = np.abs(result.theta - theta) / space.reference
        if feasible:
            best = (
                result.combined_l_per_100km,
                result.theta,
                result.fuel_l_per_100km,
                result.results,
            )
        if restoring:
            gain = np.inf  # no fuel stop while the floor is being restored
        if gain < outer.fuel_rtol:
            stop = "fuel_settled"
            break
        if np.any(step >= 0.999 * trust - 1e-9):
            trust = min(2.0 * trust, outer.trust_region_max)
        previous_on, theta, schedules, launch_at = on, result.theta, None, launch_new
        save(index + 1)
    bar.close()
    wall_s = wall_before + time.perf_counter() - wall
    launch_ref = None if reference is None else reference["t_s"]
    if best is None:
        run = CodesignRun(
            start,
            np.asarray(theta_start, float),
            np.asarray(theta_start, float),
            np.nan,
            {},
            rounds,
            stop,
            wall_s,
            launch_ref,
            status="failed",
        )
    else:
        run = CodesignRun(
            start,
            np.asarray(theta_start, float),
            best[1],
            best[0],
            best[2],
            rounds,
            stop,
            wall_s,
            launch_ref,
            results=best[3],
        )
    save(outer.max_rounds, run)
    return run


def start_slug(name: str) -> str:
    """A start's name as a file stem."""
    return "".join(c if c.isalnum() else "_" for c in name.lower())


def checkpoint_stem(name: str) -> str:
    """The checkpoint stem of a start (its files: ``<stem>.r*.json`` and ``.npz``)."""
    return f"{start_slug(name)}.checkpoint"


def run_starts(
    config: CodesignConfig, names=None, *, progress: bool = False, checkpoint_dir=None, on_run=None
) -> tuple:
    """The co-design from every start of ``config`` (or those named); returns (runs,
    reference) with the launch reference shared by all starts. With ``checkpoint_dir``
    each start checkpoints every round to ``<dir>/<start>.checkpoint.r*.json`` (+ ``.npz``)
    and resumes from it (:func:`run_codesign`); ``on_run(run)`` is called as each start
    ends. The checkpoint paths are checked before any work."""
    starts = config.start_params()
    if names:
        known = [name for name, _ in starts]
        missing = sorted(set(names) - set(known))
        if missing:
            raise ValueError(f"start(s) {missing}: the config has {known}")
        starts = [(name, params) for name, params in starts if name in names]
    folder = None if checkpoint_dir is None else Path(checkpoint_dir)
    if folder is not None:
        from psfhv_opt.codesign.checkpoint import check_checkpoint_path

        for name, _ in starts:
            check_checkpoint_path(folder / checkpoint_stem(name))
    reference = launch_reference(config)
    models: dict = {}
    runs = []
    for name, params in starts:
        path = None if folder is None else folder / checkpoint_stem(name)
        run = run_codesign(
            config,
            config.space.values(params),
            name,
            reference=reference,
            models=models,
            progress=progress,
            checkpoint=path,
        )
        runs.append(run)
        if on_run is not None:
            on_run(run)
    return runs, reference


def best_run(runs) -> CodesignRun:
    """The run with the least combined fuel among those that ended ok."""
    ok = [run for run in runs if run.status == "ok"]
    if not ok:
        raise ValueError(
            "no co-design run ended ok: "
            + "; ".join(f"{run.start}: {run.stop_reason}" for run in runs)
        )
    return min(ok, key=lambda run: run.combined_l_per_100km)
