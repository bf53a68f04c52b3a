"""One exit-code contract for every command (issue 25, defects 6, 7 and 10): 0 every result
ok, 1 it ran but a result is not ok, 2 bad input (one line), 130 interrupted; in every
``--help`` and in the README's "Errors and exit codes", which these tests hold to the code."""

import argparse
import re
import subprocess
import sys
from pathlib import Path

import pytest

from psfhv_opt.cli import COMMANDS, build_parser, main
from psfhv_opt.commands.common import EXIT_CODES

ROOT = Path(__file__).resolve().parents[1]
ABSURD = "time_s,speed_mps\n0,0\n1,0\n2,8\n3,16\n4,24\n5,32\n6,32\n7,32\n"


def one_line(capsys, *needles) -> str:
    err = capsys.readouterr().err.strip()
    lines = err.splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return parser, action.choices


def exit_one_meaning(name: str) -> str:
    epilog = subparsers()[1][name].epilog
    return next(line.strip() for line in epilog.splitlines() if "exit 1" in line)


@pytest.fixture
def absurd(tmp_path):
    path = tmp_path / "absurd.csv"
    path.write_text(ABSURD)
    return path


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_help_states_the_contract(name, capsys):
    assert main([name, "--help"]) == 0
    text = capsys.readouterr().out
    assert EXIT_CODES.replace(" ", "") in text.replace(" ", "").replace("\n", "")
    assert "exit 1" in text


def test_the_readme_section_matches_every_help():
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Errors and exit codes", 1)[1].split("\n## ", 1)[0]
    for code in ("`0`", "`1`", "`2`", "`130`"):
        assert code in section
    for name in COMMANDS:
        meaning = exit_one_meaning(name)
        row = next((line for line in section.splitlines() if line.startswith(f"| `{name}`")), None)
        assert row is not None, f"README: no row for {name}"
        text = meaning.removeprefix("exit 1: ").removeprefix("exit 1 ")
        assert text in row, (row, text)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["run", "--strategy", "nope"], "argument --strategy: invalid choice: 'nope'"),
        (["run", "--soc-init", "half"], "argument --soc-init: invalid float value: 'half'"),
        (["sweep"], "the following arguments are required: --config, --out"),
        (["nonsense"], "argument COMMAND: invalid choice: 'nonsense'"),
        (["run", "--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_argparse_errors_are_one_line_with_a_help_hint(argv, needle):
    """Defect 10: usage text is not printed; the line points to --help."""
    proc = subprocess.run(
        [sys.executable, "-m", "psfhv_opt.cli", *argv], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "--help" in lines[0], proc.stderr
    assert "usage:" not in proc.stderr


@pytest.mark.parametrize("name", list(COMMANDS))
def test_an_interrupt_is_130_with_one_line(name, monkeypatch, capsys):
    add, _ = COMMANDS[name]

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setitem(COMMANDS, name, (add, interrupted))
    argv = {
        "sweep": ["sweep", "--config", "c.toml", "--out", "o"],
        "sweep-report": ["sweep-report", "o"],
        "codesign": ["codesign", "--config", "c.toml"],
    }.get(name, [name])
    assert main(argv) == 130
    one_line(capsys, f"psfhv-opt {name}: interrupted")


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["info", "--design", "missing.toml"], "does not exist"),
        (["cycles", "--json", "--design", "x"], "unrecognized arguments"),
        (["run", "--cycle", "missing.csv"], "not an existing CSV file"),
        (["compare", "--soc-init", "2"], "--soc-init = 2.0"),
        (["performance", "--dt", "0"], "dt_s"),
        (["sweep", "--config", "missing.toml", "--out", "o"], "does not exist"),
        (["sweep-report", "missing-dir"], "does not exist"),
        (["compare-vehicles", "--design", "missing.toml"], "does not exist"),
        (["codesign", "--config", "missing.toml"], "does not exist"),
        (["sensitivity", "--soc-grid", "1"], "--soc-grid = 1"),
    ],
)
def test_bad_input_is_2_for_every_command(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    one_line(capsys, needle)


def test_run_is_0_when_ok_and_1_when_not(absurd, capsys):
    assert main(["run", "--cycle", "UDDS", "--strategy", "ecms", "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    assert (
        main(["run", "--cycle", str(absurd), "--strategy", "dp", "--soc-grid", "51", "--quiet"])
        == 1
    )
    one_line(capsys, "psfhv-opt run: infeasible")


def test_compare_is_1_when_every_strategy_is_infeasible(absurd, capsys):
    """Defect 6: it exited 0."""
    assert main(["compare", "--cycle", str(absurd), "--soc-grid", "51", "--quiet"]) == 1
    line = one_line(capsys, "psfhv-opt compare: not ok:")
    assert re.search(r"ecms (infeasible|failed)", line)


def test_sweep_is_0_when_ok_and_1_when_a_unit_fails(tmp_path, capsys):
    study = tmp_path / "study.toml"
    study.write_text(
        '[study]\ncycles = [{name = "UDDS", head_s = 120}]\n'
        'strategies = ["ecms"]\n[strategy.ecms]\nequivalence_factor = 3.0\n'
    )
    assert main(["sweep", "--config", str(study), "--out", str(tmp_path / "a"), "--quiet"]) == 0
    (tmp_path / "absurd.csv").write_text(ABSURD)
    study.write_text(study.read_text().replace('{name = "UDDS", head_s = 120}', '"absurd.csv"'))
    capsys.readouterr()
    assert main(["sweep", "--config", str(study), "--out", str(tmp_path / "b"), "--quiet"]) == 1
    one_line(capsys, "psfhv-opt sweep: not ok: 1 of 1 units ended not ok")
    # stored failures still count on a re-run that skips them
    assert main(["sweep", "--config", str(study), "--out", str(tmp_path / "b"), "--quiet"]) == 1


def test_a_missing_fast_extra_is_one_line_naming_it(tmp_path):
    """Defect 7: backend = "jax" or tuning = "batched" without jax installed."""
    study = tmp_path / "study.toml"
    study.write_text(
        '[study]\ncycles = [{name = "UDDS", head_s = 60}]\nstrategies = ["ecms"]\n'
        '[strategy.ecms]\ntuning = "batched"\n'
    )
    code = (
        "import sys; sys.modules['jax'] = None; from psfhv_opt.cli import main; "
        "sys.exit(main(sys.argv[1:]))"
    )
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            code,
            "sweep",
            "--config",
            str(study),
            "--out",
            str(tmp_path / "out"),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "'fast' extra" in lines[0] and "psfhv-opt[fast]" in lines[0], (
        proc.stderr
    )
    assert not (tmp_path / "out").exists()
