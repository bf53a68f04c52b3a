"""Behaviour is pinned: the README results table, Table 3 and the quick sweep reproduce the
numbers in ``tests/reference/behaviour.json`` to a tolerance that means something:
1e-6 relative for DP and ECMS (far below any difference a user reads, far above the
round-off of a new numpy or BLAS), 1e-4 for the NLP (Ipopt's path depends on MUMPS and
BLAS; its tolerance is 1e-6 on the scaled problem); statuses exactly (docs/benchmarks.md).

A refactor must leave them unchanged. A change of the physics or of a strategy that moves
them on purpose rewrites the file (``python tests/test_reference_results.py --write``) in
the same commit, and the commit message and the docs say which numbers moved and why.
The cases run full cycles: they are behind the ``integration`` marker (``.ci/run`` runs
them; ``python -m pytest -m integration`` here). They use the package only: the README's
table is every registered strategy on UDDS and HWFET from SOC 0.6 at its defaults, as
``studies/readme_results.py`` runs them; Table 3 is tuned ECMS with each loss model from
the paper's initial SOCs, as ``studies/table3.py`` runs it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = Path(__file__).resolve().parent / "reference" / "behaviour.json"
#: Relative tolerance of a pinned number: Ipopt's results (the NLP), everything else.
RTOL_IPOPT = 1e-4
RTOL = 1e-6
KEYS = ("fuel_g", "soc_final", "status")
#: The README's initial SOC; Table 3's, per cycle (the paper's).
README_SOC = 0.6
TABLE3_SOC = {"HWFET": 0.63, "UDDS": 0.605}


def _row(result) -> dict:
    return {k: result.summary[k] for k in KEYS}


def _readme_row(name: str) -> dict:
    """One row of the README table: ``CYCLE/STRATEGY`` at its defaults from SOC 0.6."""
    from psfhv_opt import default_params, load_cycle
    from psfhv_opt.strategies import run_strategy

    cycle, strategy = name.split("/", 1)
    return _row(run_strategy(strategy, default_params(), load_cycle(cycle), README_SOC))


def _table3_row(name: str) -> dict:
    """One row of Table 3: ``CYCLE/LOSS_MODEL``, tuned ECMS from the paper's initial SOC."""
    import dataclasses

    from psfhv_opt import default_params, load_cycle
    from psfhv_opt.strategies import ecms

    cycle, loss_model = name.split("/", 1)
    base = default_params()
    params = dataclasses.replace(
        base, transmission=dataclasses.replace(base.transmission, loss_model=loss_model)
    )
    result = ecms.solve(params, load_cycle(cycle), TABLE3_SOC[cycle])
    return {**_row(result), "equivalence_factor": result.diagnostics["equivalence_factor"]}


def _readme_names() -> tuple[str, ...]:
    from psfhv_opt.strategies import STRATEGIES

    return tuple(f"{cycle}/{name}" for cycle in ("UDDS", "HWFET") for name in STRATEGIES)


#: The cases whose rows are independent runs, so that each row is a test of its own (and
#: ``pytest -n`` spreads them over the cores): the row names and the function of one row.
ROW_CASES = {
    "readme": (_readme_names, _readme_row),
    "table3": (
        lambda: tuple(
            f"{cycle}/{model}" for model in ("throughput", "lumped") for cycle in TABLE3_SOC
        ),
        _table3_row,
    ),
}


def _sweep_quick_rows(corners_only: bool = False) -> dict:
    """The quick sweep's rows; ``corners_only``: of its grid, only the first and the last
    design (and every other set), which the integration test pins at a quarter of the cost;
    the reference file keeps all of them."""
    from psfhv_opt.sweep import load_study, read_results, run_sweep

    study = load_study(ROOT / "studies" / "sweep_quick.toml")
    if corners_only:
        sets = tuple(
            dataclasses.replace(s, designs=(s.designs[0], s.designs[-1])) if s.kind == "grid" else s
            for s in study.design_sets
        )
        study = dataclasses.replace(study, design_sets=sets)
    with tempfile.TemporaryDirectory() as out:
        run_sweep(study, out, jobs=2, progress=False)
        table = read_results(out)
    rows = {}
    for r in table.itertuples():
        name = f"k1={r.k1:g},k3={r.k3:g},k_fd={r.k_fd:g}/{r.strategy}"
        rows[name] = {
            k: (
                None
                if isinstance(getattr(r, k), float) and math.isnan(getattr(r, k))
                else getattr(r, k)
            )
            for k in KEYS
        }
    return rows


def _case_rows(case: str):
    names, one_row = ROW_CASES[case]
    return lambda: {name: one_row(name) for name in names()}


