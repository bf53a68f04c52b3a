"""Acceptance of the held mode (issue 17): the acceleration run's own traces are followed
by the cycle model's strategies; hard launches and US06 run or name the physical limit;
the invariants hold in the new mode.

The acceleration traces are one-way (rest to 100 km/h): the engine cannot restore a
flywheel SOC while accelerating at full power, so the final SOC is not held to the
initial one. ECMS runs at a fixed equivalence factor (docs/ecms.md E8); DP has a free
final SOC (its window is all of [0, 1]), and for DP <= ECMS it gets ECMS's final SOC.
"""

import numpy as np
import pytest

from psfhv_opt import performance
from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle, load_cycle
from psfhv_opt.strategies import dp, ecms

ECMS_FACTOR = 2.5  # near the tuned UDDS/HWFET factors (docs/ecms.md, Table 3)
SLOWDOWN = 1.1  # the trace in time, stretched by 10 %


def acceleration_trace(params, soc_initial: float, stretch: float = SLOWDOWN) -> DriveCycle:
    """The acceleration run's 0-100 km/h speed trace from ``soc_initial``, its time
    stretched by ``stretch`` and sampled at 1 s (up to the last whole second)."""
    run = performance.acceleration_run(params, soc_initial, speed_final_kmh=100.0)
    frame = run.timeseries
    time_s = frame["time_s"].to_numpy() * stretch
    grid = np.arange(0.0, np.floor(time_s[-1]) + 1.0)
    speed = np.interp(grid, time_s, frame["speed_mps"].to_numpy())
    return DriveCycle(f"acceleration from SOC {soc_initial:g}", grid, speed, np.zeros(grid.size))


def hard_launch_cycle(
    accels_mps2=(3.0, 2.75, 2.5),
    top_kmh: float = 120.0,
    cruise_s: int = 10,
    brake_mps2: float = 2.5,
    stop_s: int = 10,
) -> DriveCycle:
    """Launches from rest at 2.5-3 m/s^2 to 120 km/h (issue 17), each followed by a
    cruise, a stop at 2.5 m/s^2 and a rest; 1 s samples."""
    speed = [0.0]
    top = top_kmh / 3.6
    for accel in accels_mps2:
        while speed[-1] < top:
            speed.append(min(speed[-1] + accel, top))
        speed += [top] * cruise_s
        while speed[-1] > 0.0:
            speed.append(max(speed[-1] - brake_mps2, 0.0))
        speed += [0.0] * stop_s
    time_s = np.arange(len(speed), dtype=float)
    return DriveCycle("hard launches", time_s, np.array(speed), np.zeros(time_s.size))


def closure(result) -> float:
    """The energy balance's residual over the energy supplied (fuel and flywheel) [-]."""
    energy = result.summary["energy_mj"]
    return abs(energy["closure_residual"]) / (energy["fuel"] + max(-energy["flywheel_delta"], 0.0))


@pytest.fixture(scope="module")
def traces(params):
    return {soc: acceleration_trace(params, soc) for soc in (0.0, 0.5)}


@pytest.fixture(scope="module")
def ecms_on_traces(params, traces):
    return {
        soc: ecms.solve(params, cycle, soc, equivalence_factor=ECMS_FACTOR)
        for soc, cycle in traces.items()
    }


def test_the_traces_are_the_acceleration_runs(params, traces):
    for soc, cycle in traces.items():
        assert cycle.speed_mps[0] == 0.0 and 90.0 < cycle.speed_mps[-1] * 3.6 < 100.0
        run = performance.acceleration_run(params, soc, speed_final_kmh=100.0)
        assert cycle.time_s[-1] <= SLOWDOWN * run.summary["t_0_100_s"]


@pytest.mark.parametrize("soc", [0.0, 0.5])
def test_ecms_follows_the_acceleration_trace(ecms_on_traces, soc):
    """Before the held mode ECMS stopped at t = 3 s (SOC 0) and ran the flywheel empty at
    t = 4 s (SOC 0.5, 69 km/h); now it follows the trace to its end, in the held mode
    once the flywheel is empty, and the energy balance closes with the brake's loss."""
    result = ecms_on_traces[soc]
    assert result.summary["status"] == "ok", result.summary["message"]
    frame = result.timeseries
    held = frame["mode"] == pt.Mode.ENGINE_DRIVE_HELD
    assert held.iloc[-3:].all()
    assert closure(result) < 0.005
    if soc > 0:
        # the flywheel drives first, then is braked to rest and held
        assert frame["mode"].iloc[0] in (pt.Mode.FLYWHEEL_DRIVE, pt.Mode.ASSIST)
        assert result.summary["energy_mj"]["flywheel_brake"] > 0
        assert frame["soc_end"].iloc[-1] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("soc", [0.0, 0.5])
