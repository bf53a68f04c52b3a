"""run_pass: the factor as a float or as a callable law; pass_result."""

import math

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.strategies import ecms


@pytest.fixture(scope="module")
def short(params, udds):
    return pt.cycle_demand(params, udds.head(200)), ecms.ratio_grid(params, 41)


def test_a_constant_law_is_the_float_factor(params, short):
    demand, grid = short
    as_float = ecms.run_pass(params, demand, 0.6, 3.1, grid, method="exact")
    as_law = ecms.run_pass(params, demand, 0.6, lambda k, soc, v, a: 3.1, grid, method="exact")
    assert as_float.ok and as_law.ok
    np.testing.assert_array_equal(as_law.choice, as_float.choice)
    np.testing.assert_array_equal(as_law.soc, as_float.soc)
    assert as_float.equivalence_factor == 3.1 and math.isnan(as_law.equivalence_factor)
    assert np.all(as_float.factor == 3.1) and np.all(as_law.factor == 3.1)


def test_a_law_is_called_once_per_step_with_step_soc_speed_and_acceleration(params, short):
    demand, grid = short
    calls = []

    def law(step, soc, speed_mps, accel_mps2):
        calls.append((step, soc, speed_mps, accel_mps2))
        return 2.5 + 2.0 * (0.6 - soc)

    chosen = ecms.run_pass(params, demand, 0.6, law, grid, method="exact")
    assert chosen.ok
    steps, socs, speeds, accels = map(np.array, zip(*calls))
    np.testing.assert_array_equal(steps, np.arange(demand.n_steps))
    np.testing.assert_array_equal(socs, chosen.soc[:-1])
    np.testing.assert_array_equal(speeds, demand.speed_mps)
    np.testing.assert_array_equal(accels, demand.accel_mps2)
    np.testing.assert_allclose(chosen.factor, 2.5 + 2.0 * (0.6 - chosen.soc[:-1]))


def test_a_law_and_a_filter_give_the_same_decisions_on_both_methods(params, short):
    """The fast method applies a law and a filter step by step on its linearised rows,
    at the SOC reached; its decisions are the exact method's (the SOC to round-off)."""
    demand, grid = short
    law = lambda k, soc, v, a: 3.0 + 15.0 * (0.45 - soc) + 0.02 * v  # noqa: E731
    allow = lambda k, soc, soc_next: soc_next >= 0.3  # noqa: E731
    exact = ecms.run_pass(params, demand, 0.5, law, grid, method="exact", candidate_filter=allow)
    fast = ecms.run_pass(params, demand, 0.5, law, grid, method="fast", candidate_filter=allow)
    assert exact.ok and fast.ok
    np.testing.assert_array_equal(fast.choice, exact.choice)
    np.testing.assert_allclose(fast.soc, exact.soc, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.factor, exact.factor, rtol=0, atol=1e-8)
    assert fast.filter_released == exact.filter_released


def test_a_filter_narrows_the_candidates_and_is_released_where_it_keeps_none(params, short):
    demand, grid = short
    free = ecms.run_pass(params, demand, 0.3, 3.0, grid, method="exact")
    floor = 0.5 * (free.soc.min() + 0.3)  # above the free pass's lowest SOC
    seen = []

    def allow(step, soc, soc_next):
        seen.append(step)
        return soc_next >= floor

    held = ecms.run_pass(params, demand, 0.3, 3.0, grid, method="exact", candidate_filter=allow)
    assert held.ok and free.soc.min() < floor
    assert np.all(np.diff(seen) >= 0) and seen[0] == 0
    # below the floor only where no admissible candidate stays above it (a release)
    below = np.count_nonzero(held.soc[1:] < floor - 1e-12)
    assert below <= held.filter_released
    assert np.any(held.choice != free.choice)
    never = ecms.run_pass(
        params,
        demand,
        0.3,
        3.0,
        grid,
        method="exact",
        candidate_filter=lambda k, soc, nxt: np.zeros(nxt.shape, bool),
    )
    np.testing.assert_array_equal(never.choice, free.choice)
    assert never.filter_released == demand.n_steps
    with pytest.raises(ValueError, match="candidate_filter"):
        ecms.run_pass(params, demand, 0.3, 3.0, grid, candidate_filter=0.5)


def test_methods_and_inputs_are_checked(params, short):
    demand, grid = short
    with pytest.raises(ValueError, match="method"):
        ecms.run_pass(params, demand, 0.6, 3.0, grid, method="newton")
    with pytest.raises(ValueError, match="soc_initial"):
        ecms.run_pass(params, demand, 1.2, 3.0, grid)
    with pytest.raises(ValueError, match="equivalence_factor"):
        ecms.run_pass(params, demand, 0.6, -1.0, grid)


def test_the_result_of_a_pass_is_its_replay(params, udds, short):
    demand, grid = short
    chosen = ecms.run_pass(params, demand, 0.6, 3.1, grid)
    result = ecms.pass_result(
        params,
        udds.head(200),
        chosen,
        0.6,
        strategy="test",
        diagnostics={"marker": 1},
        soc_final_target=0.6,
        soc_trajectory=chosen.soc,
    )
    summary = result.summary
    assert (
        summary["status"] == "ok"
        and summary["strategy"] == "test"
        and result.diagnostics["marker"] == 1
    )
    assert summary["soc_final"] == pytest.approx(chosen.soc_final, abs=1e-9)
    assert summary["soc_final_error"] == pytest.approx(chosen.soc_final - 0.6, abs=1e-9)
    engine_on, _, _ = chosen.decisions()
    np.testing.assert_array_equal(result.timeseries["engine_on"].to_numpy(bool), engine_on)


def test_a_stopped_pass_is_an_infeasible_result_that_says_where(params, absurd_launch):
    demand = pt.cycle_demand(params, absurd_launch)
    chosen = ecms.run_pass(params, demand, 0.05, 3.0, ecms.ratio_grid(params, 81))
    assert not chosen.ok and chosen.stopped_at == 1
    summary = ecms.pass_result(params, absurd_launch, chosen, 0.05, strategy="test").summary
    assert summary["status"] == "infeasible"
    assert summary["message"].startswith("step 1 (t = 1 s, v = 14.4 km/h): ")
    assert math.isfinite(summary["fuel_g"])


def test_the_docs_example_of_a_law_runs():
    """docs/ecms.md, "Building an ECMS law on the public pass", executed as written."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[3] / "docs" / "ecms.md").read_text()
    section = text.split("## Building an ECMS law on the public pass", 1)[1]
    code = re.search(r"```python\n(.*?)\n```", section, flags=re.S).group(1)
    scope = {}
    exec(compile(code, "docs/ecms.md", "exec"), scope)
    chosen, result = scope["chosen"], scope["result"]
    assert chosen.ok and result.summary["status"] == "ok"
    assert result.summary["strategy"] == "my-ecms"
    np.testing.assert_allclose(chosen.factor, 3.0 + 20.0 * (0.6 - chosen.soc[:-1]))
