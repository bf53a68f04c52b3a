"""The two-process backward pass equals the serial one and reports a failing worker."""

import os

import numpy as np
import pytest

from psfhv_opt.strategies import dp
from psfhv_opt.strategies.dp import pipeline, stages

pytestmark = pytest.mark.skipif(not pipeline.second_process_available(2),
                                reason="the second process is forked (Linux)")


def test_two_process_backward_equals_the_serial_one(params, udds):
    """A forked second process computing stages ahead of the recursion gives the serial
    cost-to-go to the bit (coarse steps, steps at rest and the fine endgame), and the
    same DP result."""
    problem = dp.build_problem(params, udds.head(250), 0.6, soc_grid=81, ratio_grid=21)
    serial = dp.backward(problem, workers=1)
    both = dp.backward(problem, workers=2)
    assert problem.at_rest.any() and problem.fine_steps.any()
    for k, (a, b) in enumerate(zip(serial, both)):
        assert a.values.dtype == b.values.dtype and np.array_equal(a.values, b.values), \
            f"step {k}"
    one = dp.solve(params, udds.head(250), 0.6, soc_grid=81, ratio_grid=21, workers=1)
    two = dp.solve(params, udds.head(250), 0.6, soc_grid=81, ratio_grid=21, workers=2)
    assert one.summary["fuel_g"] == two.summary["fuel_g"]


def test_two_process_backward_reports_a_failing_worker(params, udds, monkeypatch):
    """An exception in the forked process stops the recursion with its traceback; this
    process neither hangs nor returns values."""
    problem = dp.build_problem(params, udds.head(60), 0.6, soc_grid=41, ratio_grid=11)
    stage, parent = stages.stage, os.getpid()

    def failing(problem, k, off=None, nodes=None):
        if os.getpid() != parent and k < 30:
            raise FloatingPointError("injected failure")
        return stage(problem, k, off, nodes)

    monkeypatch.setattr(stages, "stage", failing)
    with pytest.raises(RuntimeError, match="injected failure"):
        dp.backward(problem, workers=2)


def test_a_slow_second_process_leaves_the_stages_to_this_one(params, udds, monkeypatch):
    """If the second process gets no CPU, this process computes the stages itself (it
    never waits for the pipe) and the values are still the serial ones."""
    import time

    problem = dp.build_problem(params, udds.head(80), 0.6, soc_grid=41, ratio_grid=11)
    serial = dp.backward(problem, workers=1)
    stage, parent = stages.stage, os.getpid()

    def stalled(problem, k, off=None, nodes=None):
        if os.getpid() != parent:
            time.sleep(0.5)
        return stage(problem, k, off, nodes)

    monkeypatch.setattr(stages, "stage", stalled)
    both = dp.backward(problem, workers=2)
    for a, b in zip(serial[:-1], both[:-1]):
        assert np.array_equal(a.values, b.values)
