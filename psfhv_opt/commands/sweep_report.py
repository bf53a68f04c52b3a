"""``psfhv-opt sweep-report``: the ECMS-vs-DP gap, top designs and Pareto front of a sweep."""

from __future__ import annotations

from psfhv_opt.commands.common import add_parser

__all__ = ["add", "run"]


def add(sub) -> None:
    parser = add_parser(
        sub,
        "sweep-report",
        "ECMS-vs-DP gap, top designs and Pareto front of a sweep",
        "Write the report of a sweep directory to DIR/report/: status counts, the "
        "ECMS-vs-DP gap per design, fuel against each swept parameter, the top designs and "
        "the fuel-vs-acceleration Pareto front (CSV + PNG). It reads the stored rows only "
        "(each row carries its design), so it takes no --design.",
        [
            "psfhv-opt sweep-report results/sweep_quick",
            "psfhv-opt sweep-report results/big --top 50",
        ],
        not_ok="",
    )
    parser.add_argument("dir", metavar="DIR", help="a directory written by psfhv-opt sweep")
    parser.add_argument(
        "--quiet",
        action="store_true",
        help="accepted for symmetry: the report draws no progress bar",
    )
    parser.add_argument(
        "--top",
        type=int,
        default=20,
        metavar="N",
        help="how many designs top_designs.csv lists (default 20)",
    )


def run(args) -> int:
    from psfhv_opt.sweep import sweep_report

    if args.top < 1:
        raise ValueError(f"--top {args.top}: must be >= 1")
    written = sweep_report(args.dir, top_n=args.top)
    for path in written:
        print(f"wrote {path}")
    for line in _bias_lines(written):
        print(line)
    return 0


def _bias_lines(written) -> list[str]:
    """One line per (cycle, DP grid) of the gap tables: the grid's measured bias, so that
    the gaps are read against the error of the ruler."""
    import pandas as pd

    seen = {}
    for path in written:
        if path.name.startswith("gap") and path.suffix == ".csv" and path.stat().st_size:
            gap = pd.read_csv(path)
            if "dp_grid_bias_pct" not in gap:
                continue
            for row in gap.drop_duplicates(["cycle", "dp_grid"]).itertuples():
                seen[(row.cycle, row.dp_grid)] = row.dp_grid_bias_pct
    lines = []
    for (cycle, grid), bias in sorted(seen.items(), key=lambda item: str(item[0])):
        told = "not measured" if pd.isna(bias) else f"{bias:+.2f} %"
        lines.append(
            f"DP grid bias on {cycle} ({grid} nodes, measured at the default design "
            f"against 4801 nodes): {told}; compare it with the gap columns"
        )
    return lines
