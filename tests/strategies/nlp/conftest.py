"""Fixtures of the NLP tests: the first 200 s of UDDS, DP on it, and the NLP on DP's schedule."""

import pytest

from psfhv_opt.strategies import nlp, run_strategy


@pytest.fixture(scope="session")
def soc_short():
    """Initial SOC of the short-cycle tests: DP is charge-sustaining on the first 200 s of
    UDDS from here."""
    return 0.4


@pytest.fixture(scope="session")
def short(udds):
    return udds.head(200)


@pytest.fixture(scope="session")
def dp_short(params, short, soc_short):
    result = run_strategy("dp", params, short, soc_short)
    assert result.ok, result.summary["message"]
    return result


@pytest.fixture(scope="session")
def nlp_short(params, short, dp_short, soc_short):
    # The same terminal SOC as DP reached (inside DP's +-1e-3 window): the same constraints.
    return nlp.solve(
        params, short, soc_short, schedule=dp_short, soc_final=dp_short.summary["soc_final"]
    )
