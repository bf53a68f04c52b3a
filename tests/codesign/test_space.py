"""The design vector: order, bounds, the map to a parameter set."""

import numpy as np
import pytest

from psfhv_opt.codesign.space import DESIGN_FIELDS, DesignSpace, design_values, with_values


def test_fields_are_put_in_canonical_order_with_their_bounds(params):
    space = DesignSpace(params, ("k_fd", "k1"), [2.0, 0.3], [2.5, 0.4])
    assert space.fields == ("k1", "k_fd")
    np.testing.assert_array_equal(space.lower, [0.3, 2.0])
    np.testing.assert_array_equal(space.upper, [0.4, 2.5])
    np.testing.assert_array_equal(space.reference, [0.37, 2.22])


def test_values_and_params_round_trip(params):
    theta = np.array([0.35, 0.65, 0.34, 2.4, 6.1, 0.05])
    changed = with_values(params, DESIGN_FIELDS, theta)
    np.testing.assert_array_equal(design_values(changed), theta)
    assert changed.flywheel.inertia_kg_m2 == 0.05
    assert changed.vehicle == params.vehicle  # nothing else moves


def test_bad_spaces_and_starts_raise(params):
    with pytest.raises(ValueError, match="design fields"):
        DesignSpace(params, ("k4",), [0.1], [0.2])
    with pytest.raises(ValueError, match="low < high"):
        DesignSpace(params, ("k1",), [0.4], [0.3])
    with pytest.raises(ValueError, match="repeat"):
        DesignSpace(params, ("k1", "k1"), [0.3, 0.3], [0.4, 0.4])
    space = DesignSpace(params, ("k1", "k3"), [0.3, 0.2], [0.4, 0.4])
    with pytest.raises(ValueError, match="outside its bounds"):
        space.check_start(params.with_design(k1=0.45), "high k1")
    with pytest.raises(ValueError, match="lever screen"):
        space.check_start(params.with_design(k3=0.3), "N_en below n_min")
    np.testing.assert_array_equal(space.check_start(params, "paper"), [0.37, 0.33])
