"""Co-design checkpoints as data (issue 25, defects 3 and 8): JSON + npz, never a pickle; a
bad checkpoint is one warning line and the run resumes from the last good one; paths that
cannot be written are refused before the first round."""

import json
import pickle
import warnings

import numpy as np
import pandas as pd
import pytest

from psfhv_opt.cli import main
from psfhv_opt.codesign import run_codesign
from psfhv_opt.codesign.checkpoint import (
    CheckpointWarning,
    generations,
    read_checkpoint,
    write_checkpoint,
)
from psfhv_opt.codesign.outer import CodesignRun, Round
from psfhv_opt.result import Result

CLASSES = {"Round": Round, "CodesignRun": CodesignRun}


def a_state(value: float) -> dict:
    frame = pd.DataFrame(
        {
            "time_s": [0.0, 1.0],
            "engine_on": [True, False],
            "mode_name": ["engine", "flywheel"],
            "step": np.array([0, 1]),
        }
    )
    result = Result(
        frame,
        {
            "status": "ok",
            "fuel_g": value,
            "energy_mj": {"fuel": 1.5},
            "soc_initial_feasible_range": [[0.0, 1.0]],
            "nan": float("nan"),
        },
    )
    round_ = Round(
        0,
        np.array([0.37, 0.66]),
        0.1,
        {"UDDS": 5.1},
        5.2,
        {"UDDS": -1},
        np.array([0.36, 0.65]),
        value,
        {"UDDS": value},
        "ok",
        "Solve_Succeeded",
        12,
        True,
        1.0,
        2.0,
        launch_s=None,
        message="",
    )
    return {
        "key": ("abc", "paper", (0.37, 0.66)),
        "theta": np.array([0.36, 0.65]),
        "best": (value, np.array([0.36, 0.65]), {"UDDS": value}, {"UDDS": result}),
        "rounds": [round_],
        "previous_on": {"UDDS": np.array([True, False])},
        "trust": 0.2,
        "schedules": {"UDDS": result},
        "launch_at": None,
        "run": None,
        "next_index": 1,
        "wall_s": 3.5,
    }


def test_a_state_reads_back_as_written(tmp_path):
    stem = tmp_path / "paper.checkpoint"
    written = write_checkpoint(stem, a_state(5.0), CLASSES)
    assert written.name == "paper.checkpoint.r0001.json"
    doc = json.loads(written.read_text())  # plain JSON, its arrays in the npz beside it
    assert doc["format"] == 1 and doc["npz"] == "paper.checkpoint.r0001.npz"
    state = read_checkpoint(stem, CLASSES)
    assert state["key"] == ("abc", "paper", (0.37, 0.66))
    np.testing.assert_array_equal(state["theta"], [0.36, 0.65])
    assert isinstance(state["rounds"][0], Round) and state["rounds"][0].iterations == 12
    np.testing.assert_array_equal(state["rounds"][0].theta, [0.36, 0.65])
    result = state["schedules"]["UDDS"]
    expected = a_state(5.0)["schedules"]["UDDS"]
    pd.testing.assert_frame_equal(result.timeseries, expected.timeseries)
    assert result.summary["energy_mj"] == {"fuel": 1.5} and np.isnan(result.summary["nan"])
    assert state["previous_on"]["UDDS"].dtype == bool


def test_two_generations_are_kept(tmp_path):
    stem = tmp_path / "paper.checkpoint"
    for value in (1.0, 2.0, 3.0):
        write_checkpoint(stem, a_state(value), CLASSES)
    assert [n for n, _ in generations(stem)] == [3, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "paper.checkpoint.r0002.json",
        "paper.checkpoint.r0002.npz",
        "paper.checkpoint.r0003.json",
        "paper.checkpoint.r0003.npz",
    ]


