"""``psfhv-opt sweep-report``: the ECMS-vs-DP gap, top designs and Pareto front of a sweep."""

from __future__ import annotations

from psfhv_opt.commands.common import add_parser

__all__ = ["add", "run"]


def add(sub) -> None:
    parser = add_parser(
        sub, "sweep-report", "ECMS-vs-DP gap, top designs and Pareto front of a sweep",
        "Write the report of a sweep directory to DIR/report/: status counts, the "
        "ECMS-vs-DP gap per design, fuel against each swept parameter, the top designs and "
        "the fuel-vs-acceleration Pareto front (CSV + PNG). It reads the stored rows only "
        "(each row carries its design), so it takes no --design.",
        ["psfhv-opt sweep-report results/sweep_quick",
         "psfhv-opt sweep-report results/big --top 50"],
        not_ok="")
    parser.add_argument("dir", metavar="DIR", help="a directory written by psfhv-opt sweep")
    parser.add_argument("--quiet", action="store_true", help="accepted for symmetry: the "
                        "report draws no progress bar")
    parser.add_argument("--top", type=int, default=20, metavar="N",
                        help="how many designs top_designs.csv lists (default 20)")


def run(args) -> int:
    from psfhv_opt.sweep import sweep_report

    if args.top < 1:
        raise ValueError(f"--top {args.top}: must be >= 1")
    for path in sweep_report(args.dir, top_n=args.top):
        print(f"wrote {path}")
    return 0
