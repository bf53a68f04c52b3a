"""Design bounds from physics (issue 23 item 2): tooth counts and gear meshes."""

import math

import pytest

from psfhv_opt.codesign.limits import (
    BOX,
    PHYSICAL,
    MeshRules,
    PlanetaryRules,
    classify_active,
    physical_bounds,
)


def test_planetary_ratio_range_follows_the_tooth_limits():
    rules = PlanetaryRules(teeth_min=17, ring_teeth_max=100)
    lo, hi = rules.ratio_range()
    # smallest sun on the largest ring; largest sun leaves two 17-tooth planets
    assert lo == pytest.approx(0.17) and hi == 0.66
    assert PlanetaryRules(teeth_min=20, ring_teeth_max=100).ratio_range() == (0.2, 0.6)


@pytest.mark.parametrize("k", [0.31, 0.37, 0.6464, 0.3232])
def test_tooth_counts_are_buildable_and_near(k):
    rules = PlanetaryRules()
    teeth = rules.tooth_counts(k)
    ok, why = rules.feasible(teeth["z_sun"], teeth["z_planet"])
    assert ok, why
    assert teeth["z_ring"] == teeth["z_sun"] + 2 * teeth["z_planet"] <= rules.ring_teeth_max
    assert (teeth["z_sun"] + teeth["z_ring"]) % rules.planets == 0  # assembly condition
    assert abs(teeth["k_error"]) < 0.01


def test_infeasible_sets_say_why():
    rules = PlanetaryRules()
    assert "below 17" in rules.feasible(16, 30)[1]
    assert "above 100" in rules.feasible(40, 31)[1]
    assert "divisible" in rules.feasible(30, 31)[1]  # 30 + 92 = 122
    # five large planets around a small sun (17 + 63 divisible by 5): neighbours collide
    assert PlanetaryRules(planets=5).feasible(17, 23) == (False, "neighbouring planets collide")


def test_mesh_and_physical_bounds():
    assert MeshRules(pinion_teeth_min=14, wheel_teeth_max=100).ratio_range() == (
        1.0,
        round(100 / 14, 12),
    )
    bounds = physical_bounds()
    assert set(bounds) == {"k1", "k2", "k3", "k_fd", "k_fw"}
    assert bounds["k_fd"] == bounds["k_fw"] == MeshRules().ratio_range()
    assert bounds["k1"] == PlanetaryRules().ratio_range()


def test_active_constraints_are_named_and_classed():
    rows = classify_active(
        {
            "k_fw <= 7.14 (one mesh stage)": (7.142857, 7.142857, PHYSICAL, "largest wheel"),
            "k1 >= 0.31 (box)": (0.31, 0.31, BOX, "the study's box"),
            "top speed >= 200 km/h": (233.0, 200.0, PHYSICAL, "floor"),
        }
    )
    assert [r["constraint"] for r in rows] == ["k_fw <= 7.14 (one mesh stage)", "k1 >= 0.31 (box)"]
    assert [r["class"] for r in rows] == [PHYSICAL, BOX]
    assert not math.isnan(rows[0]["value"])


def test_rotor_rules_put_table_2s_rotor_on_its_burst_margin():
    from psfhv_opt.codesign.limits import RotorRules

    rules = RotorRules()
    paper = rules.geometry(0.054)
    assert paper["speed_max_rpm"] == pytest.approx(60000.0)
    # the centre stress of a solid disc at the tip speed is the allowed stress
    stress = (3.3 / 8.0) * rules.density_kg_m3 * paper["tip_speed_m_s"] ** 2
    assert stress == pytest.approx(rules.stress_allowed_pa, rel=1e-12)
    # a plausible rotor: about 88 mm radius, 14 kg of the 25 kg module
    assert 0.08 < paper["radius_m"] < 0.1 and 10.0 < paper["rotor_mass_kg"] < 25.0
    lo, hi = rules.inertia_range()
    assert rules.geometry(lo)["speed_max_rpm"] == pytest.approx(rules.speed_max_rpm, rel=1e-4)
    assert rules.geometry(hi)["radius_m"] == pytest.approx(rules.radius_max_m, rel=1e-4)
    assert physical_bounds(fields=("flywheel.inertia_kg_m2",)) == {
        "flywheel.inertia_kg_m2": (lo, hi)
    }
