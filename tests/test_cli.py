"""The psfhv-opt command line: info, design files, bad input."""

import json
import subprocess
import sys

import pytest

from psfhv_opt.cli import main


def test_info_json_reports_mode_points_and_feasibility(capsys):
    assert main(["info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["mode_points"]["n_engine_neutral"] == pytest.approx(0.33 / 0.66)
    assert info["mode_points"]["n_flywheel_neutral"] == pytest.approx(0.33 / 0.37)
    assert info["feasible"] is True
    assert info["derived"]["flywheel_energy_max_kj"] == pytest.approx(1066, rel=1e-3)
    assert info["derived"]["engine_power_max_kw"] == pytest.approx(119, rel=1e-3)


def test_write_design_and_read_it_back(tmp_path, capsys):
    path = tmp_path / "design.toml"
    assert main(["info", "--write-design", str(path)]) == 0
    text = path.read_text().replace("k3 = 0.33", "k3 = 0.2")
    path.write_text(text)
    capsys.readouterr()
    assert main(["info", "--design", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["design"]["k3"] == 0.2
    assert info["feasible"] is False and "n_min" in info["feasibility_reason"]


@pytest.mark.parametrize(
    "content, needle",
    [
        ("[design]\nk1 = 0.66\n", "k1"),
        ("[design]\nk_fd = -2.0\n", "k_fd"),
        ("[engine]\ninertia_kg_m2 = 0\n", "inertia_kg_m2"),
    ],
)
def test_bad_design_is_one_line_on_stderr_and_exit_2(tmp_path, content, needle):
    path = tmp_path / "bad.toml"
    path.write_text(content)
    proc = subprocess.run(
        [sys.executable, "-m", "psfhv_opt.cli", "info", "--design", str(path)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr


def test_bad_cycle_file_exit_2(tmp_path, capsys):
    path = tmp_path / "cycle.csv"
    path.write_text("time_s,speed_mps\n0,0\n1,-3\n")
    assert main(["run", "--cycle", str(path)]) == 2
    err = capsys.readouterr().err
    assert "speed must be >= 0" in err and len(err.strip().splitlines()) == 1


def test_bad_soc_exit_2(capsys):
    assert main(["run", "--soc-init", "1.5"]) == 2
    assert "--soc-init = 1.5: allowed range is [0, 1]" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["run", "compare"])
def test_design_outside_the_full_hybrid_rule_is_rejected(tmp_path, capsys, command):
    path = tmp_path / "narrow.toml"
    path.write_text("[design]\nn_max = 0.8\n")  # N_fn = 0.892 lies outside the CVT range
    assert main([command, "--design", str(path), "--cycle", "UDDS"]) == 2
    err = capsys.readouterr().err
    assert "N_fn" in err and "n_max = 0.8" in err and len(err.strip().splitlines()) == 1


def test_every_subcommand_help_has_a_description_and_an_example():
    from psfhv_opt.cli import COMMANDS, build_parser

    parser = build_parser()
    subparsers = next(a for a in parser._actions if a.dest == "command").choices
    assert set(subparsers) == set(COMMANDS)
    for name, sub in subparsers.items():
        text = sub.format_help()
        assert sub.description and len(sub.description) > 40, name
        examples = text.split("examples:", 1)[1]
        assert f"psfhv-opt {name} " in examples or examples.strip() == f"psfhv-opt {name}", name


def short_csv(tmp_path):
    path = tmp_path / "short.csv"
    path.write_text(
        "time_s,speed_mps\n" + "".join(f"{t},{min(t, 80 - t, 10) / 2}\n" for t in range(81))
    )
    return str(path)


def bars(text: str) -> bool:
    return "%|" in text or "/s]" in text or "it]" in text


def test_progress_bars_show_by_default(tmp_path, capsys):
    assert main(
        [
            "run",
            "--cycle",
            short_csv(tmp_path),
            "--strategy",
            "dp",
            "--soc-grid",
            "51",
            "--ratio-grid",
            "11",
        ]
    ) in (0, 1)
    assert bars(capsys.readouterr().err)


@pytest.mark.parametrize(
    "command",
    [
        ["run", "--cycle", "{csv}", "--strategy", "dp", "--soc-grid", "51", "--ratio-grid", "11"],
        ["run", "--cycle", "{csv}", "--strategy", "adaptive-ecms"],
        ["compare", "--cycle", "{csv}", "--soc-grid", "51", "--ratio-grid", "11"],
        ["performance", "--dt", "0.05"],
        ["compare-vehicles", "--quick"],
        ["sweep", "--config", "{study}", "--out", "{out}"],
    ],
)
def test_quiet_turns_off_every_progress_bar(tmp_path, capsys, command):
    study = tmp_path / "study.toml"
    study.write_text(
        '[study]\ncycles = ["{csv}"]\nstrategies = ["ecms"]\n'
        "[strategy.ecms]\nequivalence_factor = 3.0\n".replace("{csv}", short_csv(tmp_path))
    )
    args = [
        a.replace("{csv}", short_csv(tmp_path))
        .replace("{study}", str(study))
        .replace("{out}", str(tmp_path / "out"))
        for a in command
    ]
    assert main(args + ["--quiet"]) in (0, 1)
    err = capsys.readouterr().err
    assert not bars(err), err


def test_every_command_that_runs_a_design_takes_design(tmp_path, capsys):
    """The README: every command that runs a design takes --design (sweep: the base)."""
    from psfhv_opt.cli import build_parser

    subparsers = next(a for a in build_parser()._actions if a.dest == "command").choices
    for name, sub in subparsers.items():
        takes = any("--design" in a.option_strings for a in sub._actions)
        assert takes == (name not in ("cycles", "sweep-report")), name
    design = tmp_path / "d.toml"
    design.write_text("[design]\nk_fd = 2.4\n")
    study = tmp_path / "study.toml"
    study.write_text(
        '[study]\ncycles = [{name = "UDDS", head_s = 60}]\nstrategies = ["ecms"]\n'
        "[strategy.ecms]\nequivalence_factor = 3.0\n"
    )
    out = tmp_path / "out"
    assert (
        main(
            ["sweep", "--config", str(study), "--out", str(out), "--design", str(design), "--quiet"]
        )
        == 0
    )
    from psfhv_opt.sweep import read_results

    assert list(read_results(out)["k_fd"]) == [2.4]
