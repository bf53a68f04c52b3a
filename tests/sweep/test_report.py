"""The sweep report: the Pareto front, the ECMS-vs-DP gap against hand-computed rows, and the
CLI's sweep and sweep-report."""

import numpy as np
import pandas as pd

from psfhv_opt.cli import main
from psfhv_opt.sweep import ResultStore, sweep_report
from psfhv_opt.sweep.report import pareto_front


def test_pareto_front_keeps_only_non_dominated_points():
    rng = np.random.default_rng(4)
    pts = pd.DataFrame({"t": rng.uniform(6, 12, 200), "f": rng.uniform(4, 9, 200)})
    front = pareto_front(pts, "t", "f")
    for _, p in front.iterrows():
        assert not (
            (pts["t"] <= p["t"])
            & (pts["f"] <= p["f"])
            & ((pts["t"] < p["t"]) | (pts["f"] < p["f"]))
        ).any()
    others = pts.drop(front.index)
    for _, q in others.iterrows():
        assert ((front["t"] <= q["t"]) & (front["f"] <= q["f"])).any()


def test_report_gap_table_against_hand_computed_gap(tmp_path):
    # the report reads stored rows only, so hand-made rows with known fuel test it exactly
    store = ResultStore(tmp_path)
    for i, (fe, fd) in enumerate([(110.0, 100.0), (95.0, 95.0), (130.0, 120.0)]):
        for strategy, fuel in (("ecms", fe), ("dp", fd)):
            store.write_row(
                {
                    "key": f"{strategy}{i}",
                    "design_id": f"d{i}",
                    "design_set": "g",
                    "cycle": "UDDS",
                    "strategy": strategy,
                    "status": "ok",
                    "message": "",
                    "fuel_g": fuel,
                    "fuel_l_per_100km": fuel / 20,
                    "soc_final": 0.6,
                    "k1": 0.34 + 0.01 * i,
                    "k3": 0.33,
                }
            )
    (tmp_path / "manifest.json").write_text('{"swept_fields": ["k1", "k3"]}')
    written = sweep_report(tmp_path)
    gap = pd.read_csv(tmp_path / "report" / "gap.csv").sort_values("design_id")
    assert np.allclose(gap["gap_pct"], [10.0, 0.0, 100 * 10 / 120])
    top = pd.read_csv(tmp_path / "report" / "top_designs.csv")
    assert list(top["design_id"]) == ["d1", "d0", "d2"]
    assert (tmp_path / "report" / "gap_vs_parameters.png") in written


def test_report_gap_of_launch_reserve_ecms_is_at_equal_final_soc(tmp_path):
    # a causal strategy's rows carry the fuel at equal final SOC: its gap uses that, and
    # says so; tuned ECMS's rows carry none, and their gap says it is uncorrected
    store = ResultStore(tmp_path)
    for i, (raw, equal, fd) in enumerate([(90.0, 110.0, 100.0), (100.0, 105.0, 100.0)]):
        for strategy, fuel, extra in (
            (
                "launch-reserve-ecms",
                raw,
                {"fuel_equal_soc_g": equal, "soc_final": 0.4, "soc_correction_method": "dp-rerun"},
            ),
            ("ecms", fd * 1.2, {"soc_final": 0.6}),
            ("dp", fd, {"soc_final": 0.6}),
        ):
            store.write_row(
                {
                    "key": f"{strategy}{i}",
                    "design_id": f"d{i}",
                    "design_set": "g",
                    "cycle": "UDDS",
                    "strategy": strategy,
                    "status": "ok",
                    "message": "",
                    "fuel_g": fuel,
                    "fuel_l_per_100km": fuel / 20,
                    "k1": 0.34 + 0.01 * i,
                    "k3": 0.33,
                    **extra,
                }
            )
    (tmp_path / "manifest.json").write_text('{"swept_fields": ["k1", "k3"]}')
    written = sweep_report(tmp_path)
    gap = pd.read_csv(tmp_path / "report" / "gap_launch-reserve-ecms.csv").sort_values("design_id")
    assert np.allclose(gap["gap_pct"], [10.0, 5.0])
    assert gap["gap_basis"].str.startswith("at equal final SOC: dp-rerun").all()
    assert np.allclose(gap["delta_soc_final"], -0.2)
    plain = pd.read_csv(tmp_path / "report" / "gap.csv")
    assert np.allclose(plain["gap_pct"], 20.0)
    assert plain["gap_basis"].str.startswith("uncorrected").all()
    assert (tmp_path / "report" / "gap_vs_parameters_launch-reserve-ecms.png") in written