def test_dp_follows_the_acceleration_trace_and_is_no_worse_than_ecms(
    params, traces, ecms_on_traces, soc
):
    """DP with a free final SOC follows the trace (before the held mode it was infeasible
    at t = 1 s from SOC 0); at ECMS's final SOC its fuel is ECMS's or less, within the 1 %
    that separates their ratio grids (DP 101 uniform ratios, ECMS 81 + 16 near N_en; the
    same 23 held engine speeds)."""
    grids = {"soc_grid": 601, "ratio_grid": 51}
    free = dp.solve(params, traces[soc], soc, soc_final=0.5, soc_final_tol=0.5, **grids)
    assert free.summary["status"] == "ok", free.summary["message"]
    assert (free.timeseries["mode"] == pt.Mode.ENGINE_DRIVE_HELD).iloc[-3:].all()
    assert closure(free) < 0.005
    base = ecms_on_traces[soc]
    at_ecms = dp.solve(params, traces[soc], soc, soc_final=base.summary["soc_final"], **grids)
    assert at_ecms.summary["status"] == "ok", at_ecms.summary["message"]
    assert at_ecms.summary["fuel_g"] <= 1.01 * base.summary["fuel_g"]


@pytest.mark.parametrize(
    "name, step, where",
    [
        ("hard launches", 6, "step 6 (t = 6 s, v = 70.2 km/h)"),
        ("US06", 573, "step 573 (t = 573 s, v = 50.8 km/h)"),
    ],
)
def test_the_first_step_no_mode_can_follow(params, name, step, where):
    """From SOC 0.6, DP (the optimum over every mode, free final SOC) follows the cycle's
    first ``step`` steps and not one more: the first step no mode can follow. Hard
    launches: 3 m/s^2 at 70 km/h needs more than the engine gives through the lever once
    the flywheel has given its 0.6. US06: the launch at 50.8 km/h and 3.0 m/s^2 after the
    stop-and-go section, which leaves no way to arrive with the flywheel's share. ECMS
    stops at that same step and says why."""
    cycle = hard_launch_cycle() if name == "hard launches" else load_cycle("US06")
    grids = {"soc_grid": 151, "ratio_grid": 21, "soc_final": 0.5, "soc_final_tol": 0.5}

    def head(n):
        return DriveCycle(
            name, cycle.time_s[: n + 1], cycle.speed_mps[: n + 1], cycle.grade_percent[: n + 1]
        )

    assert dp.solve(params, head(step), 0.6, **grids).summary["status"] == "ok"
    assert dp.solve(params, head(step + 1), 0.6, **grids).summary["status"] == "infeasible"
    result = ecms.solve(params, cycle, 0.6, equivalence_factor=ECMS_FACTOR)
    assert result.summary["message"].startswith(where)


@pytest.mark.parametrize("name", ["hard launches", "US06"])
def test_ecms_runs_or_names_the_physical_limit(params, name):
    """A hard-launch cycle and US06 from SOC 0.6: the pass runs, or stops at a step with
    the physical reason of every mode (engine torque beyond WOT through the lever, the
    flywheel's energy, the flywheel brake)."""
    cycle = hard_launch_cycle() if name == "hard launches" else load_cycle("US06")
    result = ecms.solve(params, cycle, 0.6, equivalence_factor=ECMS_FACTOR)
    status, message = result.summary["status"], result.summary["message"]
    assert status in ("ok", "infeasible")
    if status == "infeasible":
        assert "flywheel held" in message
        assert "exceeds WOT" in message or "SOC outside [0, 1]" in message
    assert closure(result) < 0.005


@pytest.mark.parametrize("soc", [0.0, 0.5])
def test_nlp_follows_the_held_schedule(params, traces, ecms_on_traces, soc):
    """The NLP's third mode: on ECMS's schedule the held steps end at SOC 0 (from 0.5 the
    first held step is entered through the flywheel brake, explicit Euler), the replay
    runs, and the fuel is ECMS's within the cost of the NLP's margins (0.5 N m below WOT
    on a launch that runs at WOT: +0.3 % from SOC 0)."""
    from psfhv_opt.strategies.nlp import solve

    base = ecms_on_traces[soc]
    result = solve(params, traces[soc], soc, schedule=base, soc_final=base.summary["soc_final"])
    assert result.summary["status"] == "ok", result.summary["message"]
    frame = result.timeseries
    assert (frame["mode"] == pt.Mode.ENGINE_DRIVE_HELD).sum() == (
        base.timeseries["mode"] == pt.Mode.ENGINE_DRIVE_HELD
    ).sum()
    assert frame["soc_end"].iloc[-1] == pytest.approx(0.0, abs=1e-9)
    assert result.summary["fuel_g"] <= 1.005 * base.summary["fuel_g"]
    assert closure(result) < 0.005
