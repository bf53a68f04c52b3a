"""The outer loop: rounds of DP schedule -> NLP, accepted only when they improve."""

import numpy as np
import pytest

from psfhv_opt.codesign import best_run, run_codesign, run_starts
from psfhv_opt.codesign.outer import CodesignRun


@pytest.fixture(scope="module")
def small_run(small_config):
    start = small_config.space.reference
    return run_codesign(small_config, start, "paper")


def test_rounds_lower_the_fuel_and_are_reported(small_config, small_run):
    run = small_run
    assert run.status == "ok"
    assert 1 <= len(run.rounds) <= small_config.outer.max_rounds
    assert run.stop_reason in ("max_rounds", "fuel_settled", "schedule_settled")
    accepted = [r.nlp_combined_l_per_100km for r in run.rounds if r.accepted]
    assert accepted == sorted(accepted, reverse=True)  # every accepted round improved
    assert run.combined_l_per_100km == pytest.approx(min(accepted))
    # The first round starts at the paper's design with DP's schedule there; its NLP can
    # only improve on DP (the same schedule, continuous N, and the design free).
    first = run.rounds[0]
    assert run.combined_l_per_100km < first.dp_combined_l_per_100km
    assert small_config.space.contains(run.theta, rtol=1e-7)
    assert run.iterations == sum(r.iterations for r in run.rounds) > 0
    # Later rounds start where the previous accepted round ended.
    for before, after in zip(run.rounds, run.rounds[1:]):
        if before.accepted:
            np.testing.assert_allclose(after.theta_start, before.theta)


def test_unknown_start_and_no_good_run_raise(small_config):
    with pytest.raises(ValueError, match="start"):
        run_starts(small_config, ["nowhere"])
    failed = CodesignRun(
        "x", np.ones(6), np.ones(6), np.nan, {}, [], "dp_failed", 0.0, None, status="failed"
    )
    with pytest.raises(ValueError, match="no co-design run ended ok"):
        best_run([failed])


def test_an_interrupted_run_resumes_after_its_last_round(
    small_config, small_run, tmp_path, monkeypatch
):
    """A checkpoint is written after every round: interrupted in round 2, the run started
    again does not repeat round 1 and ends where an uninterrupted run ends; a finished run
    is read back without any solve."""
    from psfhv_opt.codesign import outer
    from psfhv_opt.codesign.problem import CodesignProblem

    path = tmp_path / "paper.checkpoint"
    solve, calls = CodesignProblem.solve, []
    stop_at = min(2, len(small_run.rounds))  # the last round's solve if there is only one

    def interrupt_second(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == stop_at:
            raise KeyboardInterrupt
        return solve(self, *args, **kwargs)

    monkeypatch.setattr(CodesignProblem, "solve", interrupt_second)
    start = small_config.space.reference
    with pytest.raises(KeyboardInterrupt):
        run_codesign(small_config, start, "paper", checkpoint=path)
    written = list(tmp_path.glob("paper.checkpoint.r*.json"))
    assert len(calls) == stop_at and bool(written) == (stop_at == 2)
    monkeypatch.setattr(CodesignProblem, "solve", solve)
    resumed = run_codesign(small_config, start, "paper", checkpoint=path)
    assert len(resumed.rounds) == len(small_run.rounds)
    np.testing.assert_allclose(resumed.rounds[0].theta, small_run.rounds[0].theta)
    assert resumed.combined_l_per_100km == pytest.approx(small_run.combined_l_per_100km, rel=1e-6)

    def fail(*args, **kwargs):
        raise AssertionError("a finished checkpoint must not solve again")

    monkeypatch.setattr(outer, "_schedules", fail)
    again = run_codesign(small_config, start, "paper", checkpoint=path)
    assert again.combined_l_per_100km == resumed.combined_l_per_100km
    # Another start design does not take this start's checkpoint.
    with pytest.raises(AssertionError, match="must not solve"):
        run_codesign(small_config, 1.01 * start, "paper", checkpoint=path)
