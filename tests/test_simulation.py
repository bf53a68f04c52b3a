"""Fixed-decision replays: the step loop, the vectorised replay at a given trajectory
(simulate), the Newton SOC replay (replay_soc), and what a stop reports."""

import warnings

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt import simulation
from psfhv_opt.strategies import ecms


def exact_pass_decisions(params, cycle, soc_initial, s):
    """A step-by-step ECMS pass at factor s on a 41-ratio grid, and its decisions."""
    demand = pt.cycle_demand(params, cycle)
    chosen = ecms.run_pass(
        params, demand, soc_initial, s, ecms.ratio_grid(params, 41), method="exact"
    )
    assert chosen.ok
    engine_on, n_ratio, regen = chosen.decisions()
    return demand, chosen, engine_on, np.nan_to_num(n_ratio, nan=1.0), regen


def loop_soc(params, demand, soc_initial, engine_on, n_ratio, regen):
    """The step loop's SOC as replay_soc reports it: up to the first inadmissible step's
    start (the model rejects it) or end (it leaves [0, 1])."""
    loop = simulation.replay_steps(
        params, demand, soc_initial, engine_on, n_ratio, regen, check_shift=False, record=False
    )
    if loop.stopped_at < 0 or loop.kind == "soc":
        return loop.soc, loop
    return loop.soc[:-1], loop


def test_vectorised_replay_matches_step_by_step(params, udds):
    cycle = udds.head(200)
    _, chosen, engine_on, n_ratio, regen = exact_pass_decisions(params, cycle, 0.7, 3.2)
    loop = simulation.simulate(params, cycle, 0.7, engine_on, n_ratio, regen)
    fast = simulation.simulate(
        params, cycle, 0.7, engine_on, n_ratio, regen, soc_trajectory=chosen.soc
    )
    assert loop.summary["status"] == fast.summary["status"] == "ok"
    for column in ("soc", "soc_end", "fuel_rate_g_s", "pwr_fw_w", "pwr_brake_w", "n_ratio"):
        np.testing.assert_allclose(
            fast.timeseries[column], loop.timeseries[column], rtol=1e-9, atol=1e-6
        )
    # A trajectory the decisions do not reproduce falls back to the loop: same answer.
    wrong = simulation.simulate(
        params, cycle, 0.7, engine_on, n_ratio, regen, soc_trajectory=chosen.soc + 0.01
    )
    assert wrong.summary["fuel_g"] == pytest.approx(loop.summary["fuel_g"], rel=1e-12)


