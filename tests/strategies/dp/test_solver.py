"""dp.solve end to end: a consistent replay, DP <= tuned ECMS, the CLI and the grid study."""

import json

import numpy as np
import pytest

from psfhv_opt.cli import main
from psfhv_opt.result import JSON_KEYS
from psfhv_opt.strategies import dp, run_strategy


def test_forward_replay_is_consistent(params, udds):
    cycle = udds.head(400)
    result = dp.solve(params, cycle, 0.5, soc_grid=101, ratio_grid=21)
    s = result.summary
    assert s["status"] == "ok", s["message"]
    assert abs(s["soc_final"] - 0.5) <= s["diagnostics"]["soc_final_tol"]
    energy = s["energy_mj"]
    assert abs(energy["closure_residual"]) < 5e-3 * energy["fuel"]
    # the value function predicts the replayed fuel to within the interpolation error
    assert s["fuel_g"] == pytest.approx(s["diagnostics"]["dp_value_function_fuel_g"], rel=0.03)
    assert s["diagnostics"]["dp_soc_grid"] == 101 and s["diagnostics"]["dp_ratio_grid"] == 21
    ts = result.timeseries
    assert set(ts["engine_on"].unique()) == {False, True}  # both modes are used


def test_unknown_option_raises(params, tiny_cycle):
    with pytest.raises(ValueError, match=r"strategy 'dp': unknown option\(s\) \['soc_grids'\]"):
        run_strategy("dp", params, tiny_cycle, 0.6, soc_grids=101)
    with pytest.raises(ValueError, match="backend = 'cuda': allowed values are auto, numpy, jax"):
        dp.solve(params, tiny_cycle, 0.6, backend="cuda")


# Coarse grids keep the suite fast. Tuned ECMS lies 42.9 % (UDDS) and 18.0 % (HWFET) above
# converged DP (827.4 / 579.0 g and 585.2 / 495.9 g, the README table at 2401 x 101 with the
# held mode and the boundary cost-to-go, pinned by tests/reference/behaviour.json); DP on
# 101 x 21 lies 8.4 % and 0.8 % above it (627.60 g and 499.78 g: the residual grid error
# near SOC 0, docs/dp.md, grid convergence). So tuned ECMS is expected 1.429/1.084 - 1 =
# 31.8 % and 1.180/1.008 - 1 = 17.1 % above the coarse DP, within +-5 points for the
# +-1-2 % landing noise of tuned ECMS (docs/ecms.md) and a coarse grid's sensitivity. A
# "DP <= 1.01 x ECMS" could hardly fail while the gap is 18-43 %. Full resolution: -m slow.
_COARSE = {"soc_grid": 101, "ratio_grid": 21}
_COARSE_GAP_PCT = {"UDDS": (26.8, 36.8), "HWFET": (12.1, 22.1)}
#: Tuned ECMS above converged DP [%]: the README gaps +-3 points.
_FULL_GAP_PCT = {"UDDS": (39.9, 45.9), "HWFET": (15.0, 21.0)}


@pytest.mark.parametrize("cycle_name", ["UDDS", "HWFET"])
def test_dp_beats_tuned_ecms(params, cycle_name, request):
    cycle = request.getfixturevalue(cycle_name.lower())
    ecms = run_strategy("ecms", params, cycle, 0.6)
    result = run_strategy("dp", params, cycle, 0.6, **_COARSE)
    assert ecms.ok and result.ok, (ecms.summary["message"], result.summary["message"])
    gap_pct = 100.0 * (ecms.summary["fuel_g"] / result.summary["fuel_g"] - 1.0)
    lo, hi = _COARSE_GAP_PCT[cycle_name]
    assert lo <= gap_pct <= hi
    tol = result.diagnostics["soc_final_tol"]
    for r in (ecms, result):
        assert abs(r.summary["soc_final"] - 0.6) <= max(tol, 2e-3)


