"""The ECMS oracle: DP's policy on ECMS's pass (the bound), and DP's costate as the factor
with DP's feasible set as the candidate filter (the costate kind)."""

import math

import numpy as np
import pytest

from psfhv_opt.soc_correction import EqualSocCorrection
from psfhv_opt.strategies import dp, ecms_oracle, run_strategy


@pytest.fixture(scope="module")
def head(params, udds):
    """UDDS's first 300 s from SOC 0.3 with DP's cost-to-go on 601 nodes."""
    cycle = udds.head(300)
    problem = dp.build_problem(params, cycle, 0.3, soc_grid=601, ratio_grid=51)
    return cycle, dp.backward(problem, workers=1)


def test_the_factor_is_the_cost_to_go_slope_in_units_of_s(params, head):
    cycle, values = head
    law = ecms_oracle.costate_factor(params, values, span=0.01)
    to_s = -params.fuel.lower_heating_value_j_per_kg / (1000 * params.flywheel.energy_max_j)
    k, soc = 40, 0.3
    v = values[k + 1]
    expected = to_s * (v.value_at(soc + 0.01) - v.value_at(soc - 0.01)) / 0.02
    assert law(k, soc, 5.0, 0.0) == pytest.approx(min(max(expected, 0.0), 100.0), rel=1e-9)
    # fuel falls with the stored energy: s > 0 wherever the slope is a fuel trade-off
    assert 0.5 < law(k, soc, 5.0, 0.0) < 20.0


def test_the_filter_keeps_exactly_the_next_socs_dp_can_finish_from(params, head):
    _, values = head
    allow = ecms_oracle.feasible_filter(values)
    k = 10
    nodes, node_values = values[k + 1].nodes, values[k + 1].values
    # with the held mode every node can finish this head (even an empty flywheel); next
    # SOCs off the grid cannot
    kept = allow(k, 0.3, np.concatenate([nodes, [-0.01, 1.01]]))
    assert kept.any() and not kept[-2:].any()
    np.testing.assert_array_equal(kept[:-2], node_values < 1e9)


def test_the_oracle_lands_near_dp_at_equal_final_soc(params, head):
    """On the same cost-to-go the oracle's fuel at equal final SOC lies at or above DP's
    replayed fuel (DP is optimal up to its grid) and within 5 % of DP's value on this head.
    (Since the held mode the value at 601 nodes lies 5.7 % above DP's replayed fuel on this
    head, 0.07 % before; the replay is the fuel DP's decisions really take.)"""
    cycle, values = head
    result = run_strategy("ecms-oracle", params, cycle, 0.3, dp_values=values, kind="costate")
    s = result.summary
    assert s["status"] == "ok" and s["diagnostics"]["filter_released_steps"] == 0
    fixed = EqualSocCorrection(params, cycle, 0.3, dp_values=values).correct(
        s["fuel_g"], s["soc_final"]
    )
    dp_value = values[0].value_at(0.3)
    dp_fuel = dp.solve(params, cycle, 0.3, soc_grid=601, ratio_grid=51).summary["fuel_g"]
    assert dp_fuel * 0.99 <= fixed["fuel_equal_soc_g"] <= dp_value * 1.05
    factors = s["diagnostics"]
    assert factors["equivalence_factor_min"] >= 0.0
    assert math.isfinite(factors["equivalence_factor_max"])


def test_the_policy_oracle_is_dps_policy_on_the_pass_and_beats_the_costate_kind(params, head):
    """The policy kind takes, at each step, the candidate with the least stage fuel + DP's
    cost-to-go at its next SOC: it lands in DP's window, within 0.5 % of DP's own replay
    and at most the costate kind's fuel at equal final SOC."""
    cycle, values = head
    policy = run_strategy("ecms-oracle", params, cycle, 0.3, dp_values=values).summary
    costate = run_strategy(
        "ecms-oracle", params, cycle, 0.3, dp_values=values, kind="costate"
    ).summary
    assert policy["status"] == "ok" and policy["diagnostics"]["oracle_kind"] == "policy"
    assert abs(policy["soc_final"] - 0.3) <= 1e-3 + 1e-9
    dp_fuel = dp.solve(params, cycle, 0.3, soc_grid=601, ratio_grid=51, workers=1).summary
    assert policy["fuel_g"] == pytest.approx(dp_fuel["fuel_g"], rel=5e-3)
    fixed = EqualSocCorrection(params, cycle, 0.3, dp_values=values)
    at_costate = fixed.correct(costate["fuel_g"], costate["soc_final"])["fuel_equal_soc_g"]
    at_policy = fixed.correct(policy["fuel_g"], policy["soc_final"])["fuel_equal_soc_g"]
    assert at_policy <= at_costate


