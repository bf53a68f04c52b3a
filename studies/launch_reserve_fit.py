"""The design law's s0 and beta fitted at equal final SOC on the fixed training set.

``studies/launch_reserve_training.py`` reads beta and s0 off DP's optimal runs (medians at
60 km/h and above). This script fits them instead by the cost that the benchmark scores:
the law's gap to DP at equal final SOC, summed over the same fixed training set of
synthetic cycles (:func:`launch_reserve_training.training_set`, never a cycle the law is
evaluated or reported on), at the paper's design:

    cost(s0, beta, K, s_min) = sum_c [F_c - D_c(SOC_end,c)] / D_c(SOC_0)   [-]

F_c the law's fuel [g] on training cycle c from SOC_0 = 0.6, SOC_end,c its final SOC, D_c(x)
[g] DP's fuel from SOC_0 to x (the ``dp-rerun`` correction of the benchmark), linear
between DP runs to final SOCs on a 0.02 lattice that brackets every SOC_end,c reached. The
member of the grid (:data:`MEMBERS`: s0, beta, the gain K and the least factor s_min) with
the least cost is the fit.

    python studies/launch_reserve_fit.py [--soc-grid 601] [--out DIR]
    python studies/launch_reserve_fit.py --training transient \
        --out results/launch_reserve_fit_transient
    python studies/launch_reserve_fit.py --training transient --form bend \
        --out results/launch_reserve_fit_bend

``--training transient`` adds to the training set four seeded micro-trip cycles with hard
launches and a speed that keeps changing while driving (:func:`psfhv_opt.random_cycles.
transient`, seeds :data:`TRANSIENT_SEEDS`; the trapezoids have neither), still no cycle the
law is evaluated or reported on. ``--form bend`` fits the law's bend near SOC 0 (the
factor rises by K_b ln(SOC_b / SOC) below the design's held-mode threshold SOC_b,
:data:`BEND_MEMBERS`) instead of the grid of s0, beta, K and s_min.

Resumable: the law's runs go to ``law_runs.csv`` and DP's to ``dp_runs.csv`` as they
finish; ``constants.json`` holds the cost of every member and the fit.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))

import psfhv_opt  # noqa: E402
from launch_reserve_training import SOC_INITIAL, training_set  # noqa: E402
from psfhv_opt.random_cycles import transient  # noqa: E402
from psfhv_opt.strategies import dp  # noqa: E402
from psfhv_opt.strategies import launch_reserve_ecms as lr  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: The grid of the fit: s0 [-] (factor at the target) and beta [-] (target / SOC_en(v)) at
#: the law's gain K = 20 [-/unit SOC], and a lower K at the middle of that grid.
S0S = (2.6, 2.85, 3.1, 3.35, 3.6)
BETAS = (0.6, 0.8, 1.02)
GAINS = (20.0, 10.0, 5.0)
#: the least factor s_min [-] (the law's clip at high SOC), at the medians' s0 and beta
S_MINS = (0.5, 1.0, 1.5, 2.0)
MEMBERS = (
    [(s0, beta, GAINS[0], S_MINS[0]) for s0 in S0S for beta in BETAS]
    + [
        (s0, beta, gain, S_MINS[0])
        for gain in GAINS[1:]
        for s0 in (2.85, 3.1, 3.35)
        for beta in (0.8, 1.02)
    ]
    + [(2.85, 1.02, GAINS[0], s_min) for s_min in S_MINS[1:]]
)
#: The bend's members: K_b [-] at (s0, beta) the law's and the next member of the
#: trapezoid fit (K = 20, s_min = 0.5)
BENDS = (0.5, 1.0, 2.0)
BEND_MEMBERS = [
    (s0, beta, GAINS[0], S_MINS[0], bend)
    for s0, beta in ((2.85, 1.02), (3.1, 0.8))
    for bend in BENDS
]
#: The seeds of the transient training cycles (``--training transient``)
TRANSIENT_SEEDS = (3000, 3001, 3002, 3003)
#: [-] the lattice of final SOCs DP is run to
LATTICE = 0.02


def _append(path: Path, row: dict) -> None:
    pd.DataFrame([row]).to_csv(path, mode="a", header=not path.exists(), index=False)


def _done(path: Path, keys: list[str]) -> set:
    if not path.is_file():
        return set()
    old = pd.read_csv(path)
    return set(zip(*(old[k].astype(str) for k in keys)))


KEYS = ["s0", "beta", "gain_per_soc", "s_min", "bend_gain"]


def _read(path: Path) -> pd.DataFrame:
    table = pd.read_csv(path)
    if "bend_gain" not in table:  # rows written before the bend: none
        table["bend_gain"] = 0.0
    return table


def training_cycles(which: str) -> list:
    """The training set: the trapezoids (``stop-and-go``) or with the transient cycles."""
    cycles = training_set()
    if which == "transient":
        cycles += [transient(seed) for seed in TRANSIENT_SEEDS]
    return cycles


def law_runs(params, cycles, members, path: Path) -> pd.DataFrame:
    """The law's fuel [g] and final SOC [-] of every member on every training cycle."""
    done = set()
    if path.is_file():
        old = _read(path)
        if list(old.columns) != list(pd.read_csv(path, nrows=0).columns):
            # rows of the law before the bend: written again with its column
            order = ["cycle", *KEYS] + [c for c in old.columns if c not in ["cycle", *KEYS]]
            old[order].to_csv(path, index=False)
        done = set(zip(*(old[k].astype(str) for k in ["cycle"] + KEYS)))
    for s0, beta, gain, s_min, bend in members:
        law = dataclasses.replace(
            lr.law_for(params),
            s0=s0,
            neutral_factor=beta,
            gain_per_soc=gain,
            s_min=s_min,
            bend_gain=bend,
        )
        for cycle in cycles:
            if (cycle.name, str(s0), str(beta), str(gain), str(s_min), str(float(bend))) in done:
                continue
            s = lr.solve(params, cycle, SOC_INITIAL, law=law).summary
            row = {
                "cycle": cycle.name,
                "s0": s0,
                "beta": beta,
                "gain_per_soc": gain,
                "s_min": s_min,
                "bend_gain": float(bend),
                "status": str(s["status"]),
                "fuel_g": s["fuel_g"],
                "soc_final": s["soc_final"],
                "wall_s": s["wall_s"],
                "load_average_1min": os.getloadavg()[0],
            }
            _append(path, row)
            print(row, flush=True)
    return _read(path)


