"""Launch-reserve ECMS's design law against DP, design by design (issue 24's measurements).

For each design and cycle, through the benchmark's loop (:mod:`psfhv_opt.benchmark`):
launch-reserve ECMS with the design's law (causal), its gap to DP at equal final SOC
(``dp-rerun``), where it stopped if it did and whether DP goes on there (a dead end), the
ECMS oracle (DP's policy on the same candidates) to the law's own final SOC and whether
it bounds the law, and tuned ECMS (its constant factor tuned on the cycle itself, so not
causal) beside it.

    python studies/causal_benchmark.py --designs subset --cycles UDDS HWFET --oracle
    python studies/causal_benchmark.py --designs neighbourhood --cycles UDDS HWFET --law-only
    python studies/causal_benchmark.py --designs paper --cycles WLTC3b NEDC real-world --oracle

``--designs``: ``paper``; ``optimum`` (the co-design optimum, docs/codesign.md); ``subset``
(every 12th screened design of studies/sweep_paper_neighbourhood.toml, the paper's first,
and the optimum); ``sample`` (``--sample N`` of its screened designs drawn at random with
``--seed``, the paper's design and the optimum); ``extended`` (the sample, then the other
screened designs in an order drawn with ``--seed``: a resumable run that stops anywhere has
measured the sample and a random draw of the rest); ``neighbourhood`` (all of its 199 screened
designs and the optimum).
``--law NAME=VALUE ...`` runs the design's law (:func:`~psfhv_opt.strategies.
launch_reserve_ecms.law_for`) with those fields changed (e.g. ``s0=3.1 neutral_factor=0.8``
or ``bend_gain=1``), a variant; ``--cache DIR`` shares DP's runs between variants (they do
not depend on the law, :func:`psfhv_opt.benchmark.reference.model_fingerprint`).
``--law-only`` runs the law alone and DP only where the law stops (the dead-end check, a
fraction of the cost). DP runs on its default grid unless ``--soc-grid`` says otherwise;
its runs are cached in ``OUT/cache``. ``rows.csv`` is appended as each (design, cycle)
finishes, and a run that is started again skips what is there.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from pathlib import Path

import pandas as pd

import psfhv_opt
from psfhv_opt.benchmark import controllers
from psfhv_opt.benchmark.runner import DP_OK, benchmark
from psfhv_opt.benchmark.suite import cycle_set, load_designs
from psfhv_opt.strategies import dp, run_strategy
from psfhv_opt.strategies import launch_reserve_ecms as lr
from psfhv_opt.strategies.controlled import run_controller

ROOT = Path(__file__).resolve().parents[1]
NEIGHBOURHOOD = ROOT / "studies" / "sweep_paper_neighbourhood.toml"
SOC_INITIAL = 0.6
EVERY = 12


def codesign_optimum():
    """The co-design optimum of docs/codesign.md: k1, k2, k3, k_FD, k_fw, I_fw."""
    import dataclasses

    base = psfhv_opt.default_params()
    out = base.with_design(k1=0.31, k2=0.6464, k3=0.3232, k_fd=2.55, k_fw=6.9)
    return dataclasses.replace(
        out, flywheel=dataclasses.replace(out.flywheel, inertia_kg_m2=0.0559)
    )


def designs(which: str, sample: int = 8, seed: int = 24) -> list[tuple[str, object]]:
    """The (name, params) of ``which`` (module docstring)."""
    if which == "paper":
        return [("paper", psfhv_opt.default_params())]
    if which == "optimum":
        return [("codesign-optimum", codesign_optimum())]
    screened = load_designs(NEIGHBOURHOOD)
    if which == "subset":
        screened = [d for i, d in enumerate(screened) if i % EVERY == 0]
    if which in ("sample", "extended"):
        import numpy as np

        drawn = np.random.default_rng(seed).choice(len(screened) - 1, sample, replace=False)
        chosen = [screened[0]] + [screened[1 + int(i)] for i in sorted(drawn)]
        chosen.append(("codesign-optimum", codesign_optimum()))
        if which == "sample":
            return chosen
        rest = [d for i, d in enumerate(screened[1:]) if i not in set(drawn.tolist())]
        order = np.random.default_rng(seed).permutation(len(rest))
        return chosen + [rest[int(i)] for i in order]
    return screened + [("codesign-optimum", codesign_optimum())]


def _tuned(params, cycle, dp_fuel_g: float) -> dict:
    s = run_strategy("ecms", params, cycle, SOC_INITIAL).summary
    ok = str(s["status"]) == "ok"
    gap = 100.0 * (s["fuel_g"] / dp_fuel_g - 1.0) if ok and math.isfinite(dp_fuel_g) else math.nan
    return {
        "tuned_status": str(s["status"]),
        "tuned_fuel_g": s["fuel_g"],
        "tuned_soc_final": s["soc_final"],
        "tuned_gap_to_dp_pct": gap,
    }


def law_overrides(pairs: list[str] | None) -> dict:
    """``NAME=VALUE`` pairs as :class:`ReserveLaw` fields (floats; ``true``/``false``)."""
    fields = {f.name for f in dataclasses.fields(lr.ReserveLaw)}
    out = {}
    for pair in pairs or []:
        name, _, value = pair.partition("=")
        if name not in fields or not value:
            raise SystemExit(f"--law {pair!r}: NAME=VALUE with NAME one of {sorted(fields)}")
        out[name] = value.lower() == "true" if value.lower() in ("true", "false") else float(value)
    return out


def law_factory(overrides: dict):
    """The controller factory of the design's law with ``overrides``."""

    def factory(params):
        return controllers.launch_reserve(
            params, dataclasses.replace(lr.law_for(params), **overrides)
        )

    return factory


