"""Design-space sweeps: config validation, design sets, screening, keys, store, resume,
SIGKILL + resume, dask against loky, the report and the CLI.

The machinery tests run ECMS with a fixed equivalence factor on the first 200 s of UDDS:
a real, cheap and deterministic unit.
"""

import dataclasses
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from psfhv_opt import __version__, kinematics
from psfhv_opt.cli import main
from psfhv_opt.params import default_params
from psfhv_opt.sweep import (CycleSpec, ResultStore, StoreWarning, apply_design, build_units,
                             grid_designs, load_study, read_results, run_sweep, sample_designs,
                             stable_hash, study_from_dict, sweep_report)
from psfhv_opt.sweep.report import pareto_front

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "studies" / "sweep_quick.toml"
NEIGHBOURHOOD = ROOT / "studies" / "sweep_paper_neighbourhood.toml"
STANDARD_CYCLES = ROOT / "studies" / "sweep_standard_cycles.toml"
# Columns that legitimately differ between two runs of the same unit.
VOLATILE = ("wall_s",)


def cheap_config(n_lhs=0, grid=True, strategies=("ecms",), head_s=200.0):
    """A study dict: ECMS (fixed s) on the first ``head_s`` s of UDDS over small design sets."""
    designs = []
    if grid:
        designs.append({"name": "grid", "kind": "grid",
                        "values": {"k1": [0.34, 0.37], "k3": [0.33, 0.35], "k_fd": [2.22, 2.6]}})
        designs.append({"name": "bad", "kind": "list", "points": [{"k1": 0.37, "k3": 0.30}]})
    if n_lhs:
        designs.append({"name": "lhs", "kind": "lhs", "n": n_lhs, "seed": 7,
                        "bounds": {"k1": [0.33, 0.40], "k3": [0.33, 0.36],
                                   "k_fd": [2.0, 2.6]}})
    return {"study": {"name": "cheap", "cycles": [{"name": "UDDS", "head_s": head_s}],
                      "strategies": list(strategies), "include_base": False},
            "strategy": {"ecms": {"equivalence_factor": 3.0}},
            "designs": designs}


def write_toml(path: Path, data: dict) -> Path:
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, dict):
            return "{ " + ", ".join(f'"{k}" = {value(x)}' for k, x in v.items()) + " }"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = []
    for table in ("study", "strategy"):
        if table == "strategy":
            for name, opts in data.get("strategy", {}).items():
                lines.append(f'[strategy."{name}"]')
                lines.extend(f"{k} = {value(v)}" for k, v in opts.items())
        else:
            lines.append("[study]")
            lines.extend(f"{k} = {value(v)}" for k, v in data["study"].items())
    for entry in data.get("designs", []):
        lines.append("[[designs]]")
        lines.extend(f"{k} = {value(v)}" for k, v in entry.items())
    path.write_text("\n".join(lines) + "\n")
    assert tomllib.loads(path.read_text()) == data
    return path


def stable_columns(frame: pd.DataFrame) -> pd.DataFrame:
    # DP's summary also times its passes (dp_backward_s, dp_forward_s, ...)
    cols = sorted(c for c in frame.columns
                  if c not in VOLATILE and not (c.startswith("dp_") and c.endswith("_s")))
    return frame[cols].sort_values("key").reset_index(drop=True)


# --- design sets ----------------------------------------------------------------------------

def test_grid_is_full_factorial_and_lhs_is_seeded_and_inside_bounds():
    grid = grid_designs({"k1": [0.3, 0.35, 0.4], "design.k3": [0.33, 0.34], "vehicle.mass_kg": [1e3]})
    assert len(grid) == 3 * 2 * 1
    assert {tuple(sorted(d.items())) for d in grid} == {
        (("k1", a), ("k3", b), ("vehicle.mass_kg", 1e3)) for a in (0.3, 0.35, 0.4) for b in (0.33, 0.34)}
    bounds = {"k1": [0.3, 0.4], "k_fw": [5.0, 7.0]}
    a = sample_designs("lhs", 16, bounds, seed=3)
    assert a == sample_designs("lhs", 16, bounds, seed=3)
    assert a != sample_designs("lhs", 16, bounds, seed=4)
    k1 = np.array([d["k1"] for d in a])
    assert np.all((k1 >= 0.3) & (k1 <= 0.4))
    # Latin hypercube: exactly one point in each of the 16 strata of every dimension
    assert sorted(np.floor((k1 - 0.3) / 0.1 * 16).astype(int).clip(0, 15)) == list(range(16))
    sobol = sample_designs("sobol", 8, bounds, seed=1)
    assert len(sobol) == 8 and all(5.0 <= d["k_fw"] <= 7.0 for d in sobol)