def lattice_nodes(soc_finals: np.ndarray) -> list[float]:
    """The final SOCs [-] DP is run to: the lattice points around each SOC reached, and
    SOC_0."""
    nodes = {SOC_INITIAL}
    for x in soc_finals:
        lo = math.floor(max(float(x), 0.0) / LATTICE) * LATTICE
        nodes |= {round(lo, 4), round(min(lo + LATTICE, 1.0), 4)}
    return sorted(nodes)


def dp_runs(params, cycles, laws: pd.DataFrame, soc_grid: int, path: Path) -> pd.DataFrame:
    """DP's fuel [g] from SOC_0 to each lattice node of each cycle (:func:`lattice_nodes`)."""
    done = _done(path, ["cycle", "soc_final_target"])
    for cycle in cycles:
        reached = laws.loc[laws.cycle == cycle.name, "soc_final"].to_numpy(float)
        for x in lattice_nodes(reached):
            if (cycle.name, str(x)) in done:
                continue
            s = dp.solve(
                params, cycle, SOC_INITIAL, soc_final=x, soc_grid=soc_grid, workers=1
            ).summary
            row = {
                "cycle": cycle.name,
                "soc_final_target": x,
                "status": str(s["status"]),
                "fuel_g": s["fuel_g"],
                "soc_final": s["soc_final"],
                "soc_grid": soc_grid,
                "wall_s": s["wall_s"],
                "load_average_1min": os.getloadavg()[0],
            }
            _append(path, row)
            print(row, flush=True)
    return pd.read_csv(path)


