"""Fuel sensitivities: units, the combined row, agreement with finite differences."""

import numpy as np
import pytest

from psfhv_opt.codesign.problem import CycleTerm
from psfhv_opt.codesign.sensitivity import FD_RTOL, fd_check_dp, fd_check_nlp, sensitivities
from psfhv_opt.strategies import run_strategy


@pytest.fixture(scope="module")
def sens(params, short_terms):
    return sensitivities(params, short_terms, 0.6, dp_options={"soc_grid": 201})


def test_table_units_and_combined_row(sens, short_terms):
    table = sens["table"]
    assert sens["status"] == "ok"
    assert set(table["cycle"]) == {"UDDS", "HWFET", "combined"}
    assert len(table) == 18
    one = table[table["cycle"] == "UDDS"]
    # g per unit and L/100 km per unit are the same derivative in two units.
    ratio = one["fuel_g"] / one["fuel_l_per_100km"]
    np.testing.assert_allclose(one["dfuel_g_per_unit"], one["dfuel_l_per_100km_per_unit"] * ratio)
    np.testing.assert_allclose(
        one["elasticity"],
        one["dfuel_l_per_100km_per_unit"] * one["value"] / one["fuel_l_per_100km"],
    )
    weights = {t.name: t.weight for t in short_terms}
    combined = table[table["cycle"] == "combined"].set_index("parameter")
    per = {c: table[table["cycle"] == c].set_index("parameter") for c in weights}
    want = sum(w * per[c]["dfuel_l_per_100km_per_unit"] for c, w in weights.items())
    np.testing.assert_allclose(combined["dfuel_l_per_100km_per_unit"], want / sum(weights.values()))


def test_envelope_agrees_with_nlp_finite_differences(sens, short_terms):
    checks = fd_check_nlp(sens, short_terms[:1], 0.6)
    assert (checks["status"] == "ok").all()
    strong = checks[checks["elasticity"].abs() > 0.01]
    assert len(strong) >= 3
    assert strong["relative_error"].max() < 0.02


def test_dp_finite_differences_agree_in_sign_on_the_strongest_parameter(sens, short_terms):
    checks = fd_check_dp(sens, short_terms[:1], 0.6, dp_options={"soc_grid": 201})
    strongest = checks.loc[checks["elasticity"].abs().idxmax()]
    assert strongest["sign_agrees"]
    assert checks["sign_agrees"].dtype == bool


def test_tight_envelope_agrees_with_differences_for_all_six_parameters(params, hwfet):
    # 40 s of HWFET on a coarse DP schedule: every solve (the base's polish and the twelve
    # re-solves at theta +- 1e-3 theta_i) ends at Ipopt's success status, and each of the
    # six derivatives, none negligible, is within 2 % of its central difference.
    term = CycleTerm("HWFET", hwfet.head(40), 1.0)
    schedule = run_strategy("dp", params, term.cycle, 0.6, soc_grid=101, ratio_grid=51)
    sens = sensitivities(params, [term], 0.6, schedules={"HWFET": schedule})
    assert sens["status"] == "ok"
    assert sens["held"]["HWFET"].tight["status"] == "Solve_Succeeded"
    checks = fd_check_nlp(sens, [term], 0.6)
    assert len(checks) == 6
    assert (checks["elasticity"].abs() > 0.05).all()
    assert (checks["status"] == "ok").all()
    assert checks["relative_error"].max() < FD_RTOL
    assert checks["passed"].all()