@pytest.mark.parametrize("bad, match", [
    ({"kind": "grid", "values": {"k9": [1]}}, "no field 'k9'"),
    ({"kind": "grid", "values": {"wheels.size": [1]}}, "unknown section 'wheels'"),
    ({"kind": "grid", "values": {"k1": []}}, "non-empty list"),
    ({"kind": "lhs", "n": 4, "seed": 1, "bounds": {"k1": [0.4, 0.3]}}, "low < high"),
    ({"kind": "sobol", "n": 6, "seed": 1, "bounds": {"k1": [0.3, 0.4]}}, "power-of-two"),
    ({"kind": "lhs", "n": 4, "bounds": {"k1": [0.3, 0.4]}}, "missing key 'seed'"),
    ({"kind": "lhs", "n": 4, "seed": 1, "bounds": {"transmission.loss_model": [0, 1]}},
     "not numeric"),
    ({"kind": "cube"}, "kind = 'cube'"),
    ({"kind": "grid", "values": {"k1": [0.3]}, "extra": 1}, "unknown key"),
])
def test_bad_design_sets_name_the_problem(bad, match):
    data = cheap_config(grid=False)
    data["designs"] = [bad]
    with pytest.raises(ValueError, match=match):
        study_from_dict(data)


@pytest.mark.parametrize("change, match", [
    ({"soc_initial": 1.5}, r"soc_initial = 1.5: allowed range is \[0, 1\]"),
    ({"cycles": []}, "non-empty list"),
    ({"strategies": ["greedy"]}, "strategies\\[0\\] = 'greedy'"),
    ({"strategies": []}, "nothing to run"),
    ({"colour": "red"}, "unknown key"),
    ({"cycles": [{"name": "UDDS", "head_s": -1}]}, "head_s = -1"),
])
def test_bad_study_keys_name_the_problem(change, match):
    data = cheap_config()
    data["study"].update(change)
    with pytest.raises(ValueError, match=match):
        study_from_dict(data)


def test_settings_for_unlisted_strategy_are_rejected():
    data = cheap_config()
    data["strategy"]["dp"] = {"soc_grid": 11}
    with pytest.raises(ValueError, match=r"\[strategy.dp\]"):
        study_from_dict(data)


def test_sweep_defaults_apply_unless_the_study_sets_them():
    from psfhv_opt.sweep.config import SWEEP_DEFAULTS

    data = cheap_config(strategies=("ecms", "dp"))
    assert study_from_dict(data).settings["dp"] == SWEEP_DEFAULTS["dp"]
    assert SWEEP_DEFAULTS["dp"]["soc_grid"] == 301 and SWEEP_DEFAULTS["dp"]["ratio_grid"] == 101
    data["strategy"]["dp"] = {"soc_grid": 51}
    settings = study_from_dict(data).settings
    assert settings["dp"] == {**SWEEP_DEFAULTS["dp"], "soc_grid": 51}
    assert settings["ecms"] == {"equivalence_factor": 3.0}  # no sweep default for ECMS
    assert "dp" not in study_from_dict(cheap_config()).settings  # DP not run: no settings


def test_apply_design_changes_any_section_and_rejects_singular_lever():
    params = apply_design(default_params(), {"k1": 0.35, "vehicle.mass_kg": 1500.0})
    assert params.design.k1 == 0.35 and params.vehicle.mass_kg == 1500.0
    assert params.design.k2 == default_params().design.k2
    with pytest.raises(ValueError, match="k1"):
        apply_design(default_params(), {"k1": 0.66})


# --- screening and keys ---------------------------------------------------------------------