@pytest.mark.slow
@pytest.mark.parametrize("cycle_name", ["UDDS", "HWFET"])
def test_dp_beats_tuned_ecms_full_resolution(params, cycle_name, request):
    cycle = request.getfixturevalue(cycle_name.lower())
    ecms = run_strategy("ecms", params, cycle, 0.6)
    result = run_strategy("dp", params, cycle, 0.6)
    assert result.ok
    gap_pct = 100.0 * (ecms.summary["fuel_g"] / result.summary["fuel_g"] - 1.0)
    lo, hi = _FULL_GAP_PCT[cycle_name]
    assert lo <= gap_pct <= hi
    assert abs(result.summary["soc_final"] - 0.6) <= result.diagnostics["soc_final_tol"]


def _short_cycle_csv(tmp_path, udds):
    cycle = udds.head(150)
    path = tmp_path / "short.csv"
    rows = "\n".join(f"{t},{v}" for t, v in zip(cycle.time_s, cycle.speed_mps))
    path.write_text("time_s,speed_mps\n" + rows + "\n")
    return path


def test_cli_run_dp_json_has_the_strategy_keys(tmp_path, capsys, udds):
    path = _short_cycle_csv(tmp_path, udds)
    code = main(
        [
            "run",
            "--strategy",
            "dp",
            "--cycle",
            str(path),
            "--soc-grid",
            "51",
            "--ratio-grid",
            "11",
            "--json",
        ]
    )
    payload = json.loads(capsys.readouterr().out)
    assert code == 0
    assert set(JSON_KEYS) <= set(payload)
    assert payload["strategy"] == "dp" and payload["status"] == "ok"
    main(["run", "--strategy", "ecms", "--cycle", str(path), "--json"])
    ecms = json.loads(capsys.readouterr().out)
    assert set(JSON_KEYS) & set(ecms) == set(JSON_KEYS) & set(payload)


def test_cli_compare_lists_every_strategy(tmp_path, capsys, udds):
    path = _short_cycle_csv(tmp_path, udds)
    code = main(
        ["compare", "--cycle", str(path), "--soc-grid", "51", "--ratio-grid", "11", "--json"]
    )
    payload = json.loads(capsys.readouterr().out)
    assert code == 0
    rows = {row["strategy"]: row for row in payload["rows"]}
    assert {"ecms", "adaptive-ecms", "dp"} <= set(rows)
    assert rows["dp"]["status"] == "ok" and rows["dp"]["gap_to_dp_pct"] == 0.0
    for row in rows.values():
        if row["status"] == "ok":
            assert row["fuel_g"] > 0 and row["wall_s"] >= 0


def test_grid_convergence_study_quick_mode(run_quick_study):
    import pandas as pd

    tmp_path = run_quick_study("dp_grid_convergence")
    assert (tmp_path / "convergence.png").stat().st_size > 0
    assert (tmp_path / "bias.png").stat().st_size > 0
    soc = pd.read_csv(tmp_path / "soc_grid.csv")
    ratio = pd.read_csv(tmp_path / "ratio_grid.csv")
    for method in ("boundary", "linear"):
        rows = soc[soc["cost_to_go"] == method]
        assert list(rows["soc_grid"]) == [26, 51, 101] and (rows["status"] == "ok").all()
    # the ratio grids are nested (6 in 11 in 21 points), so on one SOC grid the optimal
    # value falls as candidates are added (up to the cubic interpolation between the
    # nodes, which is not monotone in the node values: 0.1 %)
    values = ratio["value_function_fuel_g"].to_numpy()
    assert list(ratio["ratio_grid"]) == [6, 11, 21]
    assert np.all(np.diff(values) <= 1e-3 * values[:-1])
    # With the held mode an empty flywheel is no dead end (it is braked to rest and the
    # engine drives), so on this stretch every SOC can be followed: every representation
    # and grid must put the lower edge of the feasible set at SOC 0. (Before the held mode
    # the linear cost-to-go put it more than a 51-node spacing too high; docs/dp.md.)
    edge = pd.read_csv(tmp_path / "feasible_edge.csv")
    for column in ("edge_linear_51", "edge_boundary_51", "edge_boundary_201"):
        assert (edge[column] == 0.0).all(), column


