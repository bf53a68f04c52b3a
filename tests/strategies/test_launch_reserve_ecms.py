"""Launch-reserve ECMS: causal, a thin law on the ECMS pass, never empty on UDDS/HWFET."""

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.random_cycles import stop_and_go
from psfhv_opt.simulation import SOC_TOL
from psfhv_opt.strategies import dp, ecms, launch_reserve_ecms as lr, run_strategy


def test_the_target_holds_the_reserve_at_rest_and_falls_with_speed(params):
    law = lr.DEFAULT_LAW
    at = lambda kmh: lr.soc_target(params, law, kmh / 3.6)  # noqa: E731
    assert at(0.0) == law.reserve_soc
    speeds = np.linspace(0.0, 130.0, 131)
    targets = np.array([at(v) for v in speeds])
    assert np.all(np.diff(targets) <= 1e-12)
    assert at(law.v_low_kmh) == at(120.0) == law.soc_low


def test_the_law_is_causal(params, udds):
    """Changing the cycle after step 300 changes no decision before it."""
    head = udds.head(500)
    v = head.speed_mps.copy()
    v[301:] = np.minimum(v[301:] * 1.3, 30.0)
    other = DriveCycle("UDDS, changed after 300 s", head.time_s, v, head.grade_percent)
    a = run_strategy("launch-reserve-ecms", params, head, 0.6).timeseries
    b = run_strategy("launch-reserve-ecms", params, other, 0.6).timeseries
    # the same decisions; the SOC to round-off (the fast method's linearisation blocks)
    np.testing.assert_array_equal(a["engine_on"].to_numpy()[:300], b["engine_on"].to_numpy()[:300])
    for column in ("n_ratio", "soc"):
        np.testing.assert_allclose(
            a[column].to_numpy(float)[:300], b[column].to_numpy(float)[:300], rtol=0, atol=1e-9
        )
    assert not np.array_equal(a["soc"].to_numpy()[300:], b["soc"].to_numpy()[300:])


def test_without_the_dead_end_filter_it_is_a_thin_law_on_the_ecms_pass(params, udds):
    """The controlled pass and the ECMS pass make the same decisions for a law without
    the dead-end filter (the reserve floor is the pass's candidate filter)."""
    cycle = udds.head(300)
    law = lr.DEFAULT_LAW
    demand = pt.cycle_demand(params, cycle)
    grid = ecms.ratio_grid(params, ecms.DEFAULT_RATIO_POINTS)
    chosen = ecms.run_pass(
        params,
        demand,
        0.6,
        lr.reserve_factor(params, law),
        grid,
        method="exact",
        candidate_filter=lr.reserve_filter(params, demand, law),
    )
    result = run_strategy("launch-reserve-ecms", params, cycle, 0.6, law=law)
    assert result.summary["fuel_g"] == pytest.approx(
        ecms.pass_result(params, cycle, chosen, 0.6, strategy="x").summary["fuel_g"], rel=1e-12
    )


def test_the_design_law_follows_the_design(params, monkeypatch):
    """R0 is an energy (scaled by E_max), the target at speed beta SOC_en(v): a design with
    a faster flywheel gearing and final drive holds more SOC at speed."""
    import dataclasses

    law = lr.law_for(params)
    assert law == dataclasses.replace(lr.DESIGN_LAW, bend_soc=lr.held_soc(params))
    assert law.live_filter and law.reserve_soc == 0.0 and 0.0 < law.bend_soc < 0.1
    monkeypatch.setattr(lr, "DESIGN_LAW", dataclasses.replace(lr.DESIGN_LAW, reserve_soc=0.1))
    bigger = dataclasses.replace(
        params, flywheel=dataclasses.replace(params.flywheel, inertia_kg_m2=0.108)
    )
    assert lr.law_for(bigger).reserve_soc == pytest.approx(0.05)
    monkeypatch.undo()
    geared = params.with_design(k_fd=2.55, k_fw=6.9)
    at = lambda p, kmh: lr.soc_target(p, lr.law_for(p), kmh / 3.6)  # noqa: E731
    ratio = (2.55 * 6.9 / (2.22 * 5.95)) ** 2  # SOC_en goes as (k_fd k_fw v)^2
    assert lr.soc_neutral(geared, 25.0) == pytest.approx(ratio * lr.soc_neutral(params, 25.0))
    assert at(geared, 90.0) == pytest.approx(law.neutral_factor * lr.soc_neutral(geared, 25.0))
    assert at(params, 0.0) == 0.0
    # at the engine-neutral SOC the engine-off ratio is N_en (f1(N) w_c2 = f3 w_c3)
    from psfhv_opt import kinematics

    d = params.design
    soc = lr.soc_neutral(params, 20.0)
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc)
    n_en, _ = kinematics.mode_points(d.k1, d.k2, d.k3)
    f1 = (d.k2 + 1) * (d.k3 - d.k1 * n_en) / (d.k2 - d.k1)
    assert f1 * omega_c2 == pytest.approx(
        (d.k3 + 1) * d.k_fd * 20.0 / params.vehicle.wheel_radius_m
    )


