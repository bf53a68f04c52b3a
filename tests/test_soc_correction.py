"""EqualSocCorrection: the fuel at equal final SOC from DP runs to the final SOC (default)
or DP's cost-to-go."""

import math

import pytest

from psfhv_opt.soc_correction import METHODS, NOT_NEEDED, EqualSocCorrection
from psfhv_opt.strategies import dp

_GRID = {"soc_grid": 401, "ratio_grid": 51, "workers": 1}


@pytest.fixture(scope="module")
def short(udds):
    return udds.head(200)


def test_within_the_tolerance_nothing_is_corrected(params, short):
    correction = EqualSocCorrection(params, short, 0.3, dp_options=_GRID)
    out = correction.correct(123.0, 0.3005)
    assert out == {
        "fuel_equal_soc_g": 123.0,
        "soc_correction_g": 0.0,
        "soc_correction_method": NOT_NEEDED,
    }
    assert correction.dp_runs == 0  # no DP run was needed


def test_the_rerun_credits_ending_high_and_charges_ending_low(params, short):
    correction = EqualSocCorrection(params, short, 0.3, dp_options=_GRID)
    assert correction.method == METHODS[0] == "dp-rerun"
    high, low = correction.correct(100.0, 0.35), correction.correct(100.0, 0.27)
    assert high["soc_correction_method"] == low["soc_correction_method"] == "dp-rerun"
    assert high["soc_correction_g"] < 0.0 < low["soc_correction_g"]
    d0, d_high = correction.dp_value_to_g(0.3), correction.dp_value_to_g(0.35)
    assert high["soc_correction_g"] == pytest.approx(d0 - d_high, rel=1e-12)
    assert correction.dp_runs == 3  # to 0.3, 0.35 and 0.27, each once


def test_a_final_soc_a_round_off_below_zero_is_corrected_as_zero(params, short):
    """An ECMS that ends with the flywheel held at rest replays to -1.7e-16: the rerun
    goes to 0 (the same DP run), not to a ValueError."""
    correction = EqualSocCorrection(params, short, 0.3, dp_options=_GRID)
    at_zero, below = correction.correct(100.0, 0.0), correction.correct(100.0, -1.7e-16)
    assert below == at_zero
    assert correction.dp_runs == 2  # to 0.3 and to 0, each once
    with pytest.raises(ValueError, match="soc_final"):
        correction.dp_value_to_g(-0.01)  # not a round-off: DP's own one-line error


def test_the_rerun_brings_dps_own_run_back_to_dp(params, short):
    """Any run from 0.3 to SOC_f uses at least D(0.3 -> SOC_f), so its corrected fuel is at
    least D(0.3 -> 0.3): DP's own run to 0.33, corrected, comes back to D(0.3 -> 0.3), up
    to the difference between two DP runs on 401 nodes to final SOCs 0.003 apart (the
    replay's offset; this grid's noise is 0.5 %)."""
    correction = EqualSocCorrection(params, short, 0.3, dp_options=_GRID)
    run = dp.solve(params, short, 0.3, soc_final=0.33, **_GRID).summary
    fixed = correction.correct(run["fuel_g"], run["soc_final"])
    assert fixed["soc_correction_method"] == "dp-rerun"
    assert fixed["fuel_equal_soc_g"] == pytest.approx(correction.dp_value_to_g(0.3), rel=5e-3)


def test_the_cost_to_go_method_values_the_start_and_falls_back_to_the_rerun(params, udds):
    short = udds.head(200)
    correction = EqualSocCorrection(params, short, 0.3, dp_options=_GRID, method="dp-cost-to-go")
    out = correction.correct(100.0, 0.35)
    v0 = correction.cost_to_go()
    assert out["soc_correction_method"] == "dp-cost-to-go"
    assert out["soc_correction_g"] == pytest.approx(v0.value_at(0.35) - v0.value_at(0.3))
    # storing costs the optimum more than the stored energy saves it (round-trip losses)
    rerun = correction.dp_value_to_g(0.3) - correction.dp_value_to_g(0.35)
    assert rerun <= out["soc_correction_g"] < 0.0
    # with the held mode (issue 17) an empty flywheel can drive UDDS's head: V_0(0.02) is
    # feasible and the cost-to-go method applies there too
    empty = EqualSocCorrection(
        params, udds.head(120), 0.5, dp_options=_GRID, method="dp-cost-to-go"
    ).correct(50.0, 0.02)
    assert empty["soc_correction_method"] == "dp-cost-to-go"
    assert math.isfinite(empty["fuel_equal_soc_g"])


def test_bad_input(params, short):
    with pytest.raises(ValueError, match="soc_initial"):
        EqualSocCorrection(params, short, 1.5)
    with pytest.raises(ValueError, match="dp_options"):
        EqualSocCorrection(params, short, 0.3, dp_options={"soc_final": 0.2})
    with pytest.raises(ValueError, match="method"):
        EqualSocCorrection(params, short, 0.3, method="linear")
    out = EqualSocCorrection(params, short, 0.3).correct(math.nan, 0.3)
    assert math.isnan(out["fuel_equal_soc_g"]) and out["soc_correction_method"].startswith("none")


def test_a_comparisons_reference_run_is_reused_not_rerun(params, short):
    """DP's own run back to SOC_0 on the correction's grids is D(SOC_0 -> SOC_0): taken,
    the correction gives the same fuel with one DP run fewer; a run of another strategy
    or from another SOC is refused."""
    reference = dp.solve(params, short, 0.3, **_GRID)
    fresh = EqualSocCorrection(params, short, 0.3, dp_options=_GRID).correct(100.0, 0.35)
    reused = EqualSocCorrection(params, short, 0.3, dp_options=_GRID)
    reused.reuse(reference)
    assert reused.correct(100.0, 0.35) == fresh
    assert reused.dp_runs == 1  # only the run to 0.35
    with pytest.raises(ValueError, match="from SOC|starts at SOC"):
        EqualSocCorrection(params, short, 0.4, dp_options=_GRID).reuse(reference)
    other = type(reference)(reference.timeseries, {**reference.summary, "strategy": "ecms"})
    with pytest.raises(ValueError, match="DP run"):
        reused.reuse(other)
