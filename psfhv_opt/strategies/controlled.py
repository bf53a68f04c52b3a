"""A pass driven by a controller: at each step the admissible candidates of ECMS's
candidate set go to a controller, which picks one (the protocol of ``psfhv-opt
benchmark``, :mod:`psfhv_opt.benchmark.protocol`; the ECMS oracle's DP policy).

At each step the candidate set is evaluated at the SOC reached
(:func:`psfhv_opt.strategies.ecms.candidates.evaluate_candidates`, the exact method of
an ECMS pass), the admissible ones go to the controller as :class:`Candidates` with the
step's :class:`StepState`, and the one it picks is applied. The Result comes from
:func:`psfhv_opt.strategies.ecms.pass_result`, the forward replay through
:func:`psfhv_opt.simulation.simulate`: the same model, the same checks and the same
summary as every strategy's.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result, Status
from psfhv_opt.strategies import ecms
from psfhv_opt.strategies.ecms.candidates import (
    REGEN_FRACTIONS,
    admissible,
    evaluate_candidates,
    held_ratios,
    is_held,
)
from psfhv_opt.strategies.ecms.exact import stop_details
from psfhv_opt.strategies.ecms.passes import EcmsPass

__all__ = [
    "StepState",
    "Candidates",
    "MODES",
    "StepCandidateSet",
    "run_controller",
    "run_controllers",
    "soc_summary",
]

#: Mode names of :attr:`Candidates.mode`.
MODES = ("engine_on", "engine_off", "held")


@dataclass(frozen=True)
class StepState:
    """What a controller knows at step k (SI units)."""

    step: int  # k, from 0
    time_s: float  # at the start of the step
    dt_s: float  # step length
    speed_mps: float  # mean speed over the step, (v_k + v_k+1) / 2
    accel_mps2: float  # (v_k+1 - v_k) / dt
    grade_percent: float  # mean road grade over the step
    pwr_wheel_w: float  # power the wheels ask over the step (negative when braking)
    soc: float  # flywheel SOC at the start of the step [-]
    n_prev: float  # CVT ratio of the previous step [-] (nan at step 0)


@dataclass(frozen=True, eq=False)
class Candidates:
    """The admissible candidates of one step, one entry per candidate (arrays of equal
    length, in the candidate set's column order)."""

    column: np.ndarray  # int: the column in the step's full candidate set
    mode: np.ndarray  # str: one of MODES
    n_ratio: np.ndarray  # CVT ratio [-] (engine off: the one the kinematics give)
    regen_fraction: np.ndarray  # [-] share of a braking torque the flywheel takes
    fuel_g: np.ndarray  # fuel over the step [g]
    pwr_fuel_w: np.ndarray  # fuel power [W] (fuel rate x lower heating value)
    pwr_storage_w: np.ndarray  # net power drawn from the flywheel [W], P_fw + P_spin
    soc_next: np.ndarray  # SOC after the step [-]

    @property
    def size(self) -> int:
        return int(self.column.size)

    @property
    def engine_on(self) -> np.ndarray:
        return self.mode != "engine_off"

    @property
    def held(self) -> np.ndarray:
        return self.mode == "held"

    def as_dict(self) -> dict:
        """The fields as a dict of arrays."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


class StepCandidateSet:
    """The candidate set of one cycle on one design: :meth:`at` gives a step's admissible
    :class:`Candidates` at the SOC reached after the previous ratio."""

    def __init__(
        self,
        params: PSFHV,
        cycle: DriveCycle,
        ratio_points: int = ecms.DEFAULT_RATIO_POINTS,
        ratio_nodes: np.ndarray | None = None,
    ) -> None:
        self.params, self.cycle = params, cycle
        self.demand = pt.cycle_demand(params, cycle)
        if ratio_nodes is None:
            self.grid = ecms.ratio_grid(params, ratio_points)
        else:  # an explicit engine-on ratio set [-] (the oracle's, a superset of DP's)
            self.grid = np.unique(np.asarray(ratio_nodes, dtype=float))
            design = params.design
            if (
                self.grid.size < 2
                or self.grid[0] < design.n_min - 1e-12
                or self.grid[-1] > design.n_max + 1e-12
            ):
                raise ValueError(
                    f"ratio_nodes: need >= 2 ratios in [{design.n_min}, {design.n_max}]"
                )
        self.grid_points = int(ratio_points)
        n_on, n_off = self.grid.size, REGEN_FRACTIONS.size
        n_held = pt.HELD_SPEED_POINTS
        self.mode = np.array(["engine_on"] * n_on + ["engine_off"] * n_off + ["held"] * n_held)
        self.regen = np.concatenate([np.ones(n_on), REGEN_FRACTIONS, np.ones(n_held)])
        self._lhv = params.fuel.lower_heating_value_j_per_kg

    @property
    def n_steps(self) -> int:
        return self.demand.n_steps

    def state(self, k: int, soc: float, n_prev: float) -> StepState:
        d = self.demand
        return StepState(
            step=k,
            time_s=float(self.cycle.time_s[k]),
            dt_s=float(d.dt_s[k]),
            speed_mps=float(d.speed_mps[k]),
            accel_mps2=float(d.accel_mps2[k]),
            grade_percent=float(self.cycle.step_grade_percent[k]),
            pwr_wheel_w=float(d.pwr_wheel_w[k]),
            soc=float(soc),
            n_prev=float(n_prev),
        )

    def at(self, k: int, soc: float, n_prev: float) -> Candidates:
        """Step k's admissible candidates from ``soc`` [-] after ratio ``n_prev`` [-]."""
        return self.admissible_of(
            evaluate_candidates(self.params, self.demand, k, soc, self.grid), 0, k, soc, n_prev
        )

    def admissible_of(self, rows: dict, i: int, k: int, soc: float, n_prev: float) -> Candidates:
        """The admissible candidates of row ``i`` of ``rows`` (:func:`evaluate_candidates`
        at step k of this cycle and ``soc`` [-]), after ratio ``n_prev`` [-]."""
        dt = float(self.demand.dt_s[k])
        soc_next = soc + rows["soc_rate_per_s"][i] * dt
        n_ratio = rows["n_ratio"][i]
        mask = admissible(
            rows["feasible"][i], n_ratio, soc_next, n_prev, self.params.design.dn_max_per_s * dt
        )
        cols = np.flatnonzero(mask)
        fuel_w = rows["pwr_fuel_w"][i][cols]
        return Candidates(
            column=cols,
            mode=self.mode[cols],
            n_ratio=n_ratio[cols],
            regen_fraction=self.regen[cols],
            fuel_g=fuel_w * dt * 1e3 / self._lhv,
            pwr_fuel_w=fuel_w,
            pwr_storage_w=rows["pwr_net_fw_w"][i][cols],
            soc_next=soc_next[cols],
        )


def soc_summary(soc: np.ndarray) -> dict:
    """Minimum, mean, maximum and final SOC [-] of a trajectory (nan-safe)."""
    finite = np.asarray(soc, dtype=float)
    finite = finite[np.isfinite(finite)]
    if not finite.size:
        return {"soc_min": math.nan, "soc_mean": math.nan, "soc_max": math.nan}
    return {
        "soc_min": float(finite.min()),
        "soc_mean": float(finite.mean()),
        "soc_max": float(finite.max()),
    }


def _valid_index(answer, size: int) -> int | None:
    if isinstance(answer, (bool, np.bool_)) or not isinstance(answer, (int, np.integer)):
        return None
    return int(answer) if 0 <= int(answer) < size else None


class _Run:
    """One controller's run over one cycle, a step at a time."""

    def __init__(
        self,
        controller,
        steps: StepCandidateSet,
        soc_initial: float,
        name: str,
        soc_final_target=None,
        diagnostics=None,
        correct_soc=None,
        started_s: float | None = None,
    ) -> None:
        if not (isinstance(soc_initial, (int, float)) and 0.0 <= soc_initial <= 1.0):
            raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
        if not callable(getattr(controller, "choose", None)):
            raise ValueError(f"controller {controller!r}: has no choose(state, candidates)")
        self.controller, self.steps, self.name = controller, steps, name
        self.soc_initial, self.soc_final_target = float(soc_initial), soc_final_target
        self.diagnostics, self.correct_soc = diagnostics, correct_soc
        n = steps.n_steps
        self.choice = np.full(n, -1, dtype=int)
        self.soc = np.full(n + 1, np.nan)
        self.soc[0] = soc_initial
        self.k, self.n_prev, self.fuel_g = 0, math.nan, 0.0
        self.stopped, self.reason, self.bound, self.error = -1, "", 0, ""
        self.t_controller = 0.0
        self.start = time.perf_counter() if started_s is None else started_s
        reset = getattr(controller, "reset", None)
        if callable(reset):
            reset(float(soc_initial))

    @property
    def running(self) -> bool:
        return self.stopped < 0 and self.k < self.steps.n_steps

    def advance(self, rows: dict, i: int) -> None:
        """Decide the present step from row ``i`` of its candidate evaluation."""
        k, steps = self.k, self.steps
        candidates = steps.admissible_of(rows, i, k, self.soc[k], self.n_prev)
        if candidates.size == 0:
            self.stopped = k
            self.reason, self.bound = stop_details(
                steps.params, steps.demand, k, self.soc[k], self.n_prev, steps.grid
            )
            return
        state = steps.state(k, self.soc[k], self.n_prev)
        t0 = time.perf_counter()
        try:
            answer = self.controller.choose(state, candidates)
        except Exception as exc:  # noqa: BLE001 - the controller's fault is a row, not a crash
            self.stopped = k
            self.error = f"controller raised {type(exc).__name__}: {exc}".splitlines()[0]
            return
        finally:
            self.t_controller += time.perf_counter() - t0
        j = _valid_index(answer, candidates.size)
        if j is None:
            self.stopped = k
            self.error = (
                f"controller answered {answer!r}: expected an int in 0..{candidates.size - 1}"
            )
            return
        self.choice[k] = candidates.column[j]
        self.fuel_g += float(candidates.fuel_g[j])
        self.soc[k + 1] = candidates.soc_next[j]
        self.n_prev = float(candidates.n_ratio[j])
        self.k += 1

    def _diagnostics(self) -> dict:
        given = self.diagnostics() if callable(self.diagnostics) else self.diagnostics
        n = self.steps.n_steps
        held = is_held(self.steps.grid, self.choice[self.choice >= 0])
        return {
            **(given or {}),
            "controller_s": self.t_controller,
            "held_steps": int(held.sum()),
            "ratio_points": self.steps.grid_points,
            "infeasible_step": self.stopped if self.stopped >= 0 and not self.error else None,
            **soc_summary(self.soc[: n + 1]),
        }

    def result(self, replay: bool = True) -> Result:
        steps, cycle, n = self.steps, self.steps.cycle, self.steps.n_steps
        if self.error or not replay:
            k = self.stopped
            if self.error:
                status = Status.ERROR
                message = f"step {k} (t = {cycle.time_s[k]:g} s): {self.error}"
            elif k >= 0:
                status = Status.INFEASIBLE
                message = f"step {k} (t = {cycle.time_s[k]:g} s): {self.reason}"
            else:
                status, message = Status.OK, ""
            summary = {
                "cycle": cycle.name,
                "strategy": self.name,
                "status": status,
                "message": message,
                "fuel_g": math.nan if self.error else self.fuel_g,
                "soc_initial": self.soc_initial,
                "soc_final": math.nan if self.error else float(self.soc[self.k]),
                "wall_s": time.perf_counter() - self.start,
                "diagnostics": {**self._diagnostics(), "replayed": False},
            }
            frame = pd.DataFrame() if self.error else pd.DataFrame({"soc": self.soc[:n]})
            return Result(frame, summary)
        chosen = EcmsPass(
            math.nan,
            steps.grid,
            self.choice,
            self.soc,
            np.full(n, math.nan),
            stopped_at=self.stopped,
            reason=self.reason,
            soc_bound=self.bound,
            held_n=held_ratios(steps.params, steps.demand, np.arange(n)),
        )
        run = ecms.pass_replay(
            steps.params,
            cycle,
            chosen,
            self.soc_initial,
            soc_trajectory=self.soc if chosen.ok else None,
        )
        return run.result(
            strategy=self.name,
            diagnostics=self._diagnostics(),
            soc_final_target=self.soc_final_target,
            correct_soc=self.correct_soc,
            started_s=self.start,
        )


def run_controller(
    controller,
    params: PSFHV,
    cycle: DriveCycle,
    soc_initial: float,
    *,
    name: str = "controller",
    ratio_points: int = ecms.DEFAULT_RATIO_POINTS,
    ratio_nodes: np.ndarray | None = None,
    soc_final_target: float | None = None,
    diagnostics=None,
    correct_soc=None,
    started_s: float | None = None,
    progress: bool = False,
) -> Result:
    """Drive ``cycle`` from ``soc_initial`` [-] with ``controller`` (an object with
    ``choose``; a fresh one per run, see :mod:`~psfhv_opt.benchmark.protocol`).

    Returns the replayed Result (strategy ``name``). Its status is ``ok``, ``infeasible``
    (a step without admissible candidates: the cause in ``message``) or ``error`` (the
    controller raised or gave no valid index; no replay). The summary's diagnostics hold
    the SOC summary (``soc_min``, ``soc_mean``, ``soc_max``), ``held_steps``,
    ``infeasible_step`` and ``controller_s`` (the time spent in ``choose``), and
    ``diagnostics`` (a dict, or a callable giving one after the run). ``soc_final_target``
    [-], ``correct_soc`` and ``started_s`` go to the summary
    (:meth:`psfhv_opt.simulation.Replay.result`). ``ratio_nodes`` [-] replaces the
    engine-on ratios of :func:`ecms.ratio_grid` (``ratio_points``).
    """
    steps = StepCandidateSet(params, cycle, ratio_points, ratio_nodes)
    run = _Run(
        controller, steps, soc_initial, name, soc_final_target, diagnostics, correct_soc, started_s
    )
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps.n_steps, desc=name, unit="step", leave=False)
    while run.running:
        rows = evaluate_candidates(params, steps.demand, run.k, run.soc[run.k], steps.grid)
        run.advance(rows, 0)
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    return run.result()


