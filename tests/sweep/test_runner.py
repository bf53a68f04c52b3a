"""Running a sweep: rows, resume, SIGKILL + resume, edited cycles, --retry-failed, orphaned
loky workers, the backend arguments, performance rows."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from psfhv_opt import __version__
from psfhv_opt.cli import main
from psfhv_opt.sweep import (
    ResultStore,
    build_units,
    load_study,
    read_results,
    run_sweep,
    study_from_dict,
    sweep_report,
)


def test_sweep_rows_resume_and_failed_solve_is_a_row(tmp_path, cheap_config, stable_columns):
    data = cheap_config(strategies=("ecms", "dp"))
    data["strategy"]["dp"] = {"soc_grid": 31, "ratio_grid": 11, "soc_final_tol": 0.05}
    # a design whose CVT shifts too slowly for DP's free-ratio grid: DP raises on it alone
    data["designs"].append(
        {"name": "slow-shift", "kind": "list", "points": [{"dn_max_per_s": 0.5}]}
    )
    study = study_from_dict(data)
    first = run_sweep(study, tmp_path, jobs=2, progress=False)
    table = read_results(tmp_path)
    assert len(table) == first.total == 10 * 2
    assert table["key"].is_unique
    assert set(zip(table["design_id"], table["strategy"])) == {
        (u.design_id, u.strategy) for u in build_units(study)
    }
    assert (first.infeasible, first.skipped) == (2, 0)
    errors = table[table["status"] == "error"]
    assert len(errors) == 1 and errors["strategy"].iloc[0] == "dp"
    assert errors["dn_max_per_s"].iloc[0] == 0.5
    assert "dn_max_per_s" in errors["message"].iloc[0]
    ecms = table[(table["strategy"] == "ecms") & (table["status"] == "ok")]
    assert len(ecms) >= 1 and (ecms["fuel_g"] > 0).all()
    assert (ecms["version"] == __version__).all()
    assert np.allclose(ecms["n_flywheel_neutral"], ecms["k3"] / ecms["k1"])
    # the energy balance of every stored run closes (a check on the shared model's rows)
    assert (ecms["energy_closure_residual_mj"].abs() < 1e-6 * ecms["fuel_g"]).all()
    again = run_sweep(study, tmp_path, jobs=2, progress=False)
    assert (again.skipped, again.done, again.failed, again.infeasible) == (20, 0, 0, 0)
    assert stable_columns(read_results(tmp_path)).equals(stable_columns(table))


def test_sigkill_mid_sweep_then_resume_equals_uninterrupted_run(
    tmp_path, cheap_config, write_toml, stable_columns, read_with_every_tool
):
    pytest.importorskip("dask.dataframe")  # imported before the sweep starts: reads are quick
    data = cheap_config(n_lhs=40, head_s=300.0)
    config = write_toml(tmp_path / "study.toml", data)
    study = load_study(config)
    reference = tmp_path / "reference"
    run_sweep(study, reference, jobs=1, progress=False)
    expected = read_results(reference)
    total = len(expected)
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "psfhv_opt.cli",
            "sweep",
            "--config",
            str(config),
            "--out",
            str(killed),
            "--no-progress",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    store = ResultStore(killed)
    deadline = time.monotonic() + 120
    # infeasible designs are written first; wait for a few solved rows beyond them
    while len(store.keys()) < 6 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    mid = read_with_every_tool(killed, still_writing=True)
    assert len(mid["pandas"]) >= 6
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = store.read()
    assert 6 <= len(partial) < total, "the sweep must be killed mid-way"
    assert partial["key"].is_unique
    after_kill = read_with_every_tool(killed)
    assert len(after_kill["dask"]) == len(partial)
    resumed = run_sweep(study, killed, jobs=1, progress=False)
    assert resumed.skipped == len(partial) and resumed.done + resumed.failed == total - len(partial)
    final = read_results(killed)
    assert final["key"].is_unique and set(final["key"]) == set(expected["key"])
    pd.testing.assert_frame_equal(
        stable_columns(final), stable_columns(expected), check_dtype=False
    )
    done = read_with_every_tool(killed)
    assert len(done["pyarrow"]) == total


def test_an_edited_cycle_file_runs_its_rows_again(tmp_path, udds, cheap_config):
    path = tmp_path / "trip.csv"
    head = udds.head(120)
    path.write_text(
        "time_s,speed_mps\n" + "".join(f"{t:g},{v}\n" for t, v in zip(head.time_s, head.speed_mps))
    )
    data = cheap_config(grid=False)
    data["study"]["cycles"] = [str(path)]
    data["designs"] = [{"kind": "list", "points": [{"k_fd": 2.3}]}]
    data["study"]["include_base"] = True
    study = study_from_dict(data)
    first = run_sweep(study, tmp_path / "out", progress=False)
    assert first.done + first.failed == 2
    assert run_sweep(study, tmp_path / "out", progress=False).skipped == 2
    path.write_text(
        path.read_text()
        .replace("\n60,", "\n60.0,")
        .replace(f"\n61,{head.speed_mps[61]}", f"\n61,{head.speed_mps[61] + 0.5}")
    )
    edited = run_sweep(study, tmp_path / "out", progress=False)
    assert edited.skipped == 0 and edited.done + edited.failed == 2
    table = read_results(tmp_path / "out")
    assert table["cycle_sha256"].nunique() == 2 and len(table) == 4


def test_retry_failed_runs_the_failed_units_again(tmp_path, capsys, cheap_config, write_toml):
    data = cheap_config(grid=False, strategies=("dp",))
    data["strategy"] = {"dp": {"soc_grid": 31, "ratio_grid": 11, "soc_final_tol": 0.05}}
    data["designs"] = [{"kind": "list", "points": [{"dn_max_per_s": 0.5}]}]
    data["study"]["include_base"] = True
    config = write_toml(tmp_path / "study.toml", data)
    out = tmp_path / "out"
    # exit 1: a unit ended not ok, now or (skipped) in an earlier run
    assert main(["sweep", "--config", str(config), "--out", str(out), "--quiet"]) == 1
    statuses = sorted(read_results(out)["status"])
    assert "error" in statuses and len(statuses) == 2
    n_bad = sum(s != "ok" for s in statuses)
    capsys.readouterr()
    assert main(["sweep", "--config", str(config), "--out", str(out), "--quiet"]) == 1
    assert "skipped 2" in capsys.readouterr().out
    first_wall = read_results(out).set_index("status")["wall_s"]
    assert (
        main(["sweep", "--config", str(config), "--out", str(out), "--quiet", "--retry-failed"])
        == 1
    )
    line = capsys.readouterr().out
    assert f"retried {n_bad}" in line and f"skipped {2 - n_bad}" in line
    table = read_results(out)
    assert len(table) == 2 and table["key"].is_unique
    assert sorted(table["status"]) == statuses
    assert table.set_index("status")["wall_s"]["error"] != first_wall["error"]


def test_loky_workers_exit_when_the_sweep_is_killed(tmp_path, cheap_config, write_toml):
    psutil = pytest.importorskip("psutil")
    config = write_toml(tmp_path / "study.toml", cheap_config(n_lhs=16))
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "psfhv_opt.cli",
            "sweep",
            "--config",
            str(config),
            "--out",
            str(out),
            "--jobs",
            "2",
            "--quiet",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    store = ResultStore(out)
    deadline = time.monotonic() + 120
    while len(store.keys()) < 4 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    children = psutil.Process(proc.pid).children(recursive=True)
    assert len(children) >= 2, "the loky workers must be running"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    _, alive = psutil.wait_procs(children, timeout=10)
    assert not alive, f"{len(alive)} worker(s) outlived the sweep by 10 s"


def test_backend_arguments_are_checked(tmp_path, cheap_config):
    study = study_from_dict(cheap_config())
    with pytest.raises(ValueError, match="backend = 'spark'"):
        run_sweep(study, tmp_path, backend="spark")
    with pytest.raises(ValueError, match="scheduler"):
        run_sweep(study, tmp_path, backend="dask")
    with pytest.raises(ValueError, match="jobs = 0"):
        run_sweep(study, tmp_path, jobs=0)


def test_performance_metrics_run_once_per_design_and_feed_the_pareto_front(tmp_path, cheap_config):
    data = cheap_config(strategies=("ecms", "performance"), head_s=100.0)
    data["designs"] = [{"name": "grid", "kind": "grid", "values": {"k_fd": [2.0, 2.6]}}]
    data["strategy"]["performance"] = {"dt_s": 0.1}
    study = study_from_dict(data)
    units = build_units(study)
    perf = [u for u in units if u.strategy == "performance"]
    assert len(perf) == 2 and {u.cycle.label for u in perf} == {"-"}
    run_sweep(study, tmp_path, jobs=1, progress=False)
    table = read_results(tmp_path)
    rows = table[table.strategy == "performance"]
    assert len(rows) == 2 and (rows.status == "ok").all()
    # a taller final drive multiplies wheel torque: it cannot be slower to 100 km/h
    by_fd = rows.set_index("k_fd")["time_0_100_kmh_s"]
    assert 0 < by_fd[2.6] <= by_fd[2.0]
    assert (rows["top_speed_kmh"] > 150).all()
    sweep_report(tmp_path)
    pareto = pd.read_csv(tmp_path / "report" / "pareto.csv")
    assert 1 <= len(pareto) <= 2 and pareto["time_0_100_kmh_s"].notna().all()
