"""The dead-end map: which (speed, acceleration, SOC) states no candidate can serve."""

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.simulation import SOC_TOL
from psfhv_opt.strategies import launch_reserve_ecms as lr
from psfhv_opt.strategies.controlled import Candidates, StepState
from psfhv_opt.strategies.dead_ends import dead_end_map
from psfhv_opt.strategies.ecms.candidates import evaluate_candidates, ratio_grid


@pytest.fixture(scope="module")
def dmap(params):
    return dead_end_map(params)


def test_the_map_is_the_candidate_set_at_its_nodes(params, dmap):
    """At sampled nodes the map says live exactly where some candidate is admissible."""
    rng = np.random.default_rng(7)
    grid = ratio_grid(params, 81)
    for _ in range(40):
        i, j = rng.integers(dmap.speeds_mps.size), rng.integers(dmap.accels_mps2.size)
        s = rng.integers(dmap.socs.size, size=8)
        v0, a = dmap.speeds_mps[i], dmap.accels_mps2[j]
        v1 = max(v0 + a, 0.0)
        demand = pt.wheel_demand(params, np.array([0.5 * (v0 + v1)]), np.array([v1 - v0]), 0.0, 1.0)
        soc = dmap.socs[s]
        rows = evaluate_candidates(params, demand, np.zeros(s.size, dtype=int), soc, grid)
        nxt = soc[:, None] + rows["soc_rate_per_s"]
        live = (rows["feasible"] & (nxt >= -SOC_TOL) & (nxt <= 1 + SOC_TOL)).any(axis=1)
        np.testing.assert_array_equal(dmap.live_table[i, j, s], live)


def test_dead_ends_are_a_band_not_only_a_floor(params, dmap):
    """Paper's design, 72 km/h at 1.5 m/s^2: SOC 0.065 is a dead end, between the held mode
    (an empty flywheel: the engine drives alone) and a flywheel fast enough to help."""
    at = lambda soc: bool(dmap.live_at(72 / 3.6, 1.5, np.array([soc]))[0])  # noqa: E731
    assert not at(0.065) and at(0.0) and at(0.3)
    assert dmap.floor_soc(72 / 3.6, 1.5) == pytest.approx(0.0675)
    # brisk accelerations at speed need a charged flywheel; cruising needs nothing
    assert dmap.floor_soc(132 / 3.6, 1.5) > 0.02
    assert dmap.floor_soc(132 / 3.6, 0.0) == 0.0
    # the look-ahead checks the present acceleration (grade included) and a cruise
    live = dmap.live(72 / 3.6, 1.5, 0.0, np.array([0.065, 0.2]))
    assert list(live) == [False, True]
    assert dmap.live(72 / 3.6, 0.0, 0.0, np.array([0.065]))[0]
    assert not dmap.live(72 / 3.6, 0.0, 15.3, np.array([0.065]))[0]  # 9.81 sin(atan .153) = 1.5


def _candidates(soc_next, fuel_w, storage_w):
    n = len(soc_next)
    return Candidates(
        column=np.arange(n),
        mode=np.array(["engine_on"] * n),
        n_ratio=np.full(n, 1.0),
        regen_fraction=np.ones(n),
        fuel_g=np.asarray(fuel_w) / 43e3,
        pwr_fuel_w=np.asarray(fuel_w, float),
        pwr_storage_w=np.asarray(storage_w, float),
        soc_next=np.asarray(soc_next, float),
    )


def test_the_law_keeps_its_next_state_live_before_anything_else(params):
    controller = lr.ReserveController(params, lr.law_for(params))
    state = StepState(
        step=0,
        time_s=0.0,
        dt_s=1.0,
        speed_mps=71.25 / 3.6,
        accel_mps2=1.5,
        grade_percent=0.0,
        pwr_wheel_w=6e4,
        soc=0.07,
        n_prev=1.0,
    )
    # the cheapest candidate lands in the dead band; a dearer one stays live
    assert controller.choose(state, _candidates([0.065, 0.069], [1e4, 3e4], [0.0, 0.0])) == 1
    assert controller.live_released == 0
    # nothing live: the rule is released (counted) and the cheapest wins
    assert controller.choose(state, _candidates([0.065, 0.066], [1e4, 3e4], [0.0, 0.0])) == 0
    assert controller.live_released == 1
