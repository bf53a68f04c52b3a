"""What launch-reserve ECMS's gap to DP is made of: causality, the law's form, the candidates.

For each design and cycle, at equal final SOC (the law's own final SOC SOC_C; every fuel
below is brought there), in % of DP back to the initial SOC, D(0.6 -> 0.6):

* C, the causal law (the design law, :func:`launch_reserve_ecms.law_for`);
* H, the same law with its constants (s0, beta) chosen in hindsight on this very cycle:
  the least fuel at equal final SOC over the grid :data:`S0` x :data:`BETA` (C's own
  constants among them, so H <= C);
* O, the ECMS oracle (DP's policy on the same candidates, non-causal) run to SOC_C;
* D(0.6 -> SOC_C), DP's own run there.

    gap(C) = (C - H)  what causality costs: the constants not fitted on the cycle ahead
           + (H - O)  what the law's form costs: its best member against DP's policy
           + (O - D)  ECMS's candidate set (and DP's grid) against DP's

A variant ending at another SOC than SOC_C is brought there by D, interpolated linearly
between DP runs to SOC_C and SOC_C +- :data:`SOC_STEP` (``dp-rerun``).

    python studies/causal_gap_decomposition.py --designs paper --cycles UDDS HWFET
    python studies/causal_gap_decomposition.py --designs paper --cycles WLTC3b NEDC real-world \\
        --soc-grid 1201

Writes ``decomposition.csv`` (appended per design and cycle; a restarted run skips what
is there).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt.benchmark.reference import DPReference
from psfhv_opt.benchmark.suite import cycle_set
from psfhv_opt.strategies import ecms_oracle
from psfhv_opt.strategies import launch_reserve_ecms as lr

sys.path.insert(0, str(Path(__file__).resolve().parent))
from causal_benchmark import designs  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SOC_INITIAL = 0.6
S0 = (2.4, 2.6, 2.85, 3.1, 3.4)
BETA = (0.8, 0.9, 1.02, 1.15, 1.3)
SOC_STEP = 0.03


def _d_curve(reference: DPReference, soc_c: float):
    """D(0.6 -> x) [g] for x near SOC_C: linear through DP runs to SOC_C and SOC_C +- step."""
    points = sorted({min(max(x, 0.0), 1.0) for x in (soc_c - SOC_STEP, soc_c, soc_c + SOC_STEP)})
    values = [(x, reference.dp_value_to_g(x)) for x in points]
    values = [(x, d) for x, d in values if math.isfinite(d)]
    xs, ds = (np.array(v) for v in zip(*values))

    def at(x: float) -> float:
        if xs.size == 1:
            return float(ds[0])
        i = int(np.clip(np.searchsorted(xs, x) - 1, 0, xs.size - 2))
        return float(ds[i] + (ds[i + 1] - ds[i]) * (x - xs[i]) / (xs[i + 1] - xs[i]))

    return at


def decompose(name, params, cycle, dp_options: dict, cache: Path) -> dict:
    reference = DPReference(params, cycle, SOC_INITIAL, dp_options=dp_options, cache_dir=cache)
    d_back = reference.dp_value_to_g(SOC_INITIAL)
    law = lr.law_for(params)
    runs = {}
    for s0, beta in itertools.product(S0, BETA):
        variant = dataclasses.replace(law, s0=s0, neutral_factor=beta)
        s = lr.solve(params, cycle, SOC_INITIAL, law=variant).summary
        runs[s0, beta] = (str(s["status"]), s["fuel_g"], min(max(s["soc_final"], 0.0), 1.0))
    status_c, fuel_c, soc_c = runs[law.s0, law.neutral_factor]
    row = {
        "design": name,
        "cycle": cycle.name,
        "status": status_c,
        "fuel_g": fuel_c,
        "soc_final": soc_c,
        "dp_back_g": d_back,
    }
    if status_c != "ok" or not math.isfinite(d_back):
        return row
    d_at = _d_curve(reference, soc_c)
    d_c = reference.dp_value_to_g(soc_c)
    # every fuel brought to SOC_C: F + D(SOC_C) - D(SOC_end)
    at_c = {k: f + d_c - d_at(x) for k, (st, f, x) in runs.items() if st == "ok"}
    best = min(at_c, key=at_c.get)
    oracle = ecms_oracle.solve(
        params, cycle, SOC_INITIAL, kind="policy", soc_final=soc_c, **dp_options
    ).summary
    o_at_c = oracle["fuel_g"] + d_c - d_at(min(max(oracle["soc_final"], 0.0), 1.0))
    pct = lambda g: 100.0 * g / d_back  # noqa: E731
    row.update(
        {
            "dp_to_soc_c_g": d_c,
            "hindsight_s0": best[0],
            "hindsight_beta": best[1],
            "hindsight_g": at_c[best],
            "oracle_status": str(oracle["status"]),
            "oracle_g": o_at_c,
            "gap_pct": pct(fuel_c - d_c),
            "causality_pct": pct(fuel_c - at_c[best]),
            "law_form_pct": pct(at_c[best] - o_at_c),
            "candidates_pct": pct(o_at_c - d_c),
            "oracle_bounds": bool(o_at_c <= fuel_c),
            "variants_ok": len(at_c),
        }
    )
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--designs", default="paper", choices=("paper", "optimum", "subset", "neighbourhood")
    )
    parser.add_argument("--cycles", nargs="+", default=["UDDS", "HWFET"])
    parser.add_argument("--soc-grid", type=int)
    parser.add_argument("--soc-spacing", choices=("uniform", "speed"))
    parser.add_argument("--out", default=str(ROOT / "results" / "causal_gap_decomposition"))
    parser.add_argument("--cache", default=str(ROOT / "results" / "causal_benchmark" / "cache"))
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "decomposition.csv"
    dp_options = {} if args.soc_grid is None else {"soc_grid": args.soc_grid}
    if args.soc_spacing:
        dp_options["soc_spacing"] = args.soc_spacing
    done = set()
    if path.is_file():
        old = pd.read_csv(path)
        done = set(zip(old["design"].astype(str), old["cycle"].astype(str)))
    print(
        f"load average {os.getloadavg()[0]:.2f} at the start; DP {dp_options or 'defaults'}",
        flush=True,
    )
    for name, params in designs(args.designs):
        for _, cycle in cycle_set(args.cycles):
            if (name, cycle.name) in done:
                continue
            start = time.perf_counter()
            row = decompose(name, params, cycle, dp_options, Path(args.cache))
            row.update(
                dp_soc_grid=args.soc_grid or 2401,
                dp_soc_spacing=dp_options.get("soc_spacing", "uniform"),
                wall_s=time.perf_counter() - start,
                load_average_1min=os.getloadavg()[0],
            )
            pd.DataFrame([row]).to_csv(path, mode="a", header=not path.exists(), index=False)
            print(
                {k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()},
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
