"""The dask backend: the same table as loky, and one-line errors for an unreachable
scheduler, no worker, and a worker that dies."""

import time

import pandas as pd
import pytest

from psfhv_opt.cli import main
from psfhv_opt.sweep import ResultStore, read_results, run_sweep, study_from_dict


def test_dask_local_cluster_gives_the_same_table_as_loky(tmp_path, cheap_config, stable_columns):
    distributed = pytest.importorskip("distributed")
    study = study_from_dict(cheap_config())
    run_sweep(study, tmp_path / "loky", jobs=2, progress=False)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        summary = run_sweep(
            study,
            tmp_path / "dask",
            backend="dask",
            scheduler=cluster.scheduler_address,
            progress=False,
        )
    assert summary.done + summary.failed + summary.infeasible == summary.total == 9
    pd.testing.assert_frame_equal(
        stable_columns(read_results(tmp_path / "dask")),
        stable_columns(read_results(tmp_path / "loky")),
        check_dtype=False,
    )


def free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_dask_unreachable_scheduler_is_one_line(tmp_path, capsys, cheap_config, write_toml):
    pytest.importorskip("distributed")
    config = write_toml(tmp_path / "study.toml", cheap_config())
    assert (
        main(
            [
                "sweep",
                "--config",
                str(config),
                "--out",
                str(tmp_path / "out"),
                "--backend",
                "dask",
                "--scheduler",
                f"tcp://127.0.0.1:{free_port()}",
                "--timeout",
                "2",
                "--quiet",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot reach the dask scheduler" in err, err


def test_dask_without_workers_is_one_line(tmp_path, capsys, cheap_config, write_toml):
    distributed = pytest.importorskip("distributed")
    config = write_toml(tmp_path / "study.toml", cheap_config())
    with distributed.LocalCluster(n_workers=0, dashboard_address=None) as cluster:
        assert (
            main(
                [
                    "sweep",
                    "--config",
                    str(config),
                    "--out",
                    str(tmp_path / "out"),
                    "--backend",
                    "dask",
                    "--scheduler",
                    cluster.scheduler_address,
                    "--timeout",
                    "2",
                    "--quiet",
                ]
            )
            == 2
        )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no dask worker connected" in err, err


def test_dask_sweep_whose_only_worker_dies_stops_after_the_timeout(
    tmp_path, capsys, cheap_config, write_toml
):
    import importlib
    import threading

    distributed = pytest.importorskip("distributed")
    data = cheap_config(strategies=("dp",), head_s=600.0)
    data["strategy"] = {"dp": {"soc_grid": 301, "ratio_grid": 51, "workers": 1}}
    config = write_toml(tmp_path / "study.toml", data)
    out = tmp_path / "out"
    # The stall timeout must exceed the wall time of one unit on a live worker, or it fires
    # before the worker is killed: one of these DP units took 5.7 s at load 15 on 2 cores,
    # so 4 s was too tight there. 30 s leaves a margin of 5; the sweep waits that long only
    # after the worker is gone. The worker imports the package first, so that its start-up
    # is not part of the first unit.
    timeout_s = 30
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        with distributed.Client(cluster) as client:
            client.run(lambda: importlib.import_module("psfhv_opt.sweep.worker") and None)

        def kill_the_worker_after_the_first_row() -> None:
            store, deadline = ResultStore(out), time.monotonic() + 300
            while time.monotonic() < deadline:
                if any(s != "infeasible_design" for s in store.statuses().values()):
                    break
                time.sleep(0.05)
            cluster.scale(0)

        killer = threading.Thread(target=kill_the_worker_after_the_first_row)
        killer.start()
        code = main(
            [
                "sweep",
                "--config",
                str(config),
                "--out",
                str(out),
                "--backend",
                "dask",
                "--scheduler",
                cluster.scheduler_address,
                "--timeout",
                str(timeout_s),
                "--quiet",
            ]
        )
        killer.join()
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"no unit finished within {timeout_s} s" in err and "0 dask worker(s)" in err
    kept = read_results(out)
    assert 1 <= (kept["status"] != "infeasible_design").sum() < 8  # the rows so far are kept