def _check_never_stranded(result):
    """The pass runs through, the SOC stays in [0, 1], and wherever a moving car's flywheel
    ends a step at rest the engine drives (the held mode): no step relies on an empty
    flywheel."""
    s, ts = result.summary, result.timeseries
    assert s["status"] == "ok", s.get("message")
    # the admissibility test's round-off allowance
    assert s["diagnostics"]["soc_min"] >= -SOC_TOL
    at_rest = (ts["soc_end"].to_numpy(float) < 1e-9) & (ts["speed_mps"].to_numpy(float) > 0.0)
    assert ts["engine_on"].to_numpy(bool)[at_rest].all()


@pytest.mark.parametrize("cycle_name", ["UDDS", "HWFET"])
def test_it_never_runs_the_flywheel_empty_on_the_fitting_cycles(params, cycle_name, request):
    cycle = request.getfixturevalue(cycle_name.lower())
    result = run_strategy(
        "launch-reserve-ecms", params, cycle, 0.6, soc_correction={"soc_grid": 301, "workers": 1}
    )
    _check_never_stranded(result)
    s = result.summary
    assert s["soc_correction_method"]  # a run away from its initial SOC says how it is corrected
    assert np.isfinite(s["fuel_equal_soc_g"])


def test_on_udds_the_reserve_is_economic_and_uses_the_held_mode(params, udds):
    """With the held candidates the low default reserve lets the engine launch alone
    (held steps), and that costs less fuel than the no-held law's reserve of 0.6 at rest
    on the same cycle, even after DP's value of the lower final SOC (docs/ecms.md)."""
    low = lr.solve(params, udds, 0.6).summary
    high = lr.solve(params, udds, 0.6, law=lr.NO_HELD_LAW).summary
    assert low["diagnostics"]["held_steps"] > 0 and low["soc_final"] < high["soc_final"]
    # DP's D(0.6 -> x) on UDDS falls by 107 g per unit of final SOC between 0.6 and 0.02
    # (docs/ecms.md: 590.8 g and 528.8 g); 160 g per unit leaves half as much again
    assert low["fuel_g"] + 160.0 * (high["soc_final"] - low["soc_final"]) < high["fuel_g"]


def test_bad_input(params, udds):
    with pytest.raises(ValueError, match="reserve_soc"):
        lr.ReserveLaw(reserve_soc=1.5)
    with pytest.raises(ValueError, match="v_low_kmh"):
        lr.ReserveLaw(v_high_kmh=80.0, v_low_kmh=60.0)
    with pytest.raises(ValueError, match="allowed keys"):
        lr.solve(params, udds.head(50), 0.6, law={"reserve": 0.5})
    with pytest.raises(ValueError, match="live_filter"):
        lr.ReserveLaw(live_filter=1)
    with pytest.raises(ValueError, match="fast"):
        lr.solve(params, udds.head(50), 0.6, method="fast")


@pytest.mark.slow
def test_property_never_fails_where_dp_is_feasible_on_random_stop_and_go(params):
    """50 seeded random stop-and-go cycles: launch-reserve ECMS runs each through without
    relying on an empty flywheel; wherever it stops, DP (301 SOC nodes) must be
    infeasible from the same SOC too."""
    violations = []
    for seed in range(50):
        cycle = stop_and_go(seed)
        result = lr.solve(params, cycle, 0.6)
        if result.summary["status"] == "ok":
            _check_never_stranded(result)
            continue
        reference = dp.solve(params, cycle, 0.6, soc_grid=301, workers=1).summary
        if reference["status"] == "ok":
            violations.append(seed)
    assert violations == []


def test_the_bend_raises_the_factor_below_the_held_threshold_only(params):
    import dataclasses
    import math

    law = dataclasses.replace(lr.law_for(params), bend_gain=1.0)
    plain, bent = lr.reserve_factor(params, lr.law_for(params)), lr.reserve_factor(params, law)
    soc_b = law.bend_soc
    assert soc_b == pytest.approx(lr.held_soc(params))
    fw = params.flywheel
    assert soc_b * fw.energy_max_j == pytest.approx(
        min(fw.brake_energy_max_j, fw.brake_power_max_w)
    )
    for soc in (soc_b, 0.2, 0.6):
        assert bent(0, soc, 10.0, 0.0) == plain(0, soc, 10.0, 0.0)
    assert bent(0, soc_b / math.e, 10.0, 0.0) == pytest.approx(
        plain(0, soc_b / math.e, 10.0, 0.0) + 1.0
    )
    assert math.isfinite(bent(0, 0.0, 10.0, 0.0)) and bent(0, 0.0, 10.0, 0.0) <= law.s_max
    with pytest.raises(ValueError, match="bend_gain"):
        lr.ReserveLaw(bend_gain=-1.0)
