"""The Strategy protocol: the registry's names, capabilities and options dataclasses; one
clear error for an unknown option of any strategy; the lists derived from it."""

import dataclasses
import inspect
import math

import pytest

from psfhv_opt.compare import COMPARE_STRATEGIES
from psfhv_opt.result import Result, Status, Summary
from psfhv_opt.strategies import (
    REFERENCE,
    STRATEGIES,
    Capabilities,
    get_strategy,
    run_strategy,
    strategy_names,
)
from psfhv_opt.strategies.nlp import SCHEDULES


@pytest.mark.parametrize("name", sorted(STRATEGIES))
def test_an_unknown_option_is_one_clear_error(params, udds, name):
    with pytest.raises(
        ValueError,
        match=rf"strategy '{name}': unknown option\(s\) "
        r"\['bogus_option'\]; allowed: ",
    ):
        run_strategy(name, params, udds.head(3), 0.6, bogus_option=1)


@pytest.mark.parametrize("name", sorted(STRATEGIES))
def test_the_options_dataclass_is_the_signature_of_solve(name):
    spec = get_strategy(name)
    keyword = {
        n: p.default
        for n, p in inspect.signature(spec.solve).parameters.items()
        if p.kind is p.KEYWORD_ONLY
    }
    assert spec.option_names == tuple(keyword)
    defaults = spec.make_options()
    assert dataclasses.is_dataclass(defaults)
    assert {f.name: getattr(defaults, f.name) for f in dataclasses.fields(defaults)} == keyword
    with pytest.raises(dataclasses.FrozenInstanceError):
        defaults.progress = True
    with pytest.raises(ValueError, match="unknown option"):
        spec.make_options(not_an_option=1)
    assert "progress" in spec.option_names  # every strategy can show its progress


def test_an_options_dataclass_runs_the_strategy(params, udds):
    cycle = udds.head(60)
    spec = get_strategy("dp")
    via_options = spec(params, cycle, 0.6, options=spec.make_options(soc_grid=61, ratio_grid=11))
    via_keywords = run_strategy("dp", params, cycle, 0.6, soc_grid=61, ratio_grid=11)
    assert via_options.summary["fuel_g"] == via_keywords.summary["fuel_g"]
    assert via_options.diagnostics["dp_soc_grid"] == 61


def test_the_capabilities_say_what_each_strategy_does():
    for name, spec in STRATEGIES.items():
        assert isinstance(spec.capabilities, Capabilities)
        # a strategy that corrects its fuel to equal final SOC has the option that does it
        assert spec.capabilities.corrects_soc == ("soc_correction" in spec.option_names), name
        # a strategy that runs DP itself takes DP's grids
        if spec.capabilities.needs_dp and name != REFERENCE:
            assert {"soc_grid", "ratio_grid"} <= set(spec.option_names), name
    assert strategy_names(causal=True) == ("adaptive-ecms", "launch-reserve-ecms")
    assert REFERENCE in strategy_names(needs_dp=True)
    with pytest.raises(ValueError, match="unknown capabilities"):
        strategy_names(is_fast=True)


def test_the_lists_are_derived_from_the_registry():
    assert COMPARE_STRATEGIES == tuple(STRATEGIES)
    assert SCHEDULES == strategy_names(provides_schedule=True) == ("ecms", "adaptive-ecms", "dp")
    with pytest.raises(ValueError, match="allowed values are ecms, adaptive-ecms"):
        get_strategy("mpc")


def test_listing_the_strategies_does_not_load_casadi():
    """The registry names the NLP without importing it (CasADi loads on first use)."""
    import subprocess
    import sys

    code = (
        "import sys; from psfhv_opt.strategies import STRATEGIES; "
        "print(sorted(STRATEGIES)); print('casadi' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split("\n")
    assert "nlp" in out[0] and out[1] == "False"


def test_a_summary_is_built_once(params, udds):
    result = run_strategy("dp", params, udds.head(60), 0.6, soc_grid=61, ratio_grid=11)
    assert isinstance(result.summary, Summary) and isinstance(result.status, Status)
    with pytest.raises(TypeError, match="read-only"):
        result.summary["status"] = "failed"
    with pytest.raises(TypeError, match="read-only"):
        result.summary.update(fuel_g=0.0)
    with pytest.raises(TypeError, match="read-only"):
        result.diagnostics["dp_soc_grid"] = 3
    # the strategy's numbers sit in their own field, the common ones at the top
    assert "dp_soc_grid" in result.diagnostics and "dp_soc_grid" not in result.summary
    assert math.isfinite(result.summary["wall_s"]) and result.summary["wall_s"] > 0


def test_a_status_is_its_stored_string(tmp_path, params, udds):
    assert Status.SOC_WINDOW_MISSED == "soc_window_missed" and str(Status.OK) == "ok"
    assert {s.value for s in Status} == {
        "ok",
        "infeasible",
        "soc_window_missed",
        "failed",
        "not_converged",
        "timeout",
        "error",
        "infeasible_design",
    }
    result = run_strategy("ecms", params, udds.head(60), 0.6, equivalence_factor=3.0)
    payload = result.to_json_dict()
    assert payload["status"] == "ok" and type(payload["status"]) is str
    back = Result.load(result.save(tmp_path / "run.parquet"))
    assert back.status is Status.OK and back.diagnostics["equivalence_factor"] == 3.0


def test_a_file_written_before_the_diagnostics_field_reads(tmp_path, params, udds):
    """A flat summary (every key at the top, as files were written before) is split."""
    import json

    result = run_strategy("ecms", params, udds.head(60), 0.6, equivalence_factor=3.0)
    path = result.save(tmp_path / "old.csv")
    flat = {k: v for k, v in result.to_json_dict().items() if k != "diagnostics"}
    flat.update(result.to_json_dict()["diagnostics"])
    path.with_suffix(".json").write_text(json.dumps(flat))
    back = Result.load(path)
    assert back.diagnostics["equivalence_factor"] == 3.0 and back.summary[
        "fuel_g"
    ] == pytest.approx(result.summary["fuel_g"])