def test_units_screen_designs_and_keys_are_stable_and_distinct():
    study = study_from_dict(cheap_config())
    units = build_units(study)
    assert len(units) == 9  # 8 grid designs + 1 screened-out, x 1 cycle x 1 strategy
    bad = [u for u in units if u.screen_status != "ok"]
    assert len(bad) == 1 and "N_en" in bad[0].screen_message
    assert bad[0].overrides == {"k1": 0.37, "k3": 0.30}
    for u in units:
        ok, _ = kinematics.design_feasibility(u.params.design)
        assert (u.screen_status == "ok") == ok
    keys = [u.key for u in units]
    assert len(set(keys)) == len(keys)
    assert keys == [u.key for u in build_units(study_from_dict(cheap_config()))]
    changed = cheap_config()
    changed["strategy"]["ecms"]["equivalence_factor"] = 3.1
    assert not set(keys) & {u.key for u in build_units(study_from_dict(changed))}
    assert stable_hash({"a": 1, "b": [1.0, 2]}) == stable_hash({"b": [1.0, 2], "a": 1})


def test_invalid_parameters_and_duplicate_designs():
    data = cheap_config(grid=False)
    data["designs"] = [{"kind": "list", "points": [{"k1": 0.66}, {"k1": 0.37}, {"k1": 0.37}]}]
    data["study"]["include_base"] = True  # the base design equals {"k1": 0.37}
    units = build_units(study_from_dict(data))
    assert len(units) == 2
    singular = [u for u in units if u.screen_status != "ok"]
    assert len(singular) == 1 and "invalid parameters" in singular[0].screen_message


# --- runs, store, resume --------------------------------------------------------------------

def test_sweep_rows_resume_and_failed_solve_is_a_row(tmp_path):
    data = cheap_config(strategies=("ecms", "dp"))
    data["strategy"]["dp"] = {"soc_grid": 31, "ratio_grid": 11, "soc_final_tol": 0.05}
    # a design whose CVT shifts too slowly for DP's free-ratio grid: DP raises on it alone
    data["designs"].append({"name": "slow-shift", "kind": "list",
                            "points": [{"dn_max_per_s": 0.5}]})
    study = study_from_dict(data)
    first = run_sweep(study, tmp_path, jobs=2, progress=False)
    table = read_results(tmp_path)
    assert len(table) == first.total == 10 * 2
    assert table["key"].is_unique
    assert set(zip(table["design_id"], table["strategy"])) == {
        (u.design_id, u.strategy) for u in build_units(study)}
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


def test_store_is_atomic_deduplicates_and_ignores_temporaries(tmp_path):
    store = ResultStore(tmp_path)
    store.write_row({"key": "a", "strategy": "x", "fuel_g": 1.0})
    store.write_row({"key": "b", "strategy": "x", "fuel_g": 2.0})
    store.compact()
    store.write_row({"key": "b", "strategy": "x", "fuel_g": 2.0})  # written again after a crash
    stray = store.rows_dir / "x" / ".part-c.parquet.999-0123abcd.tmp"
    stray.write_bytes(b"PAR1 truncated")  # what a SIGKILL mid-write leaves
    table = store.read()
    assert list(table["key"]) == ["a", "b"] and list(table["fuel_g"]) == [1.0, 2.0]
    assert store.keys() == {"a", "b"}
    assert store.finish_compaction() == 1  # the second b: already in the compacted file
    assert store.clean_temporaries() == 1 and not stray.exists()
    assert [p.name.split("-")[0] for p in store.files()] == ["compact"]
    with pytest.raises(ValueError, match="key"):
        store.write_row({"strategy": "x"})


def read_with_every_tool(out: Path, still_writing: bool = False) -> dict:
    """The rows directory as pandas, pyarrow.dataset and dask read it, with no help (while
    a sweep still writes, each may see a few more rows than the one before)."""
    import pyarrow.dataset as ds

    rows = out / "rows"
    tables = {"pandas": pd.read_parquet(rows),
              "pyarrow": ds.dataset(rows, format="parquet", partitioning="hive").to_table()
              .to_pandas()}
    dd = pytest.importorskip("dask.dataframe")
    tables["dask"] = dd.read_parquet(str(rows)).compute()
    for tool, table in tables.items():
        assert table["key"].is_unique, tool
        assert table["strategy"].map(type).eq(str).all(), tool  # one plain string column
    keys = [set(t["key"]) for t in tables.values()]
    if still_writing:
        assert keys[0] <= keys[1] <= keys[2]
    else:
        assert keys[0] == keys[1] == keys[2]
    return tables


