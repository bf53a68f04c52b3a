"""The equivalence-factor search on functions whose root is known, and the pass tuner."""

import math

import numpy as np
import pytest

from psfhv_opt.strategies.ecms.passes import EcmsPass
from psfhv_opt.strategies.ecms.tuning import PassTuner, find_equivalence_factor

LIMITS = (1e-3, 100.0)


class Counted:
    """f(s), recording each s asked."""

    def __init__(self, f):
        self.f, self.asked = f, []

    def __call__(self, s):
        self.asked.append(s)
        return self.f(s)


def search(f, bracket=(2.9, 3.2), tol=1e-3, resolution=1e-3, **kwargs):
    return find_equivalence_factor(
        f, bracket, tol=tol, limits=LIMITS, max_iter=60, resolution=resolution, **kwargs
    )


def test_a_smooth_rising_error_converges_within_tol():
    f = Counted(lambda s: 0.1 * math.tanh(s - 3.05))
    found = search(f)
    assert found.converged and found.message == ""
    assert abs(f(found.s)) <= 1e-3
    assert len(f.asked) <= 6  # two ends, then regula falsi near a straight line


@pytest.mark.parametrize("root", [0.4, 1.7, 7.0, 60.0])
def test_the_bracket_is_widened_to_a_root_outside_it(root):
    f = Counted(lambda s: 0.05 * (s - root))
    found = search(f)
    assert found.converged
    assert found.s == pytest.approx(root, abs=0.02 + 1e-3)
    assert all(LIMITS[0] <= s <= LIMITS[1] for s in f.asked)


def test_a_jump_across_the_window_returns_the_end_that_ends_high():
    """The final SOC jumps from -0.02 to +0.03 at s = 3.1: no s lands within 1e-3, the
    bracket collapses to the resolution and the end with a positive error is returned."""
    jump = 3.1
    found = search(lambda s: -0.02 + 0.001 * (s - 3.0) if s < jump else 0.03)
    assert not found.converged and "jumps across" in found.message
    assert jump <= found.s <= jump * (1 + 1e-3)


def test_no_sign_change_within_the_limits_is_reported():
    found = search(lambda s: -0.2)
    assert not found.converged and found.message.startswith("no bracket")
    assert "charge-sustaining" in found.message


def test_an_infeasible_pass_ends_the_search():
    found = search(lambda s: math.nan)
    assert not found.converged and found.message == "infeasible"


def test_a_proxy_end_is_bisected():
    """Below s = 3 the pass stops at an empty store: its error is only a sign (-0.6).
    Regula falsi on that value would step next to the proxy end; bisection halves."""
    f = Counted(lambda s: -0.6 if s < 3.0 else 0.2 * (s - 3.05))
    found = search(f, bracket=(2.0, 4.0), tol=1e-4, is_proxy=lambda s: s < 3.0)
    assert found.converged
    assert f.asked[2] == 3.0  # the midpoint of (2, 4), not the secant point 3.5
    assert found.s == pytest.approx(3.05, abs=1e-3)


def fake_pass(soc_final=None, bound=0):
    soc = np.array([0.6, 0.6 if soc_final is None else soc_final])
    return EcmsPass(
        3.0,
        np.array([1.0]),
        np.array([0]),
        soc,
        np.array([3.0]),
        stopped_at=-1 if soc_final is not None else 0,
        soc_bound=bound,
    )


def test_the_tuner_maps_a_stop_to_its_bound_and_runs_each_s_once():
    runs = []
    outcomes = {
        2.0: fake_pass(bound=-1),
        3.0: fake_pass(0.62),
        4.0: fake_pass(bound=1),
        5.0: fake_pass(bound=0),
    }

    def run(s):
        runs.append(s)
        return outcomes[s]

    tuner = PassTuner(run, soc_target=0.6)
    assert tuner(2.0) == pytest.approx(-0.6) and tuner.is_proxy(2.0)
    assert tuner(3.0) == pytest.approx(0.02) and not tuner.is_proxy(3.0)
    assert tuner(4.0) == pytest.approx(0.4)
    assert math.isnan(tuner(5.0))  # a stop not at a SOC bound
    tuner(3.0)
    assert runs == [2.0, 3.0, 4.0, 5.0]
    assert [s for s, _ in tuner.history] == runs
