"""Road load against a hand calculation."""

import math

import pytest

from psfhv_opt.components import road_load
from psfhv_opt.params import GRAVITY_M_S2, Vehicle


def test_road_load_against_a_hand_calculation():
    vehicle = Vehicle(
        mass_kg=1500.0,
        drag_coefficient=0.3,
        frontal_area_m2=2.0,
        rolling_coefficient=0.01,
        air_density_kg_m3=1.2,
    )
    v, a, grade_pct = 20.0, 0.5, 5.0
    theta = math.atan(0.05)
    expected = (
        1500 * 0.5
        + 0.01 * 1500 * GRAVITY_M_S2 * math.cos(theta)
        + 0.5 * 1.2 * 0.3 * 2.0 * 400
        + 1500 * GRAVITY_M_S2 * math.sin(theta)
    )
    force = road_load.tractive_force_n(vehicle, v, a, road_load.grade_angle_rad(grade_pct))
    assert float(force) == pytest.approx(expected, rel=1e-12)
    # at rest on the level there is no rolling resistance and no drag
    assert float(road_load.tractive_force_n(vehicle, 0.0, 0.0, 0.0)) == 0.0