def test_step_loop_records_every_step_and_integrates_the_rates(params, udds):
    demand, chosen, engine_on, n_ratio, regen = exact_pass_decisions(
        params, udds.head(120), 0.6, 3.0
    )
    steps = simulation.replay_steps(params, demand, 0.6, engine_on, n_ratio, regen)
    assert steps.stopped_at == -1 and steps.problem == ""
    rate = np.asarray(steps.records["soc_rate_per_s"])
    assert rate.size == demand.n_steps
    np.testing.assert_allclose(np.diff(steps.soc), rate * demand.dt_s, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(steps.soc, chosen.soc, rtol=0, atol=1e-12)


def test_a_shift_beyond_the_limit_stops_the_replay_where_it_happens(params, udds):
    """The decisions of a pass on the default design, replayed on one whose CVT may
    shift only 0.01 per second (the quasi-static model does not depend on the rate)."""
    cycle = udds.head(120)
    demand, _, engine_on, n_ratio, regen = exact_pass_decisions(params, cycle, 0.6, 3.0)
    slow = params.with_design(dn_max_per_s=0.01)
    steps = simulation.replay_steps(slow, demand, 0.6, engine_on, n_ratio, regen)
    assert steps.kind == "shift" and "exceeds 0.01 1/s" in steps.problem
    k = steps.stopped_at
    taken = np.asarray(steps.records["n_ratio"])
    assert taken.size == k + 1 and steps.soc.size == k + 2
    assert abs(taken[k] - taken[k - 1]) > 0.01
    assert np.all(np.abs(np.diff(taken[:k])) <= 0.01 + 1e-9)
    result = simulation.simulate(slow, cycle, 0.6, engine_on, n_ratio, regen)
    assert result.summary["status"] == "infeasible"
    assert result.summary["message"].startswith(f"step {k} (t = ")
    assert len(result.timeseries) == k + 1
    # without the shift check, and on the default design, the same decisions replay to the end
    assert (
        simulation.replay_steps(
            slow, demand, 0.6, engine_on, n_ratio, regen, check_shift=False
        ).stopped_at
        == -1
    )
    assert simulation.replay_steps(params, demand, 0.6, engine_on, n_ratio, regen).stopped_at == -1


def test_newton_replay_matches_the_step_loop(params, udds):
    demand, chosen, engine_on, n_ratio, regen = exact_pass_decisions(
        params, udds.head(300), 0.7, 3.2
    )
    regen = regen.copy()
    regen[np.flatnonzero(~engine_on)[::3]] = 0.4  # decisions no pass made: a new trajectory
    soc, loop = loop_soc(params, demand, 0.7, engine_on, n_ratio, regen)
    assert loop.stopped_at < 0
    newton, ok = simulation.replay_soc(params, demand, 0, 0.7, engine_on, n_ratio, regen)
    assert ok
    np.testing.assert_allclose(newton, soc, rtol=0, atol=1e-11)
    assert np.max(np.abs(newton - chosen.soc)) > 1e-4  # the guess really was wrong


def test_newton_replay_stops_where_the_step_loop_does(params, udds):
    """With the regeneration cut so deep that a later fixed decision no longer fits the
    slower flywheel, the vectorised replay reports the same first infeasible step and the
    same SOC up to it as the step loop."""
    demand, chosen, engine_on, n_ratio, regen = exact_pass_decisions(
        params, udds.head(400), 0.35, 3.0
    )
    regen = np.where(np.asarray(demand.torque_c3_nm) < 0, 0.0, regen)  # no regeneration at all
    soc, loop = loop_soc(params, demand, 0.35, engine_on, n_ratio, regen)
    assert loop.stopped_at >= 0, "the test needs a cut that turns infeasible"
    newton, ok = simulation.replay_soc(
        params, demand, 0, 0.35, engine_on, n_ratio, regen, guess=chosen.soc
    )
    assert not ok
    assert newton.size == soc.size
    np.testing.assert_allclose(newton, soc, rtol=0, atol=1e-11)


@pytest.mark.parametrize("s, share", [(2.5, 0.0), (3.0, 0.3), (3.5, 0.3)])
def test_newton_replay_near_an_empty_flywheel_does_not_warn(params, udds, s, share):
    """From SOC 0.2 with regeneration cut, the replayed flywheel runs empty within the
    first minute; the linearisation's slope grows as 1/sqrt(SOC) there. The replay must
    neither overflow nor warn, and must still agree with the step loop."""
    demand = pt.cycle_demand(params, udds.head(400))
    chosen = ecms.run_pass(params, demand, 0.2, s, ecms.ratio_grid(params, 41), method="exact")
    engine_on, n_ratio, regen = chosen.decisions()
    n_ratio = np.nan_to_num(n_ratio, nan=1.0)
    regen = regen.copy()
    regen[np.flatnonzero(~engine_on)[::2]] = share
    soc, loop = loop_soc(params, demand, 0.2, engine_on, n_ratio, regen)
    assert loop.stopped_at >= 0 and soc.min() < 0.05  # the flywheel really ran down
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        newton, ok = simulation.replay_soc(params, demand, 0, 0.2, engine_on, n_ratio, regen)
    assert not ok and newton.size == soc.size
    np.testing.assert_allclose(newton, soc, rtol=0, atol=1e-11)


def test_newton_replay_from_outside_the_soc_range_is_not_admissible(params, udds):
    demand = pt.cycle_demand(params, udds.head(10))
    on = np.zeros(10, dtype=bool)
    soc, ok = simulation.replay_soc(params, demand, 0, -0.01, on, np.ones(10), np.ones(10))
    assert not ok and list(soc) == [-0.01]
