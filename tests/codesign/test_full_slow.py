"""The full co-design of studies/codesign.toml from the paper's design and the envelope
sensitivities on full UDDS (slow: about 10 min and 3 min on 2 idle cores; run with
``-m slow``)."""

from pathlib import Path

import pytest

from psfhv_opt import codesign
from psfhv_opt.codesign.outer import cycle_terms
from psfhv_opt.codesign.problem import CycleTerm
from psfhv_opt.codesign.sensitivity import fd_check_nlp, sensitivities
from psfhv_opt.codesign.verify import fuel_check, performance_check

STUDY = Path(__file__).resolve().parents[2] / "studies" / "codesign.toml"

pytestmark = pytest.mark.slow


def test_full_codesign_from_the_paper_design_is_confirmed_by_dp_and_performance():
    config = codesign.load_config(STUDY)
    terms = cycle_terms(config)
    runs, _ = codesign.run_starts(config, ["paper"])
    run = codesign.best_run(runs)
    assert run.status == "ok" and config.space.contains(run.theta, rtol=1e-7)
    base_t = performance_check(config, config.base, None)["t_0_100_s"]
    check = codesign.verify_design(config, run.theta, terms, base_t)
    # `psfhv-opt performance` accepts it: every margin >= 0 (top speed, grade, 0-100, screen).
    assert check["performance"]["ok"], check["performance"]["margins"]
    # DP on the converged grid confirms the gain over the paper's design.
    paper = fuel_check(config, config.base, terms)
    assert check["fuel"]["dp_combined_l_per_100km"] < paper["dp_combined_l_per_100km"]
    assert check["fuel"]["nlp_combined_l_per_100km"] < paper["nlp_combined_l_per_100km"]


def test_envelope_sensitivities_on_full_udds_match_central_differences(params, udds):
    terms = [CycleTerm("UDDS", udds, 1.0)]
    sens = sensitivities(params, terms, 0.6)
    checks = fd_check_nlp(sens, terms, 0.6)
    assert (checks["status"] == "ok").all()
    # All six, at Ipopt's success status, within 2 % (issue 23 item 6).
    assert checks["passed"].all(), checks
