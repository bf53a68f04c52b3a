"""The ECMS pass body on hand-made candidate tables."""

import math

import numpy as np

from psfhv_opt.strategies.ecms.step_loop import StepCandidates, choose_steps

# Three candidates per step: fuel only, storage only, a mix [W]; the SOC falls by the
# storage power over an E_max of 1e4 J per 1 s step.
FUEL_W = np.array([3000.0, 0.0, 1500.0])
STORAGE_W = np.array([-500.0, 1000.0, 400.0])
E_MAX_J = 1e4


def table_candidates(calls, floor=0.0, dead_step=None):
    """Candidates admissible while the SOC stays above ``floor``; none at ``dead_step``."""

    def candidates(k, soc, carry):
        calls.append((k, soc, carry))
        soc_next = soc - STORAGE_W / E_MAX_J
        admissible = (soc_next >= floor) & (k != dead_step)
        return StepCandidates(
            FUEL_W, STORAGE_W, soc_next, admissible, carry=np.array([10.0, 20.0, 30.0]) + k
        )

    return candidates


def test_each_step_takes_the_least_equivalent_power():
    # s = 1: costs 2500, 1000, 1900 -> storage only; s = 4: 1000, 4000, 3100 -> fuel only
    factors = []

    def factor(k, soc):
        factors.append((k, soc))
        return 1.0 if k < 2 else 4.0

    calls = []
    chosen = choose_steps(range(4), 0.5, table_candidates(calls), factor, carry=-1.0)
    assert list(chosen.choice) == [1, 1, 0, 0]
    np.testing.assert_allclose(chosen.soc, [0.5, 0.4, 0.3, 0.35, 0.4])
    assert list(chosen.factor) == [1.0, 1.0, 4.0, 4.0]
    assert chosen.stopped_at == -1 and chosen.carry == 10.0 + 3
    # candidates see the SOC reached and the previous choice's carry; s is asked once a step
    assert [c[0] for c in calls] == [0, 1, 2, 3]
    np.testing.assert_allclose([c[1] for c in calls], chosen.soc[:-1])
    assert calls[0][2] == -1.0 and calls[1][2] == 20.0 and calls[3][2] == 12.0
    assert factors == [(k, soc) for k, soc, _ in calls]


def test_a_floor_moves_the_choice_to_the_next_cheapest():
    # s = 0.5: costs 2750, 500, 1700. Storage only (-0.1 SOC) until it would cross the
    # floor 0.2, then the mix (-0.04), then fuel only (+0.05) to climb back.
    chosen = choose_steps(range(5, 11), 0.45, table_candidates([], floor=0.2), lambda k, soc: 0.5)
    assert list(chosen.choice) == [1, 1, 2, 0, 2, 0]
    np.testing.assert_allclose(chosen.soc, [0.45, 0.35, 0.25, 0.21, 0.26, 0.22, 0.27])


def test_stops_at_the_first_step_without_an_admissible_candidate():
    calls = []
    chosen = choose_steps(
        range(5, 10), 0.9, table_candidates(calls, dead_step=7), lambda k, soc: 1.0, carry=math.nan
    )
    assert chosen.stopped_at == 7
    assert list(chosen.choice) == [1, 1, -1, -1, -1]
    np.testing.assert_allclose(chosen.soc[:3], [0.9, 0.8, 0.7])
    assert np.isnan(chosen.soc[3:]).all() and np.isnan(chosen.factor[2:]).all()
    assert chosen.carry == 20.0 + 6  # the last choice made
    assert [c[0] for c in calls] == [5, 6, 7]  # nothing after the stop is evaluated