def test_sigkill_mid_sweep_then_resume_equals_uninterrupted_run(tmp_path):
    pytest.importorskip("dask.dataframe")  # imported before the sweep starts: reads are quick
    data = cheap_config(n_lhs=40, head_s=300.0)
    config = write_toml(tmp_path / "study.toml", data)
    study = load_study(config)
    reference = tmp_path / "reference"
    run_sweep(study, reference, jobs=1, progress=False)
    expected = read_results(reference)
    total = len(expected)
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "psfhv_opt.cli", "sweep", "--config",
                             str(config), "--out", str(killed), "--no-progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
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
    pd.testing.assert_frame_equal(stable_columns(final), stable_columns(expected),
                                  check_dtype=False)
    done = read_with_every_tool(killed)
    assert len(done["pyarrow"]) == total


def test_every_file_has_one_schema_and_no_hive_key(tmp_path):
    data = cheap_config(strategies=("ecms", "dp", "performance"), head_s=60.0)
    data["strategy"]["dp"] = {"soc_grid": 31, "ratio_grid": 11, "soc_final_tol": 0.05}
    data["strategy"]["performance"] = {"dt_s": 0.1}
    study = study_from_dict(data)
    run_sweep(study, tmp_path, jobs=2, progress=False, compact=False)
    store = ResultStore(tmp_path)
    files = store.files()
    assert {p.parent.name for p in files} == {"ecms", "dp", "performance"}
    assert not [p for p in (tmp_path / "rows").rglob("*") if "=" in p.name]
    import pyarrow.parquet as pq

    schemas = {str(pq.read_schema(p)) for p in files}
    assert len(schemas) == 1 and pq.read_schema(files[0]).equals(store.schema)
    tables = read_with_every_tool(tmp_path)
    assert len(tables["dask"]) == len(build_units(study))
    # the strategies' own numbers are in extra_json, and the library reader expands them
    table = read_results(tmp_path)
    ecms_ok = table[(table.strategy == "ecms") & (table.status == "ok")]
    assert ecms_ok["equivalence_factor"].eq(3.0).all()
    dp_ok = table[(table.strategy == "dp") & (table.status == "ok")]
    assert dp_ok["dp_value_function_fuel_g"].notna().all()
    assert table.loc[table.strategy == "performance", "time_0_100_kmh_s"].notna().any()


def test_compaction_is_per_strategy_in_bounded_chunks(tmp_path):
    store = ResultStore(tmp_path)
    for i in range(7):
        for strategy in ("a", "b"):
            store.write_row({"key": f"{strategy}{i}", "strategy": strategy, "fuel_g": float(i)})
    written = store.compact(chunk_rows=3)
    assert sorted(len(pd.read_parquet(p)) for p in written) == [1, 1, 3, 3, 3, 3]
    assert {p.parent.name for p in written} == {"a", "b"}
    assert len(store.read()) == 14