def costs(
    laws: pd.DataFrame, dps: pd.DataFrame, count_unreturned: bool = False
) -> tuple[pd.DataFrame, list[str]]:
    """Each member's gap [%] at equal final SOC per training cycle and their sum, and the
    cycles left out. The gap's denominator is D_c(SOC_0); a cycle DP cannot bring back to
    SOC_0 on its grid (its window is missed) is left out, for every member alike, unless
    ``count_unreturned``: then its denominator is DP's fuel to the highest final SOC it
    reached, a per-cycle scale the same for every member (the transient cycles end with
    the flywheel empty: their transients hardly let it charge). A cycle with no DP run
    that reached its final SOC is always left out. A member the law cannot drive through
    a cycle costs inf."""
    ok = dps[(dps.status.isin(["ok", "soc_window_missed"]))]
    ok = ok[(ok.soc_final - ok.soc_final_target).abs() <= 0.005]
    refs = ok[np.isclose(ok.soc_final_target, SOC_INITIAL)].set_index("cycle").fuel_g
    if count_unreturned:
        highest = ok.sort_values("soc_final_target").groupby("cycle").fuel_g.last()
        refs = pd.concat([refs, highest[~highest.index.isin(refs.index)]])
    left_out = sorted(set(laws.cycle) - set(refs.index))
    rows = []
    for (s0, beta, gain, s_min, bend), part in laws.groupby(KEYS):
        gaps = {}
        for _, r in part[~part.cycle.isin(left_out)].iterrows():
            d = ok[ok.cycle == r.cycle].sort_values("soc_final_target")
            if r.status != "ok":
                gaps[r.cycle] = math.inf
                continue
            x = min(max(float(r.soc_final), 0.0), 1.0)
            d_end = np.interp(x, d.soc_final_target, d.fuel_g)
            gaps[r.cycle] = 100.0 * (r.fuel_g - d_end) / float(refs[r.cycle])
        rows.append(
            {
                "s0": s0,
                "beta": beta,
                "gain_per_soc": gain,
                "s_min": s_min,
                "bend_gain": bend,
                "cost_pct": float(sum(gaps.values())),
                **gaps,
            }
        )
    # ties go to the first member in (s0, beta, K, s_min) order (the groupby sorts them)
    return pd.DataFrame(rows).sort_values("cost_pct", kind="stable"), left_out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--soc-grid", type=int, default=601)
    parser.add_argument("--out", default=str(ROOT / "results" / "launch_reserve_fit"))
    parser.add_argument("--training", choices=("stop-and-go", "transient"), default="stop-and-go")
    parser.add_argument("--form", choices=("law", "bend"), default="law")
    parser.add_argument(
        "--count-unreturned",
        action="store_true",
        help="count the cycles DP cannot bring back to SOC_0 (default with --training transient)",
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = psfhv_opt.default_params()
    cycles = training_cycles(args.training)
    members = [(*m, 0.0) for m in MEMBERS] if args.form == "law" else BEND_MEMBERS
    laws = law_runs(params, cycles, members, out / "law_runs.csv")
    names = {c.name for c in cycles}
    keep = laws.cycle.isin(names) & laws[KEYS].apply(tuple, axis=1).isin(
        [tuple(float(x) for x in m) for m in members]
    )
    laws = laws[keep]
    dps = dp_runs(params, cycles, laws, args.soc_grid, out / "dp_runs.csv")
    count = args.count_unreturned or args.training == "transient"
    table, left_out = costs(laws, dps, count_unreturned=count)
    best = table.iloc[0]
    payload = {
        "design": "paper",
        "soc_initial": SOC_INITIAL,
        "dp_soc_grid": args.soc_grid,
        "dp_soc_spacing": dp.DEFAULT_SOC_SPACING,
        "training": args.training,
        "form": args.form,
        "training_cycles": [c.name for c in cycles],
        "count_unreturned": count,
        "left_out_cycles": left_out,
        "fit": {
            "s0": float(best.s0),
            "beta": float(best.beta),
            "gain_per_soc": float(best.gain_per_soc),
            "s_min": float(best.s_min),
            "bend_gain": float(best.bend_gain),
            "cost_pct": best.cost_pct,
        },
        "members": table.to_dict(orient="records"),
        "load_average_1min": os.getloadavg()[0],
    }
    (out / "constants.json").write_text(json.dumps(payload, indent=1))
    print(table.to_string(index=False))
    print(f"left out (no DP run to SOC {SOC_INITIAL} or none that reached its SOC): {left_out}")
    print(
        f"fit: s0 = {best.s0}, beta = {best.beta}, K = {best.gain_per_soc}, "
        f"s_min = {best.s_min}, K_b = {best.bend_gain} "
        f"(training cost {best.cost_pct:+.2f} %)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
