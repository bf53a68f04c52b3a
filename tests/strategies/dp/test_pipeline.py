"""The two-process backward pass equals the serial one and reports a failing worker.

The tests call the two-process pass itself: :func:`dp.backward` does not fork once jax is
imported (as it is when tests/compiled ran first). Its second process runs numpy stages
only and never calls into JAX, so JAX's warning about the fork does not apply here."""

import os
import sys

import numpy as np
import pytest

from psfhv_opt.strategies import dp
from psfhv_opt.strategies.dp import pipeline, stages

pytestmark = [
    pytest.mark.skipif(
        not sys.platform.startswith("linux"), reason="the second process is forked (Linux)"
    ),
    pytest.mark.filterwarnings("ignore:os.fork\\(\\) was called:RuntimeWarning"),
]


def test_two_process_backward_equals_the_serial_one(params, udds):
    """A forked second process computing stages ahead of the recursion gives the serial
    cost-to-go to the bit (coarse steps, steps at rest and the fine endgame), and the
    same DP result."""
    problem = dp.build_problem(params, udds.head(250), 0.6, soc_grid=81, ratio_grid=21)
    serial = dp.backward(problem, workers=1)
    both = pipeline.backward_pipelined(problem, False)
    assert problem.at_rest.any() and problem.fine_steps.any()
    for k, (a, b) in enumerate(zip(serial, both)):
        assert a.values.dtype == b.values.dtype and np.array_equal(a.values, b.values), f"step {k}"
    one = dp.solve(params, udds.head(250), 0.6, soc_grid=81, ratio_grid=21, workers=1)
    two = dp.solve(params, udds.head(250), 0.6, soc_grid=81, ratio_grid=21, workers=2)
    assert one.summary["fuel_g"] == two.summary["fuel_g"]
    assert two.diagnostics["dp_workers"] == (1 if pipeline.jax_loaded() else 2)


def test_no_fork_once_jax_is_imported(params, udds, monkeypatch):
    """With jax in the process, two workers asked for run as one (no fork)."""
    problem = dp.build_problem(params, udds.head(60), 0.6, soc_grid=41, ratio_grid=11)
    monkeypatch.setitem(sys.modules, "jax", sys.modules.get("jax", object()))
    assert not pipeline.second_process_available(2)
    assert dp.recursion.effective_workers(problem, 2) == 1
    assert dp.recursion.default_workers(problem) == 1


def test_two_process_backward_reports_a_failing_worker(params, udds, monkeypatch):
    """An exception in the forked process stops the recursion with its traceback; this
    process neither hangs nor returns values."""
    problem = dp.build_problem(params, udds.head(60), 0.6, soc_grid=41, ratio_grid=11)
    stage, parent = stages.stage, os.getpid()

    def failing(problem, k, off=None, nodes=None, **options):
        if os.getpid() != parent and k < 30:
            raise FloatingPointError("injected failure")
        return stage(problem, k, off, nodes, **options)

    monkeypatch.setattr(stages, "stage", failing)
    with pytest.raises(RuntimeError, match="injected failure"):
        pipeline.backward_pipelined(problem, False)


def test_a_slow_second_process_leaves_the_stages_to_this_one(params, udds, monkeypatch):
    """If the second process gets no CPU, this process computes the stages itself (it
    never waits for the pipe) and the values are still the serial ones."""
    import time

    problem = dp.build_problem(params, udds.head(80), 0.6, soc_grid=41, ratio_grid=11)
    serial = dp.backward(problem, workers=1)
    stage, parent = stages.stage, os.getpid()

    def stalled(problem, k, off=None, nodes=None, **options):
        if os.getpid() != parent:
            time.sleep(0.5)
        return stage(problem, k, off, nodes, **options)

    monkeypatch.setattr(stages, "stage", stalled)
    both = pipeline.backward_pipelined(problem, False)
    for a, b in zip(serial[:-1], both[:-1]):
        assert np.array_equal(a.values, b.values)
