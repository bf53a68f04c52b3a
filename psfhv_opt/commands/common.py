"""What the subcommands share: the common arguments, the design and cycle they name, the
progress switch and the JSON output."""

from __future__ import annotations

import argparse
import json

import numpy as np

from psfhv_opt.design_file import load_design
from psfhv_opt.params import PSFHV, default_params

__all__ = ["add_parser", "add_common", "add_cycle_args", "add_soc_init", "add_dp_grids",
           "params_from_args", "load_cycle_arg", "soc_from_args", "strategy_options",
           "progress_enabled", "print_json"]


def add_parser(sub, name: str, summary: str, description: str, examples: list[str]):
    """A subcommand with a one-line ``help``, a description and examples in ``--help``."""
    epilog = "examples:\n" + "\n".join(f"  {line}" for line in examples)
    return sub.add_parser(name, help=summary, description=description, epilog=epilog,
                          formatter_class=argparse.RawDescriptionHelpFormatter)


def add_common(parser: argparse.ArgumentParser, json_flag: bool = True,
               design: bool = True) -> None:
    """``--design FILE`` (optional), ``--json`` (optional) and ``--quiet``."""
    if design:
        parser.add_argument("--design", metavar="FILE",
                            help="TOML design file (default: the paper's Table 2 design)")
    if json_flag:
        parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def add_cycle_args(parser: argparse.ArgumentParser) -> None:
    """``--cycle NAME|FILE`` and ``--resample S``."""
    parser.add_argument("--cycle", default="UDDS",
                        help="a built-in cycle (UDDS, HWFET, WLTC3b, US06, NEDC; any case; "
                             "see `psfhv-opt cycles`) or a CSV file (default UDDS)")
    parser.add_argument("--resample", type=float, metavar="S",
                        help="resample the cycle to a uniform S-second step (linear "
                             "interpolation; default: as given), e.g. 1 for a 10 Hz log")


def add_soc_init(parser: argparse.ArgumentParser) -> None:
    """``--soc-init X``, the initial flywheel SOC [-]."""
    parser.add_argument("--soc-init", type=float, default=0.6, metavar="X",
                        help="initial flywheel SOC in [0, 1] (default 0.6)")


def add_dp_grids(parser: argparse.ArgumentParser) -> None:
    """``--soc-grid N`` and ``--ratio-grid N``, DP's grid sizes."""
    parser.add_argument("--soc-grid", type=int, metavar="N", help="DP: number of SOC grid points")
    parser.add_argument("--ratio-grid", type=int, metavar="N", help="DP: number of CVT ratio candidates")


def params_from_args(args) -> PSFHV:
    """The design of ``--design``, or the paper's default."""
    return load_design(args.design) if getattr(args, "design", None) else default_params()


def load_cycle_arg(args):
    """The cycle of ``--cycle`` (resampled by ``--resample``), checked against the size
    limit."""
    from psfhv_opt.cycles import check_cycle_size, load_cycle

    cycle = load_cycle(args.cycle)
    if args.resample is not None:
        cycle = cycle.resampled(args.resample)
    check_cycle_size(cycle)
    return cycle


def soc_from_args(args) -> float:
    """``--soc-init`` [-], checked to lie in [0, 1]."""
    from psfhv_opt.checks import check_soc

    return check_soc(args.soc_init, "--soc-init")


def strategy_options(args) -> dict:
    """DP's grid options given on the command line (``soc_grid``, ``ratio_grid``)."""
    options = {}
    if getattr(args, "soc_grid", None) is not None:
        options["soc_grid"] = args.soc_grid
    if getattr(args, "ratio_grid", None) is not None:
        options["ratio_grid"] = args.ratio_grid
    return options


def progress_enabled(args) -> bool:
    """Progress bars unless --quiet (or --no-progress) or --json."""
    return not (getattr(args, "quiet", False) or getattr(args, "json", False))


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.bool_):
        return bool(value)
    raise TypeError(f"cannot serialise {type(value).__name__}")


def print_json(payload) -> None:
    """Print ``payload`` as indented JSON (NaN and infinities as null)."""
    from psfhv_opt.result import json_safe  # pandas: not needed to build the parser

    print(json.dumps(json_safe(payload), indent=2, allow_nan=False, default=_json_default))
