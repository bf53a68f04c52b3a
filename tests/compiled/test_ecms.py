"""Batched compiled ECMS passes tied to the numpy exact method, and the batched tuning."""

import numpy as np
import pytest

jax = pytest.importorskip("jax")

from psfhv_opt import powertrain as pt  # noqa: E402
from psfhv_opt.cycles import DriveCycle  # noqa: E402
from psfhv_opt.compiled import ecms as cecms  # noqa: E402
from psfhv_opt.strategies import ecms  # noqa: E402
from psfhv_opt.strategies.ecms.candidates import evaluate_candidates, is_held  # noqa: E402
from psfhv_opt.strategies.ecms.passes import from_batched  # noqa: E402
from psfhv_opt.strategies.ecms.tuning import S_LIMITS, S_RESOLUTION  # noqa: E402


@pytest.fixture(scope="module")
def cycle(udds):
    return udds.head(400)


def _hard_launches() -> DriveCycle:
    """A launch from rest at 3 m/s^2 to 120 km/h, a cruise and a stop (1 s samples): beyond
    what the engine gives through the lever once the flywheel is empty (issue 17)."""
    speed = list(np.minimum(np.arange(0.0, 40.0) * 3.0, 120 / 3.6)) + [120 / 3.6] * 5
    speed += list(np.maximum(120 / 3.6 - np.arange(1.0, 15.0) * 2.5, 0.0)) + [0.0] * 5
    time_s = np.arange(len(speed), dtype=float)
    return DriveCycle("hard launch", time_s, np.array(speed), np.zeros(time_s.size))


def _same_passes(params, cycle, soc0, factors, grid):
    demand = pt.cycle_demand(params, cycle)
    batch = cecms.batched_passes(params, cycle, soc0, factors, grid)
    for i, s in enumerate(factors):
        want = ecms.run_pass(params, demand, soc0, float(s), grid, method="exact")
        got = from_batched(params, demand, batch, i, grid)
        # Decisions may differ only where the numpy pass's candidates tie: with the
        # flywheel at rest several engine-on candidates in fuel cut cost 0 W (to 1e-12 W),
        # and rounding picks one; the SOC is the same either way.
        for k in np.flatnonzero(got.choice != want.choice):
            row = evaluate_candidates(params, demand, k, want.soc[k], grid)
            cost = row["pwr_fuel_w"][0] + s * row["pwr_net_fw_w"][0]
            assert got.choice[k] >= 0 and want.choice[k] >= 0, k
            assert abs(cost[got.choice[k]] - cost[want.choice[k]]) <= 1e-9, k
        np.testing.assert_allclose(got.soc, want.soc, rtol=0.0, atol=1e-12)
        assert (got.stopped_at, got.soc_bound, got.reason) == (
            want.stopped_at,
            want.soc_bound,
            want.reason,
        )
    return batch


def test_batched_passes_are_the_exact_method(params, cycle):
    """Every factor's pass makes the numpy exact method's decisions and reaches its SOC
    (float64), held candidates and starts from rest included: on UDDS from SOC 0.3 the
    low factors run the flywheel empty and hold it; on a hard launch from SOC 0.2 the
    passes stop at the same step, with the same SOC bound and reason."""
    grid = ecms.ratio_grid(params, 41)
    batch = _same_passes(params, cycle, 0.3, np.array([0.5, 2.0, 3.0, 3.3, 6.0]), grid)
    held = is_held(grid, batch.choice)
    assert held.any() and (batch.soc[:, 1:][held] == pytest.approx(0.0, abs=1e-12))
    launch = _same_passes(params, _hard_launches(), 0.2, np.array([0.5, 2.5, 6.0]), grid)
    assert (launch.stopped_at >= 0).all()


def test_batched_search_lands_within_the_tolerance(params, udds):
    grid = ecms.ratio_grid(params, ecms.DEFAULT_RATIO_POINTS)
    found = cecms.find_factor_batched(
        params,
        udds,
        0.605,
        0.605,
        grid,
        bracket=ecms.DEFAULT_BRACKET,
        tol=1e-3,
        limits=S_LIMITS,
        resolution=S_RESOLUTION,
    )
    errors = dict(found.history)
    assert len(errors) == len(found.history)  # no factor evaluated twice
    if found.converged:
        assert abs(errors[found.s]) <= 1e-3
    else:  # collapsed on a jump: the high end, as the sequential search returns it
        assert errors[found.s] > 1e-3
    # the search narrowed the bracket: its last round lies inside the first round's pair
    assert found.rounds >= 1 and found.passes.factors.size <= cecms.BATCH


def test_tuned_ecms_with_batched_tuning(params, udds):
    """The batched search gives a charge-sustaining tuned ECMS, as the sequential search
    does; the two may land on different s of the jumpy final-SOC map (E5), whose fuel
    differs by the ECMS noise documented in docs/ecms.md (about 1-2 %)."""
    sequential = ecms.solve(params, udds, 0.6).summary
    batched = ecms.solve(params, udds, 0.6, tuning="batched").summary
    assert batched["status"] == "ok" and batched["diagnostics"]["ecms_tuning"] == "batched"
    assert abs(batched["soc_final"] - 0.6) <= 1e-3 + 1e-9
    assert batched["fuel_g"] == pytest.approx(sequential["fuel_g"], rel=0.02)
    assert batched["diagnostics"]["tuning_rounds"] >= 1
    assert (
        abs(
            batched["diagnostics"]["equivalence_factor"]
            - sequential["diagnostics"]["equivalence_factor"]
        )
        < 0.05
    )


def test_batched_search_moves_outward_when_the_bracket_holds_no_root(params, udds):
    """From a bracket far above the root every error is positive: the rounds move the
    span down (no factor twice) until the errors change sign, and land."""
    grid = ecms.ratio_grid(params, ecms.DEFAULT_RATIO_POINTS)
    found = cecms.find_factor_batched(
        params,
        udds.head(600),
        0.6,
        0.6,
        grid,
        bracket=(6.0, 6.5),
        tol=1e-3,
        limits=S_LIMITS,
        resolution=S_RESOLUTION,
    )
    factors = [s for s, _ in found.history]
    assert len(set(factors)) == len(factors)
    assert min(factors) < 5.0 and found.rounds >= 2  # it moved below the first span
    assert found.s < 5.0
