"""The fast method: the exact method's decisions from fewer model calls, warm between passes."""

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.strategies import ecms


def test_fast_and_exact_methods_choose_the_same(params, udds):
    cycle = udds.head(240)
    fast = ecms.solve(params, cycle, 0.7, equivalence_factor=3.2, method="fast")
    exact = ecms.solve(params, cycle, 0.7, equivalence_factor=3.2, method="exact")
    for column in ("engine_on", "n_ratio", "tau_nm"):
        np.testing.assert_allclose(
            fast.timeseries[column].to_numpy(float),
            exact.timeseries[column].to_numpy(float),
            rtol=1e-9,
            atol=1e-9,
        )
    assert fast.summary["fuel_g"] == pytest.approx(exact.summary["fuel_g"], rel=1e-9)


def test_a_warm_cache_changes_no_decision(params, udds):
    """A second pass at another s starts from the first pass's trajectory and settled
    tables; its decisions are those of a cold pass (and of the exact method)."""
    demand = pt.cycle_demand(params, udds.head(300))
    grid = ecms.ratio_grid(params, 41)
    cache = ecms.PassCache()
    ecms.run_pass(params, demand, 0.6, 3.0, grid, cache=cache)
    cold_count = cache.linearisations
    assert cache.trajectory is not None and cache.tables and cold_count > 0
    warm = ecms.run_pass(params, demand, 0.6, 3.1, grid, cache=cache)
    assert cache.reused_tables > 0
    cold = ecms.run_pass(params, demand, 0.6, 3.1, grid)
    exact = ecms.run_pass(params, demand, 0.6, 3.1, grid, method="exact")
    assert warm.ok and cold.ok and exact.ok
    np.testing.assert_array_equal(warm.choice, cold.choice)
    np.testing.assert_array_equal(warm.choice, exact.choice)
    np.testing.assert_allclose(warm.soc, exact.soc, rtol=0, atol=1e-10)
