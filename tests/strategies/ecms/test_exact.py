"""The exact method: stops are reported with where, why and which SOC bound."""

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.strategies import ecms
from psfhv_opt.strategies.ecms.exact import exact_block


def test_a_flywheel_that_would_run_empty_is_a_stop_at_the_lower_bound(params, absurd_launch):
    demand = pt.cycle_demand(params, absurd_launch)
    grid = ecms.ratio_grid(params, 81)
    block = exact_block(params, demand, 0, demand.n_steps, 0.05, np.nan, lambda k, soc: 3.0, grid)
    assert block.stopped_at == 1 and block.soc_bound == -1
    # the only feasible candidates (engine off) would take the SOC below 0: the report
    # gives their SOC range, which lies below 0
    assert "outside [0, 1]" in block.reason and "range -0.0" in block.reason
    assert block.choice[0] >= 0 and (block.choice[1:] == -1).all()


def test_a_shift_limit_too_slow_to_follow_is_named(params, udds):
    slow = params.with_design(dn_max_per_s=0.002)
    demand = pt.cycle_demand(slow, udds.head(200))
    grid = ecms.ratio_grid(slow, 81)
    block = exact_block(slow, demand, 0, demand.n_steps, 0.6, np.nan, lambda k, soc: 3.0, grid)
    assert block.stopped_at > 0 and block.soc_bound == 0
    assert "within the shift limit 0.002" in block.reason
    # the ratios chosen before the stop moved by at most the limit per step
    _, n_ratio, _ = ecms.decode(grid, block.choice[: block.stopped_at])
    assert np.all(np.abs(np.diff(n_ratio[~np.isnan(n_ratio)])) <= 0.002 + 1e-9)
