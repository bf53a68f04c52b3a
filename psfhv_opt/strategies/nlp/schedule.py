"""The problem side of the NLPs on a fixed schedule: the on/off schedule (a strategy's
Result), the mode of each of its steps, and the flywheel's regenerated share it used.

Used by the fixed-design NLP (:mod:`~.solve`) and the co-design NLP
(:mod:`psfhv_opt.codesign.problem`), so that both read a schedule the same way.
"""

from __future__ import annotations

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result, Status, summarize
from psfhv_opt.strategies.nlp.modes import schedule_modes
from psfhv_opt.strategies.registry import run_strategy, strategy_names

__all__ = [
    "SCHEDULES",
    "SCHEDULE_USABLE",
    "schedule_result",
    "schedule_steps",
    "regen_from_result",
    "failed_schedule",
]

#: Strategies that can supply the on/off schedule by name (their capability
#: ``provides_schedule``, :mod:`psfhv_opt.strategies.registry`).
SCHEDULES = strategy_names(provides_schedule=True)

# DP reports a missed terminal window as its own status; its decisions are still a valid
# schedule, and the NLP then enforces soc_final itself.
SCHEDULE_USABLE = ("ok", "soc_window_missed")


def schedule_result(params, cycle, soc_initial, schedule, schedule_options, progress) -> Result:
    """The schedule's Result: ``schedule`` itself, or the run of the strategy it names."""
    if isinstance(schedule, Result):
        return schedule
    if schedule not in SCHEDULES:
        raise ValueError(
            f"schedule = {schedule!r}: allowed values are {', '.join(SCHEDULES)} or a Result"
        )
    return run_strategy(
        schedule, params, cycle, soc_initial, progress=progress, **(schedule_options or {})
    )


def schedule_steps(frame) -> tuple[np.ndarray, np.ndarray]:
    """(mode name per step, flywheel held per step) of a schedule's timeseries.

    Engine-on steps with carrier 2 at rest are the held mode (the flywheel brake's, or a
    free flywheel that stays at rest); engine-on steps that start a free flywheel from
    rest are the ``release`` mode (the replay's start from rest).
    """
    held = frame["mode"].to_numpy() == pt.Mode.ENGINE_DRIVE_HELD
    engine_on = frame["engine_on"].to_numpy(bool)
    from_rest = engine_on & ~held & (frame["soc"].to_numpy(float) <= pt.SOC_REST)
    return schedule_modes(engine_on, held, from_rest), held


def regen_from_result(params: PSFHV, frame, demand: pt.StepDemand) -> np.ndarray:
    """The flywheel's share [-] of each engine-off braking step, read back from a Result."""
    if "regen_fraction" in frame:
        return np.clip(frame["regen_fraction"].to_numpy(float), 0.0, 1.0)
    tau_demand = pt.ring_torque_demand_nm(params, demand.torque_c3_nm)
    braking = tau_demand < 0
    share = np.ones(demand.n_steps)
    tau = frame["tau_nm"].to_numpy(float)
    share[braking] = tau[braking] / tau_demand[braking]
    return np.clip(share, 0.0, 1.0)


def failed_schedule(
    params: PSFHV, cycle: DriveCycle, base: Result, source: str, start: float, strategy: str = "nlp"
) -> Result:
    """The Result of ``strategy`` when its schedule from ``source`` failed: the schedule's
    run, under its status (``error`` if that was ``ok``); ``start`` is the
    ``time.perf_counter()`` reading its ``wall_s`` counts from."""
    status = Status(base.summary.get("status", Status.ERROR))
    return Result(
        base.timeseries,
        summarize(
            params,
            base.timeseries,
            cycle=cycle.name,
            strategy=strategy,
            status=Status.ERROR if status is Status.OK else status,
            message=f"on/off schedule from {source} failed: {base.summary.get('message', '')}",
            started_s=start,
            diagnostics={"ipopt_status": "not_run", "iterations": 0, "nlp_schedule": source},
        ),
    )