def _law_only(name, params, kind, cycle, dp_options, factory=controllers.launch_reserve) -> dict:
    """The law's run; DP only where it stops (is it a dead end?)."""
    s = run_controller(
        factory(params), params, cycle, SOC_INITIAL, name="launch-reserve-ecms"
    ).summary
    row = {
        "controller": "launch-reserve-ecms",
        "design": name,
        "cycle": cycle.name,
        "cycle_kind": kind,
        "status": str(s["status"]),
        "message": s["message"],
        "fuel_g": s["fuel_g"],
        "soc_final": s["soc_final"],
        **{k: s["diagnostics"].get(k) for k in ("soc_min", "soc_mean", "held_steps")},
        "wall_s": s["wall_s"],
        "verdict": "ok",
        "dp_status": None,
    }
    if row["status"] != "ok":
        d = dp.solve(params, cycle, SOC_INITIAL, workers=1, **dp_options).summary
        row["dp_status"] = str(d["status"])
        row["verdict"] = "dead_end" if row["dp_status"] in DP_OK else "infeasible_for_dp_too"
    return row


def with_tuned(table: pd.DataFrame, tuned_path: Path) -> pd.DataFrame:
    """The rows with tuned ECMS's columns from ``tuned.csv`` (:func:`tuned_only`) where the
    rows lack them: its gap against the row's DP (tuned ECMS ends within 0.001 of its
    initial SOC, or its status says it failed to)."""
    if "tuned_status" in table or not tuned_path.is_file():
        return table
    tuned = pd.read_csv(tuned_path).drop(columns=["load_average_1min"], errors="ignore")
    out = table.merge(tuned, on=["design", "cycle"], how="left")
    ok = out.tuned_status == "ok"
    out["tuned_gap_to_dp_pct"] = (100.0 * (out.tuned_fuel_g / out.dp_fuel_g - 1.0)).where(ok)
    return out


def summarise(table: pd.DataFrame) -> str:
    lines = []
    for cycle, part in table.groupby("cycle", sort=False):
        gaps = part["gap_to_dp_pct"].dropna() if "gap_to_dp_pct" in part else pd.Series([])
        dead = int((part.verdict == "dead_end").sum())
        line = (
            f"{cycle}: {len(part)} designs, dead ends {dead}, "
            f"not ok {int((part.verdict != 'ok').sum())}"
        )
        if len(gaps):
            line += (
                f"; gap at equal final SOC median {gaps.median():+.2f} %, max "
                f"{gaps.max():+.2f} % (min {gaps.min():+.2f} %)"
            )
        if "tuned_gap_to_dp_pct" in part:
            both = part.dropna(subset=["gap_to_dp_pct"])
            worse = int((both.gap_to_dp_pct > both.tuned_gap_to_dp_pct).sum())
            line += (
                f"; worse than tuned ECMS on {worse} (tuned not ok on "
                f"{int((part.tuned_status != 'ok').sum())})"
            )
        if "oracle_bounds" in part:
            checked = part["oracle_bounds"].dropna()
            line += f"; oracle bounds the law on {int(checked.astype(bool).sum())}/{len(checked)}"
        lines.append(line)
    return "\n".join(lines)