CASES = {
    "readme": _case_rows("readme"),
    "table3": _case_rows("table3"),
    "sweep_quick": _sweep_quick_rows,
}


def _plain(value):
    if hasattr(value, "item"):
        value = value.item()
    return value


def compute(case: str) -> dict:
    return {name: {k: _plain(v) for k, v in row.items()} for name, row in CASES[case]().items()}


def rtol(name: str) -> float:
    """The tolerance of a row: Ipopt's (a row of the NLP) or DP's and ECMS's."""
    return RTOL_IPOPT if name.endswith("/nlp") else RTOL


def _assert_same(case: str, got: dict, want: dict) -> None:
    assert sorted(got) == sorted(want), f"{case}: rows differ: {sorted(got)} vs {sorted(want)}"
    for name, row in want.items():
        for key, expected in row.items():
            actual = got[name][key]
            where = f"{case} {name} {key}"
            if isinstance(expected, float):
                assert actual is not None and math.isclose(
                    actual, expected, rel_tol=rtol(name), abs_tol=1e-12
                ), f"{where}: {actual!r} != reference {expected!r}"
            else:
                assert actual == expected, f"{where}: {actual!r} != reference {expected!r}"


def test_the_tolerances_tell_a_change_from_round_off():
    want = {
        "UDDS/dp": {"fuel_g": 579.0, "status": "ok"},
        "UDDS/nlp": {"fuel_g": 578.0, "status": "ok"},
    }
    _assert_same(
        "x",
        {
            "UDDS/dp": {"fuel_g": 579.0 * (1 + 5e-7), "status": "ok"},
            "UDDS/nlp": {"fuel_g": 578.0 * (1 + 5e-5), "status": "ok"},
        },
        want,
    )
    with pytest.raises(AssertionError, match="UDDS/dp fuel_g"):
        _assert_same(
            "x",
            {
                "UDDS/dp": {"fuel_g": 579.0 * (1 + 2e-6), "status": "ok"},
                "UDDS/nlp": {"fuel_g": 578.0, "status": "ok"},
            },
            want,
        )
    with pytest.raises(AssertionError, match="UDDS/nlp fuel_g"):
        _assert_same(
            "x",
            {
                "UDDS/dp": {"fuel_g": 579.0, "status": "ok"},
                "UDDS/nlp": {"fuel_g": 578.0 * (1 + 2e-4), "status": "ok"},
            },
            want,
        )
    with pytest.raises(AssertionError, match="status"):
        _assert_same(
            "x",
            {
                "UDDS/dp": {"fuel_g": 579.0, "status": "failed"},
                "UDDS/nlp": {"fuel_g": 578.0, "status": "ok"},
            },
            want,
        )


def test_every_pinned_row_is_a_case_row():
    """The rows the tests run one by one are the rows the reference file pins."""
    reference = json.loads(REFERENCE.read_text())
    for case, (names, _) in ROW_CASES.items():
        assert sorted(names()) == sorted(reference[case]), case


@pytest.mark.integration
@pytest.mark.parametrize(
    "case,name", [(case, name) for case, (names, _) in ROW_CASES.items() for name in names()]
)
def test_reproduces_reference_row(case, name):
    want = json.loads(REFERENCE.read_text())[case][name]
    got = {k: _plain(v) for k, v in ROW_CASES[case][1](name).items()}
    _assert_same(case, {name: got}, {name: want})


@pytest.mark.integration
def test_reproduces_reference_sweep_quick():
    reference = json.loads(REFERENCE.read_text())["sweep_quick"]
    got = {
        name: {k: _plain(v) for k, v in row.items()}
        for name, row in _sweep_quick_rows(corners_only=True).items()
    }
    # 2 grid corners x {ecms, dp} + the screened-out design's rows
    assert len(got) >= 5 and set(got) <= set(reference), sorted(got)
    _assert_same("sweep_quick", got, {name: reference[name] for name in got})


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help="rewrite the reference file")
    parser.add_argument(
        "--case", choices=sorted(CASES), action="append", help="only these cases (default: all)"
    )
    args = parser.parse_args(argv)
    cases = args.case or sorted(CASES)
    reference = json.loads(REFERENCE.read_text()) if REFERENCE.is_file() else {}
    for case in cases:
        got = compute(case)
        if args.write:
            reference[case] = got
        else:
            _assert_same(case, got, reference[case])
            print(f"{case}: reproduced ({len(got)} rows)")
    if args.write:
        REFERENCE.parent.mkdir(parents=True, exist_ok=True)
        REFERENCE.write_text(json.dumps(reference, indent=1, sort_keys=True) + "\n")
        print(f"wrote {REFERENCE}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