class _Payload:
    """What a crafted pickle runs when it is loaded."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@pytest.mark.parametrize(
    "damage", ["truncated", "empty", "foreign", "pickle", "npz changed", "npz missing"]
)
def test_a_bad_checkpoint_is_one_warning_and_the_one_before_is_used(tmp_path, damage):
    stem = tmp_path / "paper.checkpoint"
    write_checkpoint(stem, a_state(1.0), CLASSES)
    newest = write_checkpoint(stem, a_state(2.0), CLASSES)
    marker = tmp_path / "the payload ran"
    if damage == "truncated":
        newest.write_text(newest.read_text()[:200])
    elif damage == "empty":
        newest.write_text("")
    elif damage == "foreign":
        newest.write_text(json.dumps({"hello": "world"}))
    elif damage == "pickle":
        newest.write_bytes(pickle.dumps(_Payload(marker)))
    elif damage == "npz changed":
        newest.with_suffix(".npz").write_bytes(b"PK\x03\x04 not the arrays")
    else:
        newest.with_suffix(".npz").unlink()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        state = read_checkpoint(stem, CLASSES)
    assert state["best"][0] == 1.0  # the previous round's checkpoint
    assert not marker.exists()
    messages = [str(w.message) for w in caught if w.category is CheckpointWarning]
    assert len(messages) == 1 and "\n" not in messages[0] and "r0002.json" in messages[0]
    assert (tmp_path / "paper.checkpoint.r0002.json.bad").exists()
    assert [n for n, _ in generations(stem)] == [1]


def test_an_old_pickle_checkpoint_is_never_loaded(tmp_path):
    marker = tmp_path / "the payload ran"
    (tmp_path / "paper.checkpoint.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    assert read_checkpoint(tmp_path / "paper.checkpoint", CLASSES) is None
    assert not marker.exists()


def test_a_run_resumes_from_the_last_good_checkpoint(small_config, tmp_path):
    """The finished run's checkpoint is damaged: the run resumes after its first round and
    ends where the uninterrupted run ends."""
    start = small_config.space.reference
    stem = tmp_path / "paper.checkpoint"
    whole = run_codesign(small_config, start, "paper", checkpoint=stem)
    found = generations(stem)
    assert len(found) == 2
    found[0][1].write_text("{")  # truncated
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resumed = run_codesign(small_config, start, "paper", checkpoint=stem)
    assert any(w.category is CheckpointWarning for w in caught)
    assert len(resumed.rounds) == len(whole.rounds)
    assert resumed.combined_l_per_100km == pytest.approx(whole.combined_l_per_100km, rel=1e-9)


def small_config_file(tmp_path, extra=""):
    path = tmp_path / "small.toml"
    path.write_text(
        '[codesign]\nname = "small"\ncycles = [{name = "UDDS", weight = 1.0, head_s = 60}]\n'
        "[bounds]\nk1 = [0.31, 0.43]\n[constraints]\nlaunch_0_100 = false\n"
        "[outer]\nmax_rounds = 1\n[dp]\nsoc_grid = 51\n" + extra
    )
    return path


def test_a_checkpoint_path_that_is_a_directory_is_refused_before_any_round(
    tmp_path, capsys, monkeypatch
):
    import psfhv_opt.codesign.outer as outer

    def refuse(*args, **kwargs):
        raise AssertionError("a round ran before the checkpoint path was checked")

    monkeypatch.setattr(outer, "_schedules", refuse)
    monkeypatch.setattr(outer, "launch_reference", refuse)
    out = tmp_path / "out"
    (out / "starts" / "base.checkpoint.r0001.json").mkdir(parents=True)
    assert (
        main(
            ["codesign", "--config", str(small_config_file(tmp_path)), "--out", str(out), "--quiet"]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "is a directory" in err, err
    assert not list(out.rglob("*.tmp"))


def test_a_cycle_path_is_relative_to_the_config_file(tmp_path, capsys, monkeypatch):
    """Defect 11: as in sweep configs."""
    from psfhv_opt.codesign import load_config

    folder = tmp_path / "study"
    folder.mkdir()
    (folder / "trip.csv").write_text(
        "time_s,speed_kmh\n" + "".join(f"{t},{min(t, 10) * 3}\n" for t in range(40))
    )
    path = small_config_file(folder).rename(folder / "c.toml")
    path.write_text(
        path.read_text().replace(
            'name = "UDDS", weight = 1.0, head_s = 60', 'name = "trip.csv", weight = 1.0'
        )
    )
    monkeypatch.chdir(tmp_path)
    config = load_config(path)
    assert config.cycles[0].load().n_steps == 39
    path.write_text(path.read_text().replace("trip.csv", "missing.csv"))
    assert main(["codesign", "--config", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "codesign.cycles[0].name = 'missing.csv'" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "bounds, needle",
    [
        ('["a", 2.5]', "bounds.k1 = ['a', 2.5]: must be [low, high], two numbers"),
        ("[0.3, true]", "bounds.k1 = [0.3, True]"),
        ("0.35", "bounds.k1 = 0.35"),
    ],
)
def test_bad_bounds_name_the_key_and_file(tmp_path, capsys, bounds, needle):
    """Defect 9."""
    path = small_config_file(tmp_path)
    path.write_text(path.read_text().replace("k1 = [0.31, 0.43]", f"k1 = {bounds}"))
    assert main(["codesign", "--config", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and str(path) in err, err


def test_an_infeasible_codesign_exits_1_not_2(tmp_path, capsys):
    """Defect 6: a co-design that runs and finds no design is a result (exit 1), not bad
    input (2)."""
    (tmp_path / "absurd.csv").write_text(
        "time_s,speed_mps\n"
        + "".join(f"{t},{v}\n" for t, v in enumerate([0, 0, 8, 16, 24, 32, 32, 32]))
    )
    path = small_config_file(tmp_path)
    path.write_text(
        path.read_text().replace(
            'name = "UDDS", weight = 1.0, head_s = 60', 'name = "absurd.csv", weight = 1.0'
        )
    )
    assert main(["codesign", "--config", str(path), "--quiet", "--no-verify"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not ok: start 'base' failed (dp_failed)" in err, err
