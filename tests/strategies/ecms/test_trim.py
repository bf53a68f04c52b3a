"""The regeneration trim: lands the final SOC, costs no fuel, reports its cut."""

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.strategies import ecms
from psfhv_opt.strategies.ecms.trim import trim_regen


def test_regen_trim_lands_the_final_soc(params, hwfet):
    """HWFET from 63 %: no s lands within 0.1 %-points; the trim of the last braking
    steps does, and costs no fuel beyond the untrimmed pass (energy goes to the brakes)."""
    result = ecms.solve(params, hwfet, 0.63)
    summary = result.summary
    assert summary["status"] == "ok", summary["message"]
    assert summary["diagnostics"]["regen_trim_steps"] > 0
    assert summary["diagnostics"]["soc_final_untrimmed"] - 0.63 > 1e-3
    assert abs(summary["soc_final"] - 0.63) <= 1e-3
    untrimmed = ecms.solve(
        params, hwfet, 0.63, equivalence_factor=summary["diagnostics"]["equivalence_factor"]
    )
    assert untrimmed.summary["soc_final"] == pytest.approx(
        summary["diagnostics"]["soc_final_untrimmed"], abs=1e-9
    )
    assert summary["fuel_g"] == pytest.approx(untrimmed.summary["fuel_g"], rel=1e-9)
    assert summary["energy_mj"]["brake_heat"] > untrimmed.summary["energy_mj"]["brake_heat"]


def test_the_cut_touches_only_the_last_braking_steps(params, hwfet):
    demand = pt.cycle_demand(params, hwfet)
    grid = ecms.ratio_grid(params, ecms.DEFAULT_RATIO_POINTS)
    chosen = ecms.run_pass(params, demand, 0.63, 2.95, grid)
    assert chosen.ok and chosen.soc_final > 0.63 + 1e-3
    trim = trim_regen(params, demand, chosen, 0.63, 1e-3)
    assert trim is not None
    assert abs(trim.soc[-1] - 0.63) <= 1e-3
    _, _, regen = chosen.decisions()
    changed = np.flatnonzero(trim.regen != regen)
    np.testing.assert_array_equal(changed, trim.steps)
    assert np.all(np.asarray(demand.torque_c3_nm)[changed] < 0)  # braking steps only
    assert np.all(trim.regen[changed] < regen[changed])
    # the whole steps of the cut are the last braking steps with regeneration
    engine_on, _, _ = chosen.decisions()
    braking = np.flatnonzero(~engine_on & (np.asarray(demand.torque_c3_nm) < 0) & (regen > 0))
    whole = int(np.floor(trim.depth_steps))
    np.testing.assert_array_equal(trim.steps[-whole:], braking[-whole:])


def test_no_braking_step_no_trim(params, flat_cycle):
    cycle = flat_cycle("cruise", 60 / 3.6, 60)
    demand = pt.cycle_demand(params, cycle)
    chosen = ecms.run_pass(params, demand, 0.6, 2.0, ecms.ratio_grid(params, 41))
    assert chosen.ok
    assert trim_regen(params, demand, chosen, 0.5, 1e-3) is None
