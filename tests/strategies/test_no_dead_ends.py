"""Property: launch-reserve ECMS never stops where DP can go on from the same SOC, on 200
seeded random cycles with creeping (0 < v < 3 km/h), short stops and grades.

Short cycles (60 s) and DP on a coarse grid (only where the law stops, which is where the
test could fail), the law in lockstep over all cycles (:func:`run_controllers`)."""

import numpy as np
import pytest

from psfhv_opt.random_cycles import creeping
from psfhv_opt.strategies import dp, launch_reserve_ecms as lr
from psfhv_opt.strategies.controlled import run_controllers

SEEDS = range(200)
#: Initial SOCs, one per seed in turn: an empty flywheel, low, middle and full.
SOCS = (0.0, 0.03, 0.1, 0.3, 0.6, 0.9)
DURATION_S = 60.0
DP_FEASIBLE = ("ok", "soc_window_missed")  # DP follows the cycle (it may miss its window)


def _check_no_dead_end(params, seeds) -> tuple[int, int]:
    """Run the law on the creeping cycles of ``seeds``; assert it stops nowhere DP goes on.
    Returns (runs, runs that empty the flywheel)."""
    cycles = {seed: creeping(seed, duration_s=DURATION_S) for seed in seeds}
    creeps = [
        np.count_nonzero((c.speed_mps > 0) & (c.speed_mps < 3 / 3.6)) for c in cycles.values()
    ]
    assert min(creeps) > 0  # every cycle creeps
    law = lr.law_for(params)
    violations, runs, held = [], 0, 0
    for soc in SOCS:
        soc_seeds = [s for s in seeds if SOCS[s % len(SOCS)] == soc]
        controllers = [lr.ReserveController(params, law) for _ in soc_seeds]
        results = run_controllers(
            controllers, params, [cycles[s] for s in soc_seeds], soc, replay=False
        )
        for seed, result in zip(soc_seeds, results):
            runs += 1
            s = {**result.summary, **result.summary["diagnostics"]}
            held += s["soc_min"] <= 1e-9  # runs that empty the flywheel (the held mode)
            if s["status"] == "ok":
                assert -1e-9 <= s["soc_min"] and s["soc_max"] <= 1 + 1e-9
                continue
            reference = dp.solve(
                params, cycles[seed], soc, soc_grid=101, ratio_grid=21, workers=1
            ).summary
            if reference["status"] in DP_FEASIBLE:
                violations.append((seed, soc, s["message"]))
    assert violations == []
    return runs, held


def test_launch_reserve_ecms_has_no_dead_end_on_20_creeping_cycles(params):
    """The quick version (default suite): seeds 0-19."""
    runs, held = _check_no_dead_end(params, range(20))
    assert runs == 20
    assert held >= 2  # the runs reach an empty flywheel: the states where dead ends lie


def test_launch_reserve_ecms_has_no_dead_end_on_200_creeping_cycles(params):
    """The issue's property (an integration test, tests/conftest.py)."""
    runs, held = _check_no_dead_end(params, SEEDS)
    assert runs == 200
    assert held >= 20


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        "UDDS",
        "HWFET",
        "WLTC3b",
        "NEDC",
        "RW_TSDC_42648",
        "RW_CMAP_URBAN",
        "RW_CMAP_SUBURBAN",
        "RW_CMAP_MOTORWAY",
    ],
)
def test_no_dead_end_on_the_standard_cycles_and_the_real_world_logs(params, name):
    from psfhv_opt.cycles import load_cycle

    result = lr.solve(params, load_cycle(name), 0.6)
    assert result.summary["status"] == "ok", result.summary["message"]
