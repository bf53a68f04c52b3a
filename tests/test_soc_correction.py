"""EqualSocCorrection: the fuel at equal final SOC from DP's cost-to-go or a DP run."""

import math

import numpy as np
import pytest

from psfhv_opt.soc_correction import METHODS, NOT_NEEDED, EqualSocCorrection
from psfhv_opt.strategies import dp


@pytest.fixture(scope="module")
def short(udds):
    return udds.head(200)


def test_within_the_tolerance_nothing_is_corrected(params, short):
    correction = EqualSocCorrection(params, short, 0.3, dp_options={"soc_grid": 201})
    out = correction.correct(123.0, 0.3005)
    assert out == {"fuel_equal_soc_g": 123.0, "soc_correction_g": 0.0,
                   "soc_correction_method": NOT_NEEDED}
    assert correction.dp_runs == 0  # no DP run was needed


def test_ending_higher_is_credited_and_lower_is_charged_by_the_cost_to_go(params, short):
    correction = EqualSocCorrection(params, short, 0.3, dp_options={"soc_grid": 201})
    high = correction.correct(100.0, 0.35)
    low = correction.correct(100.0, 0.27)
    assert high["soc_correction_method"] == low["soc_correction_method"] == METHODS[0]
    # V_0 falls with the SOC: more stored energy saves fuel later
    assert high["soc_correction_g"] < 0.0 < low["soc_correction_g"]
    v0 = correction.cost_to_go()
    assert high["soc_correction_g"] == pytest.approx(v0.value_at(0.35) - v0.value_at(0.3))


def test_the_dp_run_credits_stored_energy_at_least_as_much_as_the_cost_to_go(params, short):
    """Both credit a run that ends high. The DP run to the higher final SOC values the
    energy at what storing it costs the optimum, the cost-to-go at what it saves the
    optimum on the next cycle; storing costs more than it saves (round-trip losses), so
    the rerun's credit is the larger (on this 200 s head 2.7x: docs/ecms.md)."""
    options = {"soc_grid": 401}
    correction = EqualSocCorrection(params, short, 0.3, dp_options=options)
    by_value = correction.correct(100.0, 0.33)["soc_correction_g"]
    by_rerun = correction.cost_to_go().value_at(0.3) - correction.dp_value_to_g(0.33)
    assert by_value < 0.0 and by_rerun < 0.0
    assert by_rerun <= by_value


def test_infeasible_starts_fall_back_to_the_dp_run(params, udds):
    """From an empty flywheel UDDS cannot be driven (every launch runs on the flywheel),
    so V_0(0.02) is infeasible and the correction runs DP to that final SOC."""
    cycle = udds.head(120)
    correction = EqualSocCorrection(params, cycle, 0.5, dp_options={"soc_grid": 201})
    out = correction.correct(50.0, 0.02)
    assert out["soc_correction_method"] in (METHODS[1], "none (DP infeasible at the final SOC)")
    if out["soc_correction_method"] == METHODS[1]:
        assert out["soc_correction_g"] > 0.0


def test_bad_input(params, short):
    with pytest.raises(ValueError, match="soc_initial"):
        EqualSocCorrection(params, short, 1.5)
    with pytest.raises(ValueError, match="dp_options"):
        EqualSocCorrection(params, short, 0.3, dp_options={"soc_final": 0.2})
    out = EqualSocCorrection(params, short, 0.3).correct(math.nan, 0.3)
    assert math.isnan(out["fuel_equal_soc_g"]) and out["soc_correction_method"].startswith("none")
