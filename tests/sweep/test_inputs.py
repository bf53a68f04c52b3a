"""Bad sweep input (issue 25): one line and exit 2 before any work or any file; a report
that never mixes rows of two versions of a study."""

import json

import pandas as pd
import pytest

from psfhv_opt.cli import main


def one_line(capsys, *needles) -> str:
    err = capsys.readouterr().err.strip()
    lines = err.splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def no_units(monkeypatch):
    """Fail if any unit runs (the error must come before the work)."""
    import psfhv_opt.sweep.runner as runner

    def refuse(*args, **kwargs):
        raise AssertionError("a unit ran before the study was checked")

    monkeypatch.setattr(runner, "loky_results", refuse)
    monkeypatch.setattr(runner, "run_unit", refuse)


@pytest.mark.parametrize(
    "values, needle",
    [
        ({"k1": ["0.34", True]}, "design.k1 = '0.34': must be a finite number"),
        ({"k1": [0.34, True]}, "design.k1 = True: must be a number, not a boolean"),
        ({"vehicle.standstill_charging": [1]}, "must be true or false"),
        ({"transmission.loss_model": [3]}, "must be a string"),
        ({"engine.fmep_bar": [[0.6, 0.1]]}, "must be a list of 3 numbers"),
    ],
)
def test_wrong_type_grid_values_exit_2_before_any_work(
    tmp_path, capsys, cheap_config, write_toml, no_units, values, needle
):
    """Defect 4: checked as a design file checks them; no store, no infeasible_design rows."""
    config = cheap_config(grid=False)
    config["designs"] = [{"name": "typo", "kind": "grid", "values": values}]
    path = write_toml(tmp_path / "study.toml", config)
    out = tmp_path / "out"
    assert main(["sweep", "--config", str(path), "--out", str(out), "--quiet"]) == 2
    one_line(capsys, "[[designs]] #1 (typo)", needle)
    assert not out.exists()


