"""Where the ECMS-to-DP gap comes from: constant-s, adaptive, launch-reserve ECMS, the ECMS
oracle and DP on UDDS, HWFET, WLTC and NEDC, all at equal final SOC.

    python studies/ecms_gap_decomposition.py            # -> results/ecms_gap_decomposition/
    python studies/ecms_gap_decomposition.py --quick    # 300 s heads, coarse DP (tests)

Writes ``table.csv`` (one row per cycle and strategy: fuel, final SOC, fuel at equal
final SOC and its method, gap, mean SOC, spin, CVT and brake losses [MJ]), ``table.md``
(the gap table of docs/ecms.md), ``factor_udds.png`` (the s(t) DP implies beside tuned
constant s) and ``soc_udds.png`` (the SOC of DP, tuned ECMS, launch-reserve ECMS and the
oracle). UDDS and HWFET are the cycles launch-reserve ECMS was fitted on; WLTC and NEDC
are held out.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

import psfhv_opt
from psfhv_opt.soc_correction import EqualSocCorrection
from psfhv_opt.strategies import dp, run_strategy

ROOT = Path(__file__).resolve().parents[1]
CYCLES = ("UDDS", "HWFET", "WLTC3b", "NEDC")
STRATEGIES = ("ecms", "adaptive-ecms", "launch-reserve-ecms", "ecms-oracle", "dp")
FITTED_ON = ("UDDS", "HWFET")
SOC_INITIAL = 0.6


def run(
    quick: bool,
    progress: bool = False,
    cycles: tuple[str, ...] = CYCLES,
    soc_grid: int | None = None,
):
    """The table and, per cycle, the Results by strategy; ``soc_grid`` [-] replaces DP's
    default SOC nodes (101 ratio nodes) for DP, the oracle and every correction."""
    params = psfhv_opt.default_params()
    grid = {"soc_grid": 301, "ratio_grid": 51} if quick else {}
    if soc_grid is not None:
        grid = {"soc_grid": int(soc_grid), "ratio_grid": 101}
    soc_initial = 0.3 if quick else SOC_INITIAL
    rows, results = [], {}
    for name in cycles:
        cycle = psfhv_opt.load_cycle(name)
        if quick:
            cycle = cycle.head(300)
        problem = dp.build_problem(params, cycle, soc_initial, **grid)
        values = dp.backward(problem, progress=progress)
        correction = EqualSocCorrection(
            params, cycle, soc_initial, dp_values=values, dp_options=grid or None
        )
        for strategy in STRATEGIES:
            options = dict(grid) if strategy == "dp" else {}
            if strategy == "ecms-oracle":
                options = {"dp_values": values}
            result = run_strategy(strategy, params, cycle, soc_initial, **options)
            results[name, strategy] = result
            s = result.summary
            fixed = (
                {"fuel_equal_soc_g": s["fuel_g"], "soc_correction_method": "reference"}
                if strategy == "dp"
                else correction.correct(s["fuel_g"], s["soc_final"])
            )
            energy = s.get("energy_mj", {})
            rows.append(
                {
                    "cycle": name,
                    "held_out": name not in FITTED_ON,
                    "strategy": strategy,
                    "status": s["status"],
                    "fuel_g": s["fuel_g"],
                    "soc_final": s["soc_final"],
                    "fuel_equal_soc_g": fixed["fuel_equal_soc_g"],
                    "soc_correction_method": fixed["soc_correction_method"],
                    "soc_mean": float(result.timeseries["soc"].mean()),
                    "spin_loss_mj": energy.get("spin_loss", np.nan),
                    "cvt_loss_mj": energy.get("cvt_loss", np.nan),
                    "brake_heat_mj": energy.get("brake_heat", np.nan),
                    "engine_work_mj": energy.get("engine_work", np.nan),
                }
            )
        results[name, "values"] = values
    table = pd.DataFrame(rows)
    ref = table[table.strategy == "dp"].set_index("cycle")["fuel_g"]
    table["gap_to_dp_pct"] = 100.0 * (table["fuel_equal_soc_g"] / table["cycle"].map(ref) - 1.0)
    table.loc[table.status != "ok", "gap_to_dp_pct"] = np.nan
    return table, results


def markdown(table: pd.DataFrame) -> str:
    """Rows: strategies; columns: cycles; cells: gap at equal final SOC, or the status."""
    cycles = [c for c in CYCLES if c in set(table.cycle)]
    head = (
        "| strategy | "
        + " | ".join(f"{c}{' (held out)' if c not in FITTED_ON else ''}" for c in cycles)
        + " |"
    )
    lines = [head, "|---|" + "---|" * len(cycles)]
    for strategy in STRATEGIES:
        cells = []
        for cycle in cycles:
            r = table[(table.cycle == cycle) & (table.strategy == strategy)].iloc[0]
            if r.status != "ok":
                cells.append(r.status)
            else:
                cells.append(
                    f"{r.gap_to_dp_pct:+.1f} % (SOC → {r.soc_final:.2f}, mean {r.soc_mean:.2f})"
                )
        lines.append(f"| {strategy} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figures(table: pd.DataFrame, results: dict, out: Path, cycle: str = "UDDS") -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from psfhv_opt.strategies.ecms_oracle import costate_factor

    params = psfhv_opt.default_params()
    paths = []
    dp_run = results[cycle, "dp"].timeseries
    law = costate_factor(params, results[cycle, "values"])
    soc = dp_run["soc"].to_numpy(float)
    s_dp = np.array([law(k, soc[k], 0.0, 0.0) for k in range(soc.size)])
    tuned = results[cycle, "ecms"].diagnostics.get("equivalence_factor", np.nan)
    fig, ax = plt.subplots(figsize=(9, 3.4))
    ax.plot(dp_run["time_s"], s_dp, lw=0.8, label="s implied by DP (costate at DP's SOC)")
    ax.axhline(tuned, color="k", ls="--", lw=1.0, label=f"tuned constant s = {tuned:.3f}")
    ax.set(
        xlabel="time [s]",
        ylabel="equivalence factor s [-]",
        ylim=(0, 8),
        title=f"{cycle}: the factor DP implies against tuned ECMS's constant",
    )
    ax.legend(loc="upper right", fontsize=8)
    paths.append(out / f"factor_{cycle.lower()}.png")
    fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(9, 3.6))
    for strategy in ("dp", "ecms", "launch-reserve-ecms", "ecms-oracle"):
        ts = results[cycle, strategy].timeseries
        ax.plot(ts["time_s"], ts["soc"], lw=0.9, label=strategy)
    ax.set(
        xlabel="time [s]",
        ylabel="flywheel SOC [-]",
        ylim=(0, 1),
        title=f"{cycle}: SOC of DP, tuned ECMS, launch-reserve ECMS and the oracle",
    )
    ax.legend(loc="upper right", fontsize=8)
    paths.append(out / f"soc_{cycle.lower()}.png")
    fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="300 s heads, coarse DP")
    parser.add_argument("--out", default=str(ROOT / "results" / "ecms_gap_decomposition"))
    parser.add_argument("--progress", action="store_true")
    parser.add_argument(
        "--cycles",
        default=",".join(CYCLES),
        help="comma-separated subset of "
        + ", ".join(CYCLES)
        + " (one process per cycle runs them in parallel)",
    )
    parser.add_argument(
        "--soc-grid",
        type=int,
        default=None,
        help="DP's SOC nodes (default: DP's default; 301 is 8x cheaper)",
    )
    parser.add_argument(
        "--combine",
        nargs="+",
        metavar="DIR",
        help="only merge the table.csv of earlier --cycles runs into --out",
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.combine:
        table = pd.concat(
            [pd.read_csv(Path(d) / "table.csv") for d in args.combine], ignore_index=True
        )
        table.to_csv(out / "table.csv", index=False)
        block = markdown(table)
        (out / "table.md").write_text(block + "\n")
        print(block)
        return 0
    cycles = tuple(c.strip() for c in args.cycles.split(",") if c.strip())
    bad = sorted(set(cycles) - set(CYCLES))
    if bad or not cycles:
        parser.error(f"--cycles {args.cycles!r}: allowed values are {', '.join(CYCLES)}")
    if args.soc_grid is not None and args.soc_grid < 3:
        parser.error(f"--soc-grid {args.soc_grid}: allowed range is >= 3")
    table, results = run(args.quick, args.progress, cycles, args.soc_grid)
    table.to_csv(out / "table.csv", index=False)
    block = markdown(table)
    (out / "table.md").write_text(block + "\n")
    print(block)
    if "UDDS" in cycles:
        for path in figures(table, results, out):
            print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
