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
    for kwargs, match in (({"seed": -1}, "seed"), ({"seed": 1, "legs": 0}, "legs"),
                          ({"seed": 1, "ranges": {"peak": (1, 2)}}, "allowed keys"),
                          ({"seed": 1, "ranges": {"accel_mps2": (0.0, 1.0)}}, "low end"),
                          ({"seed": 1, "ranges": {"cruise_s": (5.0, 1.0)}}, "low <= high")):
        with pytest.raises(ValueError, match=match):
            stop_and_go(**kwargs)