def test_wrong_types_in_fixed_and_list_points_too(
    tmp_path, capsys, cheap_config, write_toml, no_units
):
    config = cheap_config(grid=False)
    config["designs"] = [{"name": "pts", "kind": "list", "points": [{"k_fd": "2.4"}]}]
    path = write_toml(tmp_path / "study.toml", config)
    assert main(["sweep", "--config", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    one_line(capsys, "design.k_fd = '2.4'")
    config["designs"] = [
        {"name": "g", "kind": "grid", "values": {"k1": [0.35]}, "fixed": {"k3": False}}
    ]
    write_toml(path, config)
    assert main(["sweep", "--config", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    one_line(capsys, "design.k3 = False")


def test_a_bad_option_creates_no_out_directory(tmp_path, capsys, cheap_config, write_toml):
    """Defect 12: the option probe fails before --out is created."""
    config = cheap_config()
    config["strategy"] = {"ecms": {"equivalence_factor": 3.0, "ratio_points": 1}}
    path = write_toml(tmp_path / "study.toml", config)
    out = tmp_path / "new" / "out"
    assert main(["sweep", "--config", str(path), "--out", str(out), "--quiet"]) == 2
    one_line(capsys, "ratio_points = 1")
    assert not out.exists() and not out.parent.exists()


def test_a_missing_dask_extra_is_reported_before_the_manifest(
    tmp_path, capsys, cheap_config, write_toml, monkeypatch
):
    """Defects 7 and 12: one line naming the extra; nothing written."""
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed
    path = write_toml(tmp_path / "study.toml", cheap_config())
    out = tmp_path / "out"
    assert (
        main(
            [
                "sweep",
                "--config",
                str(path),
                "--out",
                str(out),
                "--backend",
                "dask",
                "--scheduler",
                "tcp://127.0.0.1:1",
                "--quiet",
            ]
        )
        == 2
    )
    one_line(capsys, "'dask' extra", 'pip install "psfhv-opt[dask]"')
    assert not out.exists()


def test_the_memory_probe_refuses_before_the_store(
    tmp_path, capsys, cheap_config, write_toml, monkeypatch
):
    """Defect 1 in the sweep's option probe: the whole cycle's DP memory is checked."""
    from psfhv_opt.strategies.dp import memory

    monkeypatch.setattr(memory, "machine_memory_bytes", lambda: 2e9)
    config = cheap_config(strategies=("dp",))
    config["strategy"] = {"dp": {"soc_grid": 20001}}
    config["study"]["cycles"] = ["UDDS"]
    path = write_toml(tmp_path / "study.toml", config)
    out = tmp_path / "out"
    assert main(["sweep", "--config", str(path), "--out", str(out), "--quiet"]) == 2
    one_line(capsys, "[strategy.dp]", "DP grid too large", "1369 steps")
    assert not out.exists()


def test_the_report_leaves_out_stale_rows(tmp_path, capsys, cheap_config, write_toml):
    """Defect 2: after an edited cycle and a new sweep, the report uses the current rows
    only and lists the stale ones; the status counts too (defect 4's permanent rows)."""
    from psfhv_opt.cycles import load_cycle

    udds = load_cycle("UDDS").head(200)
    trip = tmp_path / "trip.csv"

    def write_trip(bump_mps):  # an edit: one sample 'bump_mps' faster
        trip.write_text(
            "time_s,speed_mps\n"
            + "".join(
                f"{t},{v + (bump_mps if k == 100 else 0.0)}\n"
                for k, (t, v) in enumerate(zip(udds.time_s, udds.speed_mps))
            )
        )

    write_trip(0.0)
    config = cheap_config()
    config["study"]["cycles"] = ["trip.csv"]
    config["designs"] = [{"name": "g", "kind": "grid", "values": {"k1": [0.34, 0.37]}}]
    path = write_toml(tmp_path / "study.toml", config)
    out = tmp_path / "out"
    assert main(["sweep", "--config", str(path), "--out", str(out), "--quiet"]) == 0
    old_keys = set(pd.read_parquet(out / "rows")["key"])
    write_trip(0.2)
    assert main(["sweep", "--config", str(path), "--out", str(out), "--quiet"]) == 0
    assert len(pd.read_parquet(out / "rows")) == 4  # the store keeps both versions
    capsys.readouterr()
    assert main(["sweep-report", str(out)]) == 0
    err = capsys.readouterr().err
    assert "2 stored rows are of an earlier version of the study" in err
    stale = pd.read_csv(out / "report" / "stale_rows.csv")
    assert set(stale["key"]) == old_keys
    counts = pd.read_csv(out / "report" / "status_counts.csv")
    assert counts["rows"].sum() == 2


def test_a_report_of_mixed_rows_without_recorded_keys_is_refused(tmp_path, capsys):
    from psfhv_opt.sweep import ResultStore

    store = ResultStore(tmp_path)
    for key, grid in (("a", 51), ("b", 101)):
        store.write_row(
            {
                "key": key,
                "design_id": "d0",
                "design_set": "g",
                "cycle": "UDDS",
                "strategy": "dp",
                "status": "ok",
                "message": "",
                "fuel_g": 600.0,
                "settings_json": json.dumps({"soc_grid": grid}),
            }
        )
    (tmp_path / "manifest.json").write_text('{"swept_fields": []}')
    assert main(["sweep-report", str(tmp_path)]) == 2
    one_line(capsys, "more than one version of the study", "re-run psfhv-opt sweep")


@pytest.mark.parametrize(
    "text, needle",
    [
        ("{not json", "is not readable JSON"),
        ('["a list"]', "not a manifest written by psfhv-opt sweep"),
    ],
)
def test_a_bad_manifest_names_the_file(tmp_path, capsys, text, needle):
    """Defect 9: the error names manifest.json."""
    from psfhv_opt.sweep import ResultStore

    ResultStore(tmp_path).write_row(
        {
            "key": "a",
            "design_id": "d0",
            "cycle": "UDDS",
            "strategy": "dp",
            "status": "ok",
            "message": "",
        }
    )
    (tmp_path / "manifest.json").write_text(text)
    assert main(["sweep-report", str(tmp_path)]) == 2
    one_line(capsys, "manifest.json", needle)