def tuned_only(args, out: Path) -> int:
    """Tuned ECMS (its constant factor tuned on the cycle itself) on every design and
    cycle: ``tuned.csv`` (fuel, final SOC, status; its gap is taken against the DP rows
    of the same design and cycle when the tables are joined)."""
    path = out / "tuned.csv"
    done = set()
    if path.is_file():
        old = pd.read_csv(path)
        done = set(zip(old["design"].astype(str), old["cycle"].astype(str)))
    for name, params in designs(args.designs, args.sample, args.seed):
        for _, cycle in cycle_set(args.cycles):
            if (name, cycle.name) in done:
                continue
            row = {
                "design": name,
                "cycle": cycle.name,
                **_tuned(params, cycle, math.nan),
                "load_average_1min": os.getloadavg()[0],
            }
            row.pop("tuned_gap_to_dp_pct")
            pd.DataFrame([row]).to_csv(path, mode="a", header=not path.exists(), index=False)
            print(row, flush=True)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--designs",
        default="subset",
        choices=("paper", "optimum", "subset", "sample", "extended", "neighbourhood"),
    )
    parser.add_argument("--sample", type=int, default=8, help="designs drawn by --designs sample")
    parser.add_argument("--seed", type=int, default=24, help="the draw's seed")
    parser.add_argument("--cycles", nargs="+", default=["UDDS", "HWFET"])
    parser.add_argument("--only", nargs="+", help="only the designs of these names")
    parser.add_argument("--soc-grid", type=int)
    parser.add_argument(
        "--soc-spacing", choices=("uniform", "speed"), help="DP's SOC node spacing (default: DP's)"
    )
    parser.add_argument("--oracle", action="store_true")
    parser.add_argument("--no-tuned", action="store_true", help="skip tuned ECMS")
    parser.add_argument("--law-only", action="store_true")
    parser.add_argument("--law", nargs="+", metavar="NAME=VALUE", help="a variant of the law")
    parser.add_argument("--cache", help="DP's run cache (default OUT/cache)")
    parser.add_argument("--out", default=str(ROOT / "results" / "causal_benchmark"))
    parser.add_argument("--summary-only", action="store_true")
    parser.add_argument(
        "--tuned-only",
        action="store_true",
        help="tuned ECMS alone on every design and cycle -> tuned.csv",
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "rows.csv"
    if args.summary_only:
        print(summarise(with_tuned(pd.read_csv(path), out / "tuned.csv")))
        return 0
    if args.tuned_only:
        return tuned_only(args, out)
    dp_options = {} if args.soc_grid is None else {"soc_grid": args.soc_grid}
    if args.soc_spacing:
        dp_options["soc_spacing"] = args.soc_spacing
    done = set()
    if path.is_file():
        old = pd.read_csv(path)
        done = set(zip(old["design"].astype(str), old["cycle"].astype(str)))
    cycles = cycle_set(args.cycles)
    overrides = law_overrides(args.law)
    factory = law_factory(overrides)
    cache = Path(args.cache) if args.cache else out / "cache"
    print(
        f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the start; "
        f"DP {dp_options or 'defaults'}; law {overrides or 'the design law'}",
        flush=True,
    )
    start = time.perf_counter()
    for name, params in designs(args.designs, args.sample, args.seed):
        if args.only and name not in args.only:
            continue
        for kind, cycle in cycles:
            if (name, cycle.name) in done:
                continue
            if args.law_only:
                row = _law_only(name, params, kind, cycle, dp_options, factory)
            else:
                row = benchmark(
                    {"launch-reserve-ecms": factory},
                    [(name, params)],
                    [(kind, cycle)],
                    soc_initial=SOC_INITIAL,
                    dp_options=dp_options,
                    cache_dir=cache,
                    oracle=args.oracle,
                )[0]
                if not args.no_tuned:
                    row.update(_tuned(params, cycle, row["dp_fuel_g"]))
            row.update(
                {f: getattr(params.design, f) for f in ("k1", "k2", "k3", "k_fd", "k_fw")},
                inertia_fw_kg_m2=params.flywheel.inertia_kg_m2,
                dp_soc_grid=args.soc_grid or dp.DEFAULT_SOC_GRID,
                dp_soc_spacing=dp_options.get("soc_spacing", dp.DEFAULT_SOC_SPACING),
                load_average_1min=os.getloadavg()[0],
                **{f"law_{k}": v for k, v in overrides.items()},
            )
            pd.DataFrame([row]).to_csv(path, mode="a", header=not path.exists(), index=False)
            print(
                f"{name} {cycle.name}: {row.get('verdict')} gap "
                f"{row.get('gap_to_dp_pct')} tuned {row.get('tuned_gap_to_dp_pct')} "
                f"oracle {row.get('oracle_bounds')}",
                flush=True,
            )
    print(summarise(with_tuned(pd.read_csv(path), out / "tuned.csv")))
    print(f"{time.perf_counter() - start:.0f} s, load average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
