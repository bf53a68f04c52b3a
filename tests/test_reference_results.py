"""Behaviour is pinned: the README results table, Table 3 and the quick sweep reproduce the
numbers in ``tests/reference/behaviour.json`` to 1e-9 relative.

A refactor must leave them unchanged. A change of the physics or of a strategy that moves
them on purpose rewrites the file (``python tests/test_reference_results.py --write``) in
the same commit, and the commit message and the docs say which numbers moved and why.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = Path(__file__).resolve().parent / "reference" / "behaviour.json"
RTOL = 1e-9
KEYS = ("fuel_g", "soc_final", "status")


def _readme_rows() -> dict:
    sys.path.insert(0, str(ROOT / "studies"))
    try:
        import readme_results
    finally:
        sys.path.pop(0)
    table, _ = readme_results.run(quick=False)
    return {f"{r.cycle}/{r.strategy}": {k: getattr(r, k) for k in KEYS}
            for r in table.itertuples()}


def _table3_rows() -> dict:
    sys.path.insert(0, str(ROOT / "studies"))
    try:
        import table3
    finally:
        sys.path.pop(0)
    rows = {}
    for loss_model in table3.LOSS_MODELS:
        for cycle in ("HWFET", "UDDS"):
            _, result = table3.run_case(cycle, loss_model, quick=False)
            s = result.summary
            rows[f"{cycle}/{loss_model}"] = {**{k: s[k] for k in KEYS},
                                             "equivalence_factor": s["diagnostics"]["equivalence_factor"]}
    return rows


def _sweep_quick_rows() -> dict:
    from psfhv_opt.sweep import load_study, read_results, run_sweep

    study = load_study(ROOT / "studies" / "sweep_quick.toml")
    with tempfile.TemporaryDirectory() as out:
        run_sweep(study, out, jobs=2, progress=False)
        table = read_results(out)
    rows = {}
    for r in table.itertuples():
        name = f"k1={r.k1:g},k3={r.k3:g},k_fd={r.k_fd:g}/{r.strategy}"
        rows[name] = {k: (None if isinstance(getattr(r, k), float) and math.isnan(getattr(r, k))
                          else getattr(r, k)) for k in KEYS}
    return rows


CASES = {"readme": _readme_rows, "table3": _table3_rows, "sweep_quick": _sweep_quick_rows}


def _plain(value):
    if hasattr(value, "item"):
        value = value.item()
    return value


def compute(case: str) -> dict:
    return {name: {k: _plain(v) for k, v in row.items()} for name, row in CASES[case]().items()}


def _assert_same(case: str, got: dict, want: dict) -> None:
    assert sorted(got) == sorted(want), f"{case}: rows differ: {sorted(got)} vs {sorted(want)}"
    for name, row in want.items():
        for key, expected in row.items():
            actual = got[name][key]
            where = f"{case} {name} {key}"
            if isinstance(expected, float):
                assert actual is not None and math.isclose(actual, expected, rel_tol=RTOL,
                                                           abs_tol=1e-12), \
                    f"{where}: {actual!r} != reference {expected!r}"
            else:
                assert actual == expected, f"{where}: {actual!r} != reference {expected!r}"


@pytest.mark.parametrize("case", sorted(CASES))
def test_reproduces_reference(case):
    reference = json.loads(REFERENCE.read_text())
    _assert_same(case, compute(case), reference[case])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help="rewrite the reference file")
    parser.add_argument("--case", choices=sorted(CASES), action="append",
                        help="only these cases (default: all)")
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
