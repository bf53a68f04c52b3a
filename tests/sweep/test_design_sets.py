"""Design sets: grids, Latin hypercube and Sobol samples, their errors, and apply_design."""

import numpy as np
import pytest

from psfhv_opt.params import default_params
from psfhv_opt.sweep import apply_design, grid_designs, sample_designs, study_from_dict


def test_grid_is_full_factorial_and_lhs_is_seeded_and_inside_bounds():
    grid = grid_designs(
        {"k1": [0.3, 0.35, 0.4], "design.k3": [0.33, 0.34], "vehicle.mass_kg": [1e3]}
    )
    assert len(grid) == 3 * 2 * 1
    assert {tuple(sorted(d.items())) for d in grid} == {
        (("k1", a), ("k3", b), ("vehicle.mass_kg", 1e3))
        for a in (0.3, 0.35, 0.4)
        for b in (0.33, 0.34)
    }
    bounds = {"k1": [0.3, 0.4], "k_fw": [5.0, 7.0]}
    a = sample_designs("lhs", 16, bounds, seed=3)
    assert a == sample_designs("lhs", 16, bounds, seed=3)
    assert a != sample_designs("lhs", 16, bounds, seed=4)
    k1 = np.array([d["k1"] for d in a])
    assert np.all((k1 >= 0.3) & (k1 <= 0.4))
    # Latin hypercube: exactly one point in each of the 16 strata of every dimension
    assert sorted(np.floor((k1 - 0.3) / 0.1 * 16).astype(int).clip(0, 15)) == list(range(16))
    sobol = sample_designs("sobol", 8, bounds, seed=1)
    assert len(sobol) == 8 and all(5.0 <= d["k_fw"] <= 7.0 for d in sobol)


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"kind": "grid", "values": {"k9": [1]}}, "no field 'k9'"),
        ({"kind": "grid", "values": {"wheels.size": [1]}}, "unknown section 'wheels'"),
        ({"kind": "grid", "values": {"k1": []}}, "non-empty list"),
        ({"kind": "lhs", "n": 4, "seed": 1, "bounds": {"k1": [0.4, 0.3]}}, "low < high"),
        ({"kind": "sobol", "n": 6, "seed": 1, "bounds": {"k1": [0.3, 0.4]}}, "power-of-two"),
        ({"kind": "lhs", "n": 4, "bounds": {"k1": [0.3, 0.4]}}, "missing key 'seed'"),
        (
            {"kind": "lhs", "n": 4, "seed": 1, "bounds": {"transmission.loss_model": [0, 1]}},
            "not numeric",
        ),
        ({"kind": "cube"}, "kind = 'cube'"),
        ({"kind": "grid", "values": {"k1": [0.3]}, "extra": 1}, "unknown key"),
    ],
)
def test_bad_design_sets_name_the_problem(bad, match, cheap_config):
    data = cheap_config(grid=False)
    data["designs"] = [bad]
    with pytest.raises(ValueError, match=match):
        study_from_dict(data)


def test_apply_design_changes_any_section_and_rejects_singular_lever():
    params = apply_design(default_params(), {"k1": 0.35, "vehicle.mass_kg": 1500.0})
    assert params.design.k1 == 0.35 and params.vehicle.mass_kg == 1500.0
    assert params.design.k2 == default_params().design.k2
    with pytest.raises(ValueError, match="k1"):
        apply_design(default_params(), {"k1": 0.66})