def test_cli_sweep_and_report(tmp_path, capsys, cheap_config, write_toml):
    config = write_toml(tmp_path / "study.toml", cheap_config())
    out = tmp_path / "out"
    assert (
        main(["sweep", "--config", str(config), "--out", str(out), "--jobs", "2", "--no-progress"])
        == 0
    )
    assert "done" in capsys.readouterr().out
    assert main(["sweep", "--config", str(config), "--out", str(out), "--no-progress"]) == 0
    assert "skipped 9" in capsys.readouterr().out
    assert main(["sweep-report", str(out)]) == 0
    assert (out / "report" / "fuel_vs_parameters.png").is_file()
    assert (out / "report" / "top_designs.csv").is_file()
    assert main(["sweep", "--config", str(tmp_path / "missing.toml"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["sweep", "--config", str(config), "--out", str(out), "--backend", "dask"]) == 2
    assert main(["sweep-report", str(tmp_path / "empty")]) == 2


def test_report_states_the_measured_bias_of_the_dp_grid_beside_the_gap(tmp_path, capsys):
    # the bias comes from the committed table (studies/dp_grid_bias.py), per cycle and grid;
    # a grid the table does not hold gets no number, only its name
    from psfhv_opt.strategies.dp.grid_bias import measured_bias_pct

    store = ResultStore(tmp_path)
    grids = [("UDDS", "uniform", 301), ("HWFET", "speed", 1001), ("UDDS", "speed", 17)]
    for i, (cycle, spacing, nodes) in enumerate(grids):
        for strategy, fuel in (("ecms", 110.0), ("dp", 100.0)):
            extra = (
                {
                    "dp_soc_grid": nodes,
                    "dp_ratio_grid": 101,
                    "dp_soc_node_spacing": spacing,
                    "dp_backend": "numpy",
                }
                if strategy == "dp"
                else {}
            )
            store.write_row(
                {
                    "key": f"{strategy}{i}",
                    "design_id": f"d{i}",
                    "design_set": "g",
                    "cycle": cycle,
                    "strategy": strategy,
                    "status": "ok",
                    "message": "",
                    "fuel_g": fuel,
                    "fuel_l_per_100km": fuel / 20,
                    "soc_final": 0.6,
                    "k1": 0.34 + 0.01 * i,
                    "k3": 0.33,
                    **extra,
                }
            )
    (tmp_path / "manifest.json").write_text('{"swept_fields": ["k1", "k3"]}')
    assert main(["sweep-report", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "DP grid bias on UDDS (uniform 301 x 101 nodes" in printed
    assert (
        "DP grid bias on UDDS (speed 17 x 101 nodes, measured at the default design "
        "against 4801 nodes): not measured" in printed
    )
    gap = pd.read_csv(tmp_path / "report" / "gap.csv").sort_values("design_id")
    columns = list(gap.columns)
    assert columns.index("dp_grid_bias_pct") == columns.index("gap_pct") + 2
    assert list(gap["dp_grid"]) == ["uniform 301 x 101", "speed 1001 x 101", "speed 17 x 101"]
    want = [measured_bias_pct(c, s, n, 101, "numpy") for c, s, n in grids]
    assert want[0] > 3.0 and 0.0 < want[1] < 0.5 and want[2] is None  # the table's rows
    bias = gap["dp_grid_bias_pct"].to_numpy()
    assert np.allclose(bias[:2], want[:2]) and np.isnan(bias[2])
    assert gap["dp_grid_bias_basis"].str.contains("4801-node reference").all()