def corrupt(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # a truncated copy: no parquet footer


@pytest.mark.parametrize("which", ["compact", "part"])
def test_a_corrupt_file_is_quarantined_and_its_units_run_again(tmp_path, capsys, which):
    data = cheap_config(strategies=("ecms", "dp"))
    data["strategy"]["dp"] = {"soc_grid": 31, "ratio_grid": 11, "soc_final_tol": 0.05}
    study = study_from_dict(data)
    run_sweep(study, tmp_path, jobs=2, progress=False, compact=(which == "compact"))
    expected = read_results(tmp_path)
    store = ResultStore(tmp_path)
    victim = next(p for p in store.files() if p.name.startswith(which)
                  and pd.read_parquet(p)["status"].eq("ok").any())
    lost = len(pd.read_parquet(victim))
    corrupt(victim)
    with pytest.warns(StoreWarning, match="skipped"):
        assert len(store.read()) == len(expected) - lost  # readers skip it, they do not fail
    assert main(["sweep-report", str(tmp_path)]) == 0  # the report still works
    warned = [line for line in capsys.readouterr().err.splitlines() if "warning:" in line]
    assert len(warned) >= 1 and all("is invalid (not a readable parquet file" in w for w in warned)
    with pytest.warns(StoreWarning, match=r"not a readable parquet file.*moved to quarantine"):
        again = run_sweep(study, tmp_path, jobs=2, progress=False)
    assert again.quarantined == 1
    assert again.done + again.failed + again.infeasible == lost and again.skipped == len(expected) - lost
    assert len(list((tmp_path / "quarantine").iterdir())) == 1
    pd.testing.assert_frame_equal(stable_columns(read_results(tmp_path)),
                                  stable_columns(expected), check_dtype=False)


def test_a_second_writer_is_refused_naming_the_holder(tmp_path, capsys):
    config = write_toml(tmp_path / "study.toml", cheap_config())
    out = tmp_path / "out"
    with ResultStore(out).lock():
        assert main(["sweep", "--config", str(config), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1
        assert f"in use by another sweep (pid {os.getpid()} on" in err
        assert not ResultStore(out).files()
    # the lock is gone with its holder: the sweep now runs
    assert main(["sweep", "--config", str(config), "--out", str(out), "--quiet"]) == 0


def test_temporary_names_are_unique(tmp_path, monkeypatch):
    seen = []
    real_replace = os.replace

    def spy(src, dst):
        seen.append(Path(src).name)
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    store = ResultStore(tmp_path)
    store.write_row({"key": "a", "strategy": "x"})
    store.write_row({"key": "a", "strategy": "x"})
    assert len(seen) == 2 and seen[0] != seen[1]
    assert all(name.startswith(".part-a.parquet.") and name.endswith(".tmp") for name in seen)


def test_an_edited_cycle_file_runs_its_rows_again(tmp_path, udds):
    path = tmp_path / "trip.csv"
    head = udds.head(120)
    path.write_text("time_s,speed_mps\n" + "".join(f"{t:g},{v}\n" for t, v in
                                                    zip(head.time_s, head.speed_mps)))
    data = cheap_config(grid=False)
    data["study"]["cycles"] = [str(path)]
    data["designs"] = [{"kind": "list", "points": [{"k_fd": 2.3}]}]
    data["study"]["include_base"] = True
    study = study_from_dict(data)
    first = run_sweep(study, tmp_path / "out", progress=False)
    assert first.done + first.failed == 2
    assert run_sweep(study, tmp_path / "out", progress=False).skipped == 2
    path.write_text(path.read_text().replace("\n60,", "\n60.0,").replace(
        f"\n61,{head.speed_mps[61]}", f"\n61,{head.speed_mps[61] + 0.5}"))
    edited = run_sweep(study, tmp_path / "out", progress=False)
    assert edited.skipped == 0 and edited.done + edited.failed == 2
    table = read_results(tmp_path / "out")
    assert table["cycle_sha256"].nunique() == 2 and len(table) == 4


def test_an_edited_map_file_changes_the_keys(tmp_path):
    from psfhv_opt.components import engine
    from psfhv_opt.params import RPM_TO_RAD_S

    p = default_params()
    rows = ["speed_rpm,torque_nm,fuel_g_s"] + [
        f"{s},{t},{float(engine.fuel_rate_g_s(p.engine, p.fuel, s * RPM_TO_RAD_S, t))}"
        for s in (1000, 3000, 6500) for t in (-20, 100, 200)]
    path = tmp_path / "map.csv"
    path.write_text("\n".join(rows) + "\n")
    design = tmp_path / "design.toml"
    design.write_text(f'[engine]\nfuel_map_csv = "{path.name}"\n')
    data = cheap_config(grid=False)
    data["study"]["base_design"] = str(design)
    data["study"]["include_base"] = True
    keys = [u.key for u in build_units(study_from_dict(data))]
    path.write_text("\n".join(rows) + "\n")  # rewritten, same content: same keys
    assert keys == [u.key for u in build_units(study_from_dict(data))]
    path.write_text("\n".join(rows[:-1] + [rows[-1].rsplit(",", 1)[0] + ",9.9"]) + "\n")
    assert not set(keys) & {u.key for u in build_units(study_from_dict(data))}


@pytest.mark.parametrize("change, needle", [
    ({"study": {"cycles": ["UDDS", "FTP75"]}}, "study.cycles[1] = 'FTP75': not a built-in cycle"),
    ({"strategy": {"ecms": {"equivalence_factr": 3.0}}}, "unknown option(s) ['equivalence_factr']"),
    ({"study": {"strategies": ["ecms", "dp"]}, "strategy": {"dp": {"soc_grid": 1}}},
     "[strategy.dp] on cycle 'UDDS[:200s]': strategy 'dp': soc_grid = 1"),
    ({"study": {"strategies": ["ecms", "psfhv_opt.sweep:no_such_solver"]}},
     "has no function 'no_such_solver'"),
    ({"study": {"strategies": ["ecms", "performance"]}, "strategy": {"performance": {"dt": 0.1}}},
     "[strategy.performance]: unknown option(s) ['dt']"),
])
def test_config_mistakes_exit_2_before_any_unit_runs(tmp_path, capsys, change, needle):
    data = cheap_config()
    data["study"].update(change.get("study", {}))
    data["strategy"].update(change.get("strategy", {}))
    config = write_toml(tmp_path / "study.toml", data)
    out = tmp_path / "out"
    assert main(["sweep", "--config", str(config), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not ResultStore(out).files()


def test_retry_failed_runs_the_failed_units_again(tmp_path, capsys):
    data = cheap_config(grid=False, strategies=("dp",))
    data["strategy"] = {"dp": {"soc_grid": 31, "ratio_grid": 11, "soc_final_tol": 0.05}}
    data["designs"] = [{"kind": "list", "points": [{"dn_max_per_s": 0.5}]}]
    data["study"]["include_base"] = True
    config = write_toml(tmp_path / "study.toml", data)
    out = tmp_path / "out"
    assert main(["sweep", "--config", str(config), "--out", str(out), "--quiet"]) == 0
    statuses = sorted(read_results(out)["status"])
    assert "error" in statuses and len(statuses) == 2
    n_bad = sum(s != "ok" for s in statuses)
    capsys.readouterr()
    assert main(["sweep", "--config", str(config), "--out", str(out), "--quiet"]) == 0
    assert "skipped 2" in capsys.readouterr().out
    first_wall = read_results(out).set_index("status")["wall_s"]
    assert main(["sweep", "--config", str(config), "--out", str(out), "--quiet",
                 "--retry-failed"]) == 0
    line = capsys.readouterr().out
    assert f"retried {n_bad}" in line and f"skipped {2 - n_bad}" in line
    table = read_results(out)
    assert len(table) == 2 and table["key"].is_unique
    assert sorted(table["status"]) == statuses
    assert table.set_index("status")["wall_s"]["error"] != first_wall["error"]


def test_loky_workers_exit_when_the_sweep_is_killed(tmp_path):
    psutil = pytest.importorskip("psutil")
    config = write_toml(tmp_path / "study.toml", cheap_config(n_lhs=16))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "psfhv_opt.cli", "sweep", "--config",
                             str(config), "--out", str(out), "--jobs", "2", "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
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


def test_dask_local_cluster_gives_the_same_table_as_loky(tmp_path):
    distributed = pytest.importorskip("distributed")
    study = study_from_dict(cheap_config())
    run_sweep(study, tmp_path / "loky", jobs=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        summary = run_sweep(study, tmp_path / "dask", backend="dask",
                            scheduler=cluster.scheduler_address, progress=False)
    assert summary.done + summary.failed + summary.infeasible == summary.total == 9
    pd.testing.assert_frame_equal(stable_columns(read_results(tmp_path / "dask")),
                                  stable_columns(read_results(tmp_path / "loky")),
                                  check_dtype=False)


def free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_dask_unreachable_scheduler_is_one_line(tmp_path, capsys):
    pytest.importorskip("distributed")
    config = write_toml(tmp_path / "study.toml", cheap_config())
    start = time.monotonic()
    assert main(["sweep", "--config", str(config), "--out", str(tmp_path / "out"), "--backend",
                 "dask", "--scheduler", f"tcp://127.0.0.1:{free_port()}", "--timeout", "2",
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot reach the dask scheduler" in err, err
    assert time.monotonic() - start < 60


def test_dask_without_workers_is_one_line(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    config = write_toml(tmp_path / "study.toml", cheap_config())
    with distributed.LocalCluster(n_workers=0, dashboard_address=None) as cluster:
        assert main(["sweep", "--config", str(config), "--out", str(tmp_path / "out"),
                     "--backend", "dask", "--scheduler", cluster.scheduler_address,
                     "--timeout", "2", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no dask worker connected" in err, err


def test_dask_sweep_whose_only_worker_dies_stops_after_the_timeout(tmp_path, capsys):
    import threading

    distributed = pytest.importorskip("distributed")
    data = cheap_config(strategies=("dp",), head_s=600.0)
    data["strategy"] = {"dp": {"soc_grid": 301, "ratio_grid": 51, "workers": 1}}
    config = write_toml(tmp_path / "study.toml", data)
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        def kill_the_worker_after_the_first_row() -> None:
            store, deadline = ResultStore(out), time.monotonic() + 120
            while time.monotonic() < deadline:
                if any(s != "infeasible_design" for s in store.statuses().values()):
                    break
                time.sleep(0.05)
            cluster.scale(0)

        killer = threading.Thread(target=kill_the_worker_after_the_first_row)
        killer.start()
        code = main(["sweep", "--config", str(config), "--out", str(out), "--backend", "dask",
                     "--scheduler", cluster.scheduler_address, "--timeout", "4", "--quiet"])
        killer.join()
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "no unit finished within 4 s" in err and "0 dask worker(s)" in err
    kept = read_results(out)
    assert 1 <= (kept["status"] != "infeasible_design").sum() < 8  # the rows so far are kept


def test_backend_arguments_are_checked(tmp_path):
    study = study_from_dict(cheap_config())
    with pytest.raises(ValueError, match="backend = 'spark'"):
        run_sweep(study, tmp_path, backend="spark")
    with pytest.raises(ValueError, match="scheduler"):
        run_sweep(study, tmp_path, backend="dask")
    with pytest.raises(ValueError, match="jobs = 0"):
        run_sweep(study, tmp_path, jobs=0)


# --- report ---------------------------------------------------------------------------------

def test_pareto_front_keeps_only_non_dominated_points():
    rng = np.random.default_rng(4)
    pts = pd.DataFrame({"t": rng.uniform(6, 12, 200), "f": rng.uniform(4, 9, 200)})
    front = pareto_front(pts, "t", "f")
    for _, p in front.iterrows():
        assert not ((pts["t"] <= p["t"]) & (pts["f"] <= p["f"])
                    & ((pts["t"] < p["t"]) | (pts["f"] < p["f"]))).any()
    others = pts.drop(front.index)
    for _, q in others.iterrows():
        assert ((front["t"] <= q["t"]) & (front["f"] <= q["f"])).any()


def test_report_gap_table_against_hand_computed_gap(tmp_path):
    # the report reads stored rows only, so hand-made rows with known fuel test it exactly
    store = ResultStore(tmp_path)
    for i, (fe, fd) in enumerate([(110.0, 100.0), (95.0, 95.0), (130.0, 120.0)]):
        for strategy, fuel in (("ecms", fe), ("dp", fd)):
            store.write_row({"key": f"{strategy}{i}", "design_id": f"d{i}", "design_set": "g",
                             "cycle": "UDDS", "strategy": strategy, "status": "ok",
                             "message": "", "fuel_g": fuel, "fuel_l_per_100km": fuel / 20,
                             "soc_final": 0.6, "k1": 0.34 + 0.01 * i, "k3": 0.33})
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
        for strategy, fuel, extra in (("launch-reserve-ecms", raw,
                                       {"fuel_equal_soc_g": equal, "soc_final": 0.4,
                                        "soc_correction_method": "dp-rerun"}),
                                      ("ecms", fd * 1.2, {"soc_final": 0.6}),
                                      ("dp", fd, {"soc_final": 0.6})):
            store.write_row({"key": f"{strategy}{i}", "design_id": f"d{i}", "design_set": "g",
                             "cycle": "UDDS", "strategy": strategy, "status": "ok",
                             "message": "", "fuel_g": fuel, "fuel_l_per_100km": fuel / 20,
                             "k1": 0.34 + 0.01 * i, "k3": 0.33, **extra})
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


def test_cli_sweep_and_report(tmp_path, capsys):
    config = write_toml(tmp_path / "study.toml", cheap_config())
    out = tmp_path / "out"
    assert main(["sweep", "--config", str(config), "--out", str(out), "--jobs", "2",
                 "--no-progress"]) == 0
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


# --- the committed study configs ------------------------------------------------------------

def quick_study(head_s=None):
    study = load_study(QUICK)
    if head_s is None:
        return study
    return dataclasses.replace(study, cycles=tuple(CycleSpec(c.name, head_s) for c in study.cycles))


def check_quick_table(study, table):
    n_designs = len(study.designs())
    assert len(table) == n_designs * len(study.cycles) * 2 and table["key"].is_unique
    for strategy in ("ecms", "dp"):
        rows = table[table["strategy"] == strategy]
        assert len(rows) == n_designs
        assert (rows["status"] == "infeasible_design").sum() == 1
    ok = table[table["status"] == "ok"]
    assert {"ecms", "dp"} <= set(ok["strategy"])
    assert (ok["fuel_g"] > 0).all()
    # both are charge-sustaining within their own tolerances (ECMS soc_tol, DP window)
    assert ((ok["soc_final"] - study.soc_initial).abs() < 0.02).all()


def test_quick_study_strategies_on_a_cycle_head(tmp_path):
    study = quick_study(head_s=150.0)
    run_sweep(study, tmp_path, jobs=2, progress=False)
    check_quick_table(study, read_results(tmp_path))
    written = sweep_report(tmp_path)
    gap = pd.read_csv(tmp_path / "report" / "gap.csv")
    assert len(gap) == len(study.designs())
    both = gap.dropna(subset=["gap_pct"])
    assert len(both) >= 1 and (tmp_path / "report" / "gap_vs_parameters.png") in written


@pytest.mark.slow
def test_quick_study_in_full(tmp_path):
    study = quick_study()
    run_sweep(study, tmp_path, jobs=2, progress=False)
    table = read_results(tmp_path)
    check_quick_table(study, table)
    gap = pd.read_csv(sweep_report(tmp_path)[1])
    # DP is the optimum on the same model and constraints; ECMS may beat it only by what
    # the coarser DP grids and a different final SOC give away
    assert (gap["gap_pct"].dropna() > -15.0).all()


def test_committed_study_configs_are_valid():
    quick = load_study(QUICK)
    assert set(quick.strategies) == {"ecms", "dp"}
    assert len(quick.designs()) == 9
    neighbourhood = load_study(NEIGHBOURHOOD)
    assert len(neighbourhood.designs()) >= 200
    standard = load_study(STANDARD_CYCLES)
    assert [c.label for c in standard.cycles] == ["UDDS", "HWFET", "WLTC3b", "US06", "NEDC"]
    assert {"k1", "k2", "k3", "k_fd", "k_fw"} <= set(neighbourhood.swept_fields)


def test_performance_metrics_run_once_per_design_and_feed_the_pareto_front(tmp_path):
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


def load_cycle_head(name, seconds):
    from psfhv_opt.cycles import load_cycle

    return load_cycle(name).head(seconds)


def test_the_standard_cycles_study_runs_every_new_cycle(tmp_path):
    """WLTC 3b, US06 and NEDC in a sweep: the study's designs on the first 120 s of each."""
    study = load_study(STANDARD_CYCLES)
    assert len(study.designs()) == 3
    study = dataclasses.replace(
        study, cycles=tuple(CycleSpec(c.name, 120.0) for c in study.cycles), design_sets=(),
        settings={**study.settings, "dp": {"soc_grid": 51, "ratio_grid": 21,
                                           "soc_final_tol": 0.05, "workers": 1}})
    summary = run_sweep(study, tmp_path, jobs=2, progress=False)
    table = read_results(tmp_path)
    assert summary.total == len(table) == 5 * 2 and table["key"].is_unique
    assert set(table["cycle"]) == {f"{n}[:120s]" for n in ("UDDS", "HWFET", "WLTC3b", "US06", "NEDC")}
    dp = table[table.strategy == "dp"].set_index("cycle")
    # DP follows the first two minutes of every cycle but US06, whose launch empties the
    # flywheel from SOC 0.6 (the run stops there; its row shows only reachable values)
    assert (dp.drop(index="US06[:120s]")["status"] == "ok").all(), dp[["status", "message"]]
    assert dp.loc["US06[:120s]", "status"] == "infeasible"
    assert "flywheel SOC" in dp.loc["US06[:120s]", "message"]
    assert table["soc_final"].between(0.0, 1.0).all()
    wltc = load_cycle_head("WLTC", 120.0)
    assert dp.loc["WLTC3b[:120s]", "distance_km"] == pytest.approx(wltc.distance_km)