def test_feasible_initial_soc_range_is_reported(params, hard_launch):
    """From SOC 0.6 the hard launch cannot be followed; the summary gives the initial SOCs
    that can, the message says so; a run from just inside that range follows the cycle
    and one from just below it does not (the edge is found inside a cell)."""
    result = dp.solve(params, hard_launch, 0.6, soc_grid=301, ratio_grid=101, soc_spacing="uniform")
    s = result.summary
    assert s["status"] == "infeasible"
    ((lo, hi),) = s["diagnostics"]["soc_initial_feasible_range"]
    assert 0.6 < lo < hi == 1.0
    assert s["message"].endswith(f"hard-launch can be followed from SOC >= {lo:.3f}")
    spacing = 1.0 / 300
    inside = dp.solve(
        params, hard_launch, lo + 0.2 * spacing, soc_grid=301, ratio_grid=101, soc_spacing="uniform"
    ).summary
    assert inside["status"] != "infeasible" and inside["soc_final"] >= 0.0
    feasible_range = s["diagnostics"]["soc_initial_feasible_range"]
    assert inside["diagnostics"]["soc_initial_feasible_range"] == feasible_range
    below = dp.solve(
        params, hard_launch, lo - 0.2 * spacing, soc_grid=301, ratio_grid=101, soc_spacing="uniform"
    ).summary
    assert below["status"] == "infeasible"


def test_no_initial_soc_can_follow_an_absurd_launch(params, absurd_launch):
    s = dp.solve(params, absurd_launch, 0.6, soc_grid=101, ratio_grid=21).summary
    assert s["status"] == "infeasible" and s["diagnostics"]["soc_initial_feasible_range"] == []
    assert s["message"].endswith("absurd can be followed from no SOC")


def test_feasible_range_text():
    from psfhv_opt.strategies.dp.solver import feasible_range_text

    assert feasible_range_text("X", [(0.25, 1.0)]) == "X can be followed from SOC >= 0.250"
    assert (
        feasible_range_text("X", [(0.1, 0.2), (0.5, 1.0)])
        == "X can be followed from SOC in [0.100, 0.200] or [0.500, 1.000]"
    )
    assert feasible_range_text("X", []) == "X can be followed from no SOC"


def test_cli_run_dp_says_from_which_soc_the_cycle_can_be_followed(tmp_path, capsys, hard_launch):
    path = tmp_path / "hard.csv"
    rows = "\n".join(f"{t},{v}" for t, v in zip(hard_launch.time_s, hard_launch.speed_mps))
    path.write_text("time_s,speed_mps\n" + rows + "\n")
    code = main(
        ["run", "--strategy", "dp", "--cycle", str(path), "--soc-grid", "201", "--ratio-grid", "51"]
    )
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 1
    assert "infeasible" in err and "can be followed from SOC >= 0." in err


def test_auto_backend_takes_the_scan_only_where_jax_is_installed_and_the_problem_is_large(
    params, udds, monkeypatch
):
    from psfhv_opt.strategies.dp import solver

    large = dp.build_problem(params, udds, 0.6, soc_grid=1001, ratio_grid=101)
    small = dp.build_problem(params, udds.head(60), 0.6, soc_grid=51, ratio_grid=11)
    monkeypatch.delenv(solver.BACKEND_ENV, raising=False)
    monkeypatch.setattr(solver, "_compiled_available", lambda: True)
    assert solver.resolve_backend("auto", large) == "jax"
    assert solver.resolve_backend("auto", small) == "auto"  # numpy, with the reason noted
    assert solver.resolve_backend("numpy", large) == "numpy"
    monkeypatch.setattr(solver, "_compiled_available", lambda: False)
    assert solver.resolve_backend("auto", large) == "auto"
    monkeypatch.setenv(solver.BACKEND_ENV, "numpy")
    assert solver.resolve_backend("auto", large) == "numpy"
    monkeypatch.setenv(solver.BACKEND_ENV, "cuda")
    with pytest.raises(ValueError, match="PSFHV_OPT_DP_BACKEND = 'cuda'"):
        solver.resolve_backend("auto", large)