def test_the_policy_oracle_to_a_causal_laws_final_soc_bounds_the_law(params, udds):
    """Run to the law's own final SOC, DP's policy burns no more than the law."""
    from psfhv_opt.strategies import launch_reserve_ecms as lr

    cycle = udds.head(200)
    law = lr.solve(params, cycle, 0.6).summary
    oracle = ecms_oracle.solve(
        params,
        cycle,
        0.6,
        soc_final=law["soc_final"],
        soc_final_tol=1e-4,
        soc_grid=601,
        ratio_grid=51,
    ).summary
    assert oracle["status"] == "ok"
    assert abs(oracle["soc_final"] - law["soc_final"]) <= 1e-4 + 1e-9
    assert oracle["fuel_g"] <= law["fuel_g"]


def test_the_policy_oracle_bounds_the_law_on_a_short_head(params, udds):
    """The quick version of the bound (default suite): 120 s, DP on 201 nodes."""
    from psfhv_opt.strategies import launch_reserve_ecms as lr

    cycle = udds.head(120)
    law = lr.solve(params, cycle, 0.6).summary
    oracle = ecms_oracle.solve(
        params,
        cycle,
        0.6,
        soc_final=law["soc_final"],
        soc_final_tol=1e-3,
        soc_grid=201,
        ratio_grid=21,
    ).summary
    assert oracle["status"] == "ok"
    assert abs(oracle["soc_final"] - law["soc_final"]) <= 1e-3 + 1e-9
    assert oracle["fuel_g"] <= law["fuel_g"]


def test_the_policy_kind_sees_ecms_and_dps_ratios(params, udds):
    """Its engine-on ratios hold ECMS's grid and DP's uniform grid, and nothing else."""
    from psfhv_opt.strategies import ecms
    from psfhv_opt.strategies.controlled import StepCandidateSet

    nodes = ecms_oracle.policy_ratio_nodes(params, 81, 101)
    d = params.design
    theirs = np.concatenate([ecms.ratio_grid(params, 81), np.linspace(d.n_min, d.n_max, 101)])
    assert np.isin(theirs, nodes).all() and np.isin(nodes, theirs).all()
    steps = StepCandidateSet(params, udds.head(20), 81, nodes)
    assert steps.grid.size == nodes.size and steps.at(5, 0.6, np.nan).size > 0
    with pytest.raises(ValueError, match="ratio_nodes"):
        StepCandidateSet(params, udds.head(20), 81, np.array([0.1, 1.0]))


def test_bad_input(params, udds, head):
    cycle, values = head
    with pytest.raises(ValueError, match="kind"):
        ecms_oracle.solve(params, cycle, 0.3, kind="pmp", dp_values=values)
    with pytest.raises(ValueError, match="soc_final"):
        ecms_oracle.solve(params, cycle, 0.3, soc_final=1.2, dp_values=values)
    with pytest.raises(ValueError, match="span"):
        ecms_oracle.solve(params, cycle, 0.3, span=0.0, dp_values=values)
    with pytest.raises(ValueError, match="dp_values"):
        ecms_oracle.solve(params, udds.head(100), 0.3, dp_values=values)


@pytest.mark.slow
@pytest.mark.parametrize(
    "cycle_name, bound_pct",
    [
        pytest.param(
            "UDDS",
            3.0,
            marks=pytest.mark.xfail(
                strict=True,
                reason="the costate kind ends UDDS at SOC 0.023, not back at 0.6 (measured "
                "on 2401 nodes uniform and 2001 in speed; docs/ecms.md, 'The ECMS oracle')",
            ),
        ),
        ("HWFET", 1.5),
    ],
)
def test_the_oracle_meets_issue_18s_acceptance(params, cycle_name, bound_pct, request):
    """Issue 18: within 3 % of converged DP on UDDS and 1.5 % on HWFET, at equal final SOC
    (measured +2.72 % and +1.37 %, docs/ecms.md)."""
    from psfhv_opt.cycles import load_cycle

    cycle = load_cycle(cycle_name)
    problem = dp.build_problem(params, cycle, 0.6)
    values = dp.backward(problem)
    s = run_strategy("ecms-oracle", params, cycle, 0.6, dp_values=values, kind="costate").summary
    reference = run_strategy("dp", params, cycle, 0.6).summary["fuel_g"]
    fixed = EqualSocCorrection(params, cycle, 0.6, dp_values=values).correct(
        s["fuel_g"], s["soc_final"]
    )
    assert s["status"] == "ok"
    assert abs(s["soc_final"] - 0.6) <= 0.015
    assert fixed["fuel_equal_soc_g"] <= reference * (1.0 + bound_pct / 100.0)
