"""Built-in drive cycles and the CSV loader with its input checks."""

import numpy as np
import pytest

from psfhv_opt.cycles import DriveCycle, builtin_cycles, load_cycle


@pytest.mark.parametrize("name, duration_s, distance_km", [("UDDS", 1369, 11.99),
                                                          ("HWFET", 765, 16.51)])
def test_builtin_cycles_have_the_epa_duration_and_distance(name, duration_s, distance_km):
    cycle = load_cycle(name)
    assert cycle.duration_s == duration_s
    assert cycle.distance_km == pytest.approx(distance_km, abs=0.01)
    assert cycle.speed_mps[0] == 0 and cycle.speed_mps[-1] == 0
    assert load_cycle(name.lower()).distance_km == cycle.distance_km
    assert name in builtin_cycles()


def test_csv_loader_accepts_mps_and_kmh(tmp_path):
    mps = tmp_path / "a.csv"
    mps.write_text("time_s,speed_mps,grade_percent\n0,0,0\n1,2,1\n2,4,1\n")
    kmh = tmp_path / "b.csv"
    kmh.write_text("time_s,speed_kmh\n0,0\n1,7.2\n2,14.4\n")
    a, b = load_cycle(mps), load_cycle(kmh)
    np.testing.assert_allclose(a.speed_mps, b.speed_mps)
    assert a.grade_percent[1] == 1 and b.grade_percent[1] == 0
    assert a.distance_km == pytest.approx((1 + 3) / 1e3)
    np.testing.assert_allclose(a.step_accel_mps2, [2, 2])


@pytest.mark.parametrize("text, match", [
    ("time_s,speed_mps\n0,0\n1,nan\n", "NaN"),
    ("time_s,speed_mps\n0,0\n1,-1\n", "speed must be >= 0"),
    ("time_s,speed_mps\n0,0\n0,1\n", "increase"),
    ("time_s,speed_mps\n0,0\n", "at least two"),
    ("time_s,speed_mps\n0,0\n10,30\n20,60\n30,91\n40,50\n50,0\n", "km/h"),
    ("time_s,speed_mps\n0,0\n1,14\n2,28\n", "km/h"),
    ("time_s,velocity\n0,0\n1,1\n", "speed_mps"),
    ("t,speed_mps\n0,0\n1,1\n", "time_s"),
])
def test_bad_cycles_give_clear_errors(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_cycle(path)


def test_unknown_cycle_name():
    with pytest.raises(ValueError, match="not a built-in cycle"):
        load_cycle("NEDC")


def test_repeat_and_head(udds):
    twice = udds.repeated(2)
    assert twice.duration_s == 2 * udds.duration_s
    assert twice.distance_km == pytest.approx(2 * udds.distance_km)
    head = udds.head(200)
    assert head.duration_s == 200 and head.n_steps == 200
    with pytest.raises(ValueError):
        udds.repeated(0)


def test_direct_construction_validates():
    with pytest.raises(ValueError, match="samples"):
        DriveCycle("x", np.array([0.0, 1.0]), np.array([0.0]), np.zeros(2))
