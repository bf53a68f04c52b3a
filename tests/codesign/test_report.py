"""Outputs: JSON-safe summaries, a design file that --design reads back, the figures."""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt.codesign import report
from psfhv_opt.design_file import load_design


def test_json_safe_turns_numpy_and_non_finite_values_into_json():
    value = report.json_safe(
        {
            "a": np.float64(1.5),
            "b": np.int64(3),
            "c": [np.nan, math.inf],
            "d": np.array([1.0, 2.0]),
            "e": np.bool_(True),
        }
    )
    assert value == {"a": 1.5, "b": 3, "c": [None, None], "d": [1.0, 2.0], "e": True}
    json.dumps(value, allow_nan=False)


def test_write_run_design_file_reads_back(tmp_path, small_config):
    from psfhv_opt.codesign.outer import CodesignRun

    theta = np.array([0.33, 0.68, 0.34, 2.5, 6.8, 0.05])
    run = CodesignRun(
        "paper",
        small_config.space.reference,
        theta,
        5.0,
        {"UDDS": 6.0},
        [],
        "fuel_settled",
        1.0,
        8.6,
    )
    summary = report.write_run(small_config, run, tmp_path, extra={"note": np.float32(2.0)})
    back = load_design(tmp_path / "codesign_design.toml")
    assert back == small_config.space.params(theta)
    on_disk = json.loads((tmp_path / "codesign_summary.json").read_text())
    assert on_disk == summary
    assert on_disk["design"]["k_fd"] == 2.5 and on_disk["note"] == 2.0
    assert on_disk["at_bound"]["k_fd"] is None


def test_tornado_and_convergence_figures(tmp_path, small_config):
    table = pd.DataFrame(
        {
            "cycle": ["UDDS"] * 2 + ["combined"] * 2,
            "parameter": ["k1", "k_fd"] * 2,
            "elasticity": [0.3, -0.2, 0.25, -0.3],
        }
    )
    path = report.plot_tornado(table, tmp_path / "t.png")
    assert path.stat().st_size > 1000
    path = report.plot_convergence(small_config, [], tmp_path / "c.png")
    assert path.stat().st_size > 1000


def test_active_constraints_name_and_class_every_bound_and_floor():
    from psfhv_opt.codesign import load_config
    from psfhv_opt.codesign.report import active_constraints

    config = load_config(Path(__file__).resolve().parents[2] / "studies" / "codesign_rotor.toml")
    theta = config.space.reference.copy()
    theta[config.space.fields.index("k_fw")] = 7.138  # 0.002 below its mesh limit
    margins = {"lever_screen": 0.3, "top_speed_kmh": 30.0, "t_0_100_s": 0.0}
    verification = {
        "performance": {
            "margin_n_en_above_n_min": 0.0,
            "margin_n_fn_below_n_max": 0.3,
            "margins": margins,
        }
    }
    rows = {r["constraint"]: r for r in active_constraints(config, theta, verification)}
    assert len(rows) == 2 * config.space.size + 4
    assert rows["k_fw upper bound"]["active"] and rows["k_fw upper bound"]["class"] == "physical"
    assert not rows["k_fd upper bound"]["active"]
    assert rows["lever_n_en_above_n_min"]["active"] and rows["t_0_100_s"]["active"]
    assert not rows["top_speed_kmh"]["active"]
    assert {r["class"] for r in rows.values()} == {"physical"}  # every bound from the rules
