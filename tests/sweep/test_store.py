"""The results store: atomic writes, deduplication, one schema per file, bounded compaction,
quarantine of corrupt files, the single-writer lock."""

import os
from pathlib import Path

import pandas as pd
import pytest

from psfhv_opt.cli import main
from psfhv_opt.sweep import (
    ResultStore,
    StoreWarning,
    build_units,
    read_results,
    run_sweep,
    study_from_dict,
)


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


def test_every_file_has_one_schema_and_no_hive_key(tmp_path, cheap_config, read_with_every_tool):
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
def test_a_corrupt_file_is_quarantined_and_its_units_run_again(
    tmp_path, capsys, which, cheap_config, stable_columns
):
    data = cheap_config(strategies=("ecms", "dp"))
    data["strategy"]["dp"] = {"soc_grid": 31, "ratio_grid": 11, "soc_final_tol": 0.05}
    study = study_from_dict(data)
    run_sweep(study, tmp_path, jobs=2, progress=False, compact=(which == "compact"))
    expected = read_results(tmp_path)
    store = ResultStore(tmp_path)
    victim = next(
        p
        for p in store.files()
        if p.name.startswith(which) and pd.read_parquet(p)["status"].eq("ok").any()
    )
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
    assert (
        again.done + again.failed + again.infeasible == lost
        and again.skipped == len(expected) - lost
    )
    assert len(list((tmp_path / "quarantine").iterdir())) == 1
    pd.testing.assert_frame_equal(
        stable_columns(read_results(tmp_path)), stable_columns(expected), check_dtype=False
    )


def test_a_second_writer_is_refused_naming_the_holder(tmp_path, capsys, cheap_config, write_toml):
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