def run_controllers(
    controllers: list,
    params: PSFHV,
    cycles: list[DriveCycle],
    soc_initial: float,
    *,
    names: list[str] | None = None,
    ratio_points: int = ecms.DEFAULT_RATIO_POINTS,
    replay: bool = True,
) -> list[Result]:
    """:func:`run_controller` of ``controllers[i]`` on ``cycles[i]``, all in lockstep: at
    each step the candidates of every run still going are evaluated in one call (the same
    model and the same decisions, for many short cycles at a fraction of the cost).

    ``replay=False`` skips the forward replay: each Result then has the pass's own status,
    fuel (the sum of the chosen candidates') and SOC (``soc`` column), and
    ``replayed = False`` in its diagnostics."""
    if len(controllers) != len(cycles):
        raise ValueError(f"{len(controllers)} controllers for {len(cycles)} cycles")
    names = names or ["controller"] * len(cycles)
    steps = [StepCandidateSet(params, c, ratio_points) for c in cycles]
    runs = [_Run(c, s, soc_initial, n) for c, s, n in zip(controllers, steps, names)]
    offsets = np.concatenate([[0], np.cumsum([s.n_steps for s in steps])])
    demand = pt.StepDemand(
        **{
            f: np.concatenate([np.asarray(getattr(s.demand, f)) for s in steps])
            for f in pt.StepDemand.__dataclass_fields__
        }
    )
    grid = steps[0].grid if steps else None
    while True:
        going = [i for i, r in enumerate(runs) if r.running]
        if not going:
            break
        index = np.array([offsets[i] + runs[i].k for i in going])
        rows = evaluate_candidates(
            params, demand, index, np.array([runs[i].soc[runs[i].k] for i in going]), grid
        )
        for j, i in enumerate(going):
            runs[i].advance(rows, j)
    return [r.result(replay) for r in runs]
