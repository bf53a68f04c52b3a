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
    assert abs(s["soc_final"] - 0.5) <= s["soc_final_tol"]
    energy = s["energy_mj"]
    assert abs(energy["closure_residual"]) < 5e-3 * energy["fuel"]
    # the value function predicts the replayed fuel to within the interpolation error
    assert s["fuel_g"] == pytest.approx(s["dp_value_function_fuel_g"], rel=0.03)
    assert s["dp_soc_grid"] == 101 and s["dp_ratio_grid"] == 21
    ts = result.timeseries
    assert set(ts["engine_on"].unique()) == {False, True}  # both modes are used


def test_unknown_option_raises(params, tiny_cycle):
    with pytest.raises(ValueError, match="unknown option"):
        dp.solve(params, tiny_cycle, 0.6, soc_grids=101)
    with pytest.raises(ValueError, match="backend = 'cuda': allowed values are numpy, jax"):
        dp.solve(params, tiny_cycle, 0.6, backend="cuda")


# Coarse grids keep the suite fast. Tuned ECMS lies 42.8 % (UDDS) and 18.0 % (HWFET) above
# converged DP (the README table, pinned by tests/reference/behaviour.json); DP on 101 x 21
# lies 12.3 % and 1.7 % above converged DP (the first-order grid bias of docs/dp.md, grid
# convergence; on UDDS 23.0 % before the held mode: SOC 0 is now a state DP leaves by a
# start from rest, read exactly on node 0). So tuned ECMS is expected 1.428/1.123 - 1 =
# 27.1 % and 1.180/1.017 - 1 = 16.0 % above the coarse DP, within +-5 points for the
# +-1-2 % landing noise of tuned ECMS (docs/ecms.md) and a coarse grid's sensitivity. A
# "DP <= 1.01 x ECMS" could hardly fail while the gap is 18-43 %. Full resolution: -m slow.
_COARSE = {"soc_grid": 101, "ratio_grid": 21}
_COARSE_GAP_PCT = {"UDDS": (22.1, 32.1), "HWFET": (11.0, 21.0)}
#: Tuned ECMS above converged DP [%]: the pinned README gaps +-3 points.
_FULL_GAP_PCT = {"UDDS": (39.8, 45.8), "HWFET": (15.0, 21.0)}


@pytest.mark.parametrize("cycle_name", ["UDDS", "HWFET"])
def test_dp_beats_tuned_ecms(params, cycle_name, request):
    cycle = request.getfixturevalue(cycle_name.lower())
    ecms = run_strategy("ecms", params, cycle, 0.6)
    result = run_strategy("dp", params, cycle, 0.6, **_COARSE)
    assert ecms.ok and result.ok, (ecms.summary["message"], result.summary["message"])
    gap_pct = 100.0 * (ecms.summary["fuel_g"] / result.summary["fuel_g"] - 1.0)
    lo, hi = _COARSE_GAP_PCT[cycle_name]
    assert lo <= gap_pct <= hi
    tol = result.summary["soc_final_tol"]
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
    assert abs(result.summary["soc_final"] - 0.6) <= result.summary["soc_final_tol"]


def _short_cycle_csv(tmp_path, udds):
    cycle = udds.head(150)
    path = tmp_path / "short.csv"
    rows = "\n".join(f"{t},{v}" for t, v in zip(cycle.time_s, cycle.speed_mps))
    path.write_text("time_s,speed_mps\n" + rows + "\n")
    return path


def test_cli_run_dp_json_has_the_strategy_keys(tmp_path, capsys, udds):
    path = _short_cycle_csv(tmp_path, udds)
    code = main(["run", "--strategy", "dp", "--cycle", str(path), "--soc-grid", "51",
                 "--ratio-grid", "11", "--json"])
    payload = json.loads(capsys.readouterr().out)
    assert code == 0
    assert set(JSON_KEYS) <= set(payload)
    assert payload["strategy"] == "dp" and payload["status"] == "ok"
    main(["run", "--strategy", "ecms", "--cycle", str(path), "--json"])
    ecms = json.loads(capsys.readouterr().out)
    assert set(JSON_KEYS) & set(ecms) == set(JSON_KEYS) & set(payload)


def test_cli_compare_lists_every_strategy(tmp_path, capsys, udds):
    path = _short_cycle_csv(tmp_path, udds)
    code = main(["compare", "--cycle", str(path), "--soc-grid", "51", "--ratio-grid", "11",
                 "--json"])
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
    soc = pd.read_csv(tmp_path / "soc_grid.csv")
    ratio = pd.read_csv(tmp_path / "ratio_grid.csv")
    assert list(soc["soc_grid"]) == [26, 51, 101] and (soc["status"] == "ok").all()
    # the ratio grids are nested (6 in 11 in 21 points), so on one SOC grid the optimal
    # value can only fall as candidates are added
    values = ratio["value_function_fuel_g"].to_numpy()
    assert list(ratio["ratio_grid"]) == [6, 11, 21]
    assert np.all(np.diff(values) <= 1e-3 * values[:-1])
