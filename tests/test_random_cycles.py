"""random_cycles.stop_and_go: seeded, within its ranges, trapezoids from rest to rest."""

import numpy as np
import pytest

from psfhv_opt.random_cycles import DEFAULT_RANGES, stop_and_go


def test_the_same_seed_gives_the_same_cycle_and_another_seed_another():
    a, b, c = stop_and_go(7), stop_and_go(7), stop_and_go(8)
    np.testing.assert_array_equal(a.speed_mps, b.speed_mps)
    assert a.speed_mps.shape != c.speed_mps.shape or np.any(a.speed_mps != c.speed_mps)


@pytest.mark.parametrize("seed", range(20))
def test_legs_respect_the_ranges_and_start_and_end_at_rest(seed):
    cycle = stop_and_go(seed, legs=4)
    v, dt = cycle.speed_mps, cycle.dt_s
    assert v[0] == 0.0 and v[-1] == 0.0 and np.all(dt == 1.0)
    accel = np.diff(v)
    lo_kmh, hi_kmh = DEFAULT_RANGES["peak_kmh"]
    assert v.max() <= hi_kmh / 3.6 + 1e-9
    assert accel.max() <= DEFAULT_RANGES["accel_mps2"][1] + 1e-9
    assert -accel.min() <= DEFAULT_RANGES["decel_mps2"][1] + 1e-9
    # four legs: four launches from rest
    launches = np.count_nonzero((v[:-1] == 0.0) & (v[1:] > 0.0))
    assert launches == 4


def test_ranges_can_be_narrowed_and_bad_input_is_one_line():
    cycle = stop_and_go(3, legs=2, ranges={"peak_kmh": (40.0, 40.0), "cruise_s": (10.0, 10.0)})
    assert cycle.speed_mps.max() == pytest.approx(40.0 / 3.6)
    for kwargs, match in (
        ({"seed": -1}, "seed"),
        ({"seed": 1, "legs": 0}, "legs"),
        ({"seed": 1, "ranges": {"peak": (1, 2)}}, "allowed keys"),
        ({"seed": 1, "ranges": {"accel_mps2": (0.0, 1.0)}}, "low end"),
        ({"seed": 1, "ranges": {"cruise_s": (5.0, 1.0)}}, "low <= high"),
    ):
        with pytest.raises(ValueError, match=match):
            stop_and_go(**kwargs)


# -- creeping: creep, short stops and grades ------------------------------------------------

from psfhv_opt.random_cycles import CREEP_RANGES, creeping  # noqa: E402


@pytest.mark.parametrize("seed", range(30))
def test_creeping_cycles_creep_stop_and_climb_within_their_ranges(seed):
    cycle = creeping(seed, duration_s=120.0)
    v_kmh, dt = cycle.speed_mps * 3.6, cycle.dt_s
    assert v_kmh[0] == 0.0 and v_kmh[-1] == 0.0 and np.all(dt == 1.0)
    assert cycle.duration_s >= 120.0
    creep = (v_kmh > 0.0) & (v_kmh < 3.0)
    assert creep.sum() >= 3  # the first segment creeps
    assert v_kmh.max() <= CREEP_RANGES["peak_kmh"][1] + 1e-9
    accel = np.diff(cycle.speed_mps)
    assert accel.max() <= CREEP_RANGES["accel_mps2"][1] + 1e-9
    assert -accel.min() <= CREEP_RANGES["decel_mps2"][1] + 1e-9
    lo, hi = CREEP_RANGES["grade_percent"]
    assert np.all((cycle.grade_percent >= lo) & (cycle.grade_percent <= hi))


def test_creeping_cycles_together_have_every_feature_and_repeat_by_seed():
    cycles = [creeping(seed) for seed in range(20)]
    np.testing.assert_array_equal(creeping(3).speed_mps, cycles[3].speed_mps)
    np.testing.assert_array_equal(creeping(3).grade_percent, cycles[3].grade_percent)
    assert not np.array_equal(cycles[3].speed_mps[:50], cycles[4].speed_mps[:50])
    # short stops inside the cycle (not only its ends), creep reached from a drive, grades
    # of both signs
    inner_stops = sum(np.count_nonzero(c.speed_mps[1:-1] == 0.0) > 0 for c in cycles)
    braked_to_creep = 0
    for c in cycles:
        v = c.speed_mps * 3.6
        braked_to_creep += any(
            v[k] > 8.0 and 0.0 < v[k + j] < 3.0
            for k in range(v.size - 30)
            for j in range(1, 30)
            if np.all(np.diff(v[k : k + j + 1]) <= 0)
        )
    assert inner_stops >= 10 and braked_to_creep >= 5
    grades = np.concatenate([c.grade_percent for c in cycles])
    assert grades.min() < -2.0 and grades.max() > 2.0


def test_creeping_bad_input_is_one_line():
    for kwargs, match in (
        ({"seed": -2}, "seed"),
        ({"seed": 1, "duration_s": 5.0}, "duration_s"),
        ({"seed": 1, "ranges": {"creep": (1, 2)}}, "allowed keys"),
        ({"seed": 1, "ranges": {"creep_kmh": (0.5, 3.5)}}, r"\(0, 3\)"),
        ({"seed": 1, "ranges": {"grade_percent": (-40.0, 1.0)}}, "-30"),
        ({"seed": 1, "ranges": {"stop_s": (4.0, 1.0)}}, "low <= high"),
    ):
        with pytest.raises(ValueError, match=match):
            creeping(**kwargs)


# -- transient: hard launches and a speed that keeps changing ----------------------------

from psfhv_opt.random_cycles import TRANSIENT_BAND, TRANSIENT_RANGES, transient  # noqa: E402


@pytest.mark.parametrize("seed", range(10))
def test_transient_trips_launch_hard_and_keep_changing_speed(seed):
    cycle = transient(seed, trips=3)
    v = cycle.speed_mps
    accel = np.diff(v)
    assert v[0] == 0.0 and v[-1] == 0.0 and np.all(v >= 0.0)
    assert np.count_nonzero((v[:-1] == 0.0) & (v[1:] > 0.0)) == 3
    assert accel.max() <= max(TRANSIENT_RANGES["launch_mps2"][1], 0.8) + 1e-9
    assert -accel.min() <= max(TRANSIENT_RANGES["decel_mps2"][1], 0.8) + 1e-9
    assert v.max() <= TRANSIENT_BAND[1] * TRANSIENT_RANGES["launch_kmh"][1] / 3.6 + 1e-9
    # while it drives the acceleration changes sign: transients, not a cruise
    moving = accel[(v[:-1] > 1.0) & (v[1:] > 1.0)]
    assert np.count_nonzero(moving > 0.05) > 5 and np.count_nonzero(moving < -0.05) > 5
    np.testing.assert_array_equal(v, transient(seed, trips=3).speed_mps)


def test_transient_bad_input_is_one_line():
    for kwargs, match in (
        ({"seed": -1}, "seed"),
        ({"seed": 1, "trips": 0}, "trips"),
        ({"seed": 1, "ranges": {"peak": (1, 2)}}, "allowed keys"),
        ({"seed": 1, "ranges": {"launch_mps2": (0.0, 1.0)}}, "low end"),
    ):
        with pytest.raises(ValueError, match=match):
            transient(**kwargs)
