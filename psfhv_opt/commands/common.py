"""What the subcommands share: the common arguments, the design and cycle they name, the
progress switch and the JSON output."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import warnings

import numpy as np

from psfhv_opt.design_file import load_design
from psfhv_opt.params import PSFHV, default_params

__all__ = [
    "EXIT_CODES",
    "add_parser",
    "held_warnings",
    "inputs_checked",
    "not_ok_exit",
    "add_common",
    "add_cycle_args",
    "add_soc_init",
    "add_dp_grids",
    "params_from_args",
    "load_cycle_arg",
    "soc_from_args",
    "strategy_options",
    "progress_enabled",
    "print_json",
]


#: The exit codes of every command (README, "Errors and exit codes"), in every ``--help``.
EXIT_CODES = (
    "exit codes: 0 every result ok; 1 it ran, but a result is not ok; 2 bad input "
    "(one line on stderr, before any long work); 130 interrupted"
)


def add_parser(
    sub, name: str, summary: str, description: str, examples: list[str], not_ok: str = ""
):
    """A subcommand with a one-line ``help``, a description, examples and the exit codes
    in ``--help``; ``not_ok`` says what exit code 1 means for it (empty: it has no
    result that can be not ok, so it exits 0 or 2)."""
    epilog = "examples:\n" + "\n".join(f"  {line}" for line in examples) + "\n\n"
    epilog += EXIT_CODES + (
        f"\n  exit 1: {not_ok}"
        if not_ok
        else "\n  exit 1 does not occur: this command has no result that can be not ok"
    )
    return sub.add_parser(
        name,
        help=summary,
        description=description,
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


class _HeldWarnings:
    """Warnings of one command: held while its input is checked, one line each after."""

    def __init__(self, command: str) -> None:
        self.command, self.lines, self.immediate = command, [], False

    def show(self, message, category, filename, lineno, file=None, line=None) -> None:
        text = str(message).splitlines()[0] if str(message) else category.__name__
        text = f"{self.command}: warning: {text}"
        if self.immediate:
            print(text, file=sys.stderr)
        elif text not in self.lines:
            self.lines.append(text)

    def flush(self) -> None:
        for text in self.lines:
            print(text, file=sys.stderr)
        self.lines, self.immediate = [], True

    def drop(self) -> None:
        self.lines = []


_HELD: list[_HeldWarnings] = []


@contextlib.contextmanager
def held_warnings(command: str):
    """Within this context (the CLI's run of ``command``) warnings are one line each,
    held until :func:`inputs_checked` (or the end) and dropped when the input is refused."""
    held = _HeldWarnings(command)
    previous = warnings.showwarning
    warnings.showwarning = held.show
    _HELD.append(held)
    try:
        yield held
    finally:
        _HELD.remove(held)
        warnings.showwarning = previous


def not_ok_exit(command: str, problems: list[str]) -> int:
    """Exit code 1 with one line on stderr naming what is not ok, or 0 when ``problems``
    is empty (the exit-code contract, README "Errors and exit codes")."""
    if not problems:
        return 0
    shown = "; ".join(problems[:3]) + (
        f"; and {len(problems) - 3} more" if len(problems) > 3 else ""
    )
    print(f"psfhv-opt {command}: not ok: {shown}", file=sys.stderr)
    return 1


def inputs_checked() -> None:
    """A command calls this when its input has passed every check and the work starts: the
    warnings held so far are printed, and later ones as they come."""
    if _HELD:
        _HELD[-1].flush()


def add_common(
    parser: argparse.ArgumentParser, json_flag: bool = True, design: bool = True
) -> None:
    """``--design FILE`` (optional), ``--json`` (optional) and ``--quiet``."""
    if design:
        parser.add_argument(
            "--design",
            metavar="FILE",
            help="TOML design file (default: the paper's Table 2 design)",
        )
    if json_flag:
        parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def add_cycle_args(parser: argparse.ArgumentParser) -> None:
    """``--cycle NAME|FILE`` and ``--resample S``."""
    parser.add_argument(
        "--cycle",
        default="UDDS",
        help="a built-in cycle (UDDS, HWFET, WLTC3b, US06, NEDC; any case; "
        "see `psfhv-opt cycles`) or a CSV file (default UDDS)",
    )
    parser.add_argument(
        "--resample",
        type=float,
        metavar="S",
        help="resample the cycle to a uniform S-second step (linear "
        "interpolation; default: as given), e.g. 1 for a 10 Hz log",
    )


def add_soc_init(parser: argparse.ArgumentParser) -> None:
    """``--soc-init X``, the initial flywheel SOC [-]."""
    parser.add_argument(
        "--soc-init",
        type=float,
        default=0.6,
        metavar="X",
        help="initial flywheel SOC in [0, 1] (default 0.6)",
    )


def add_dp_grids(parser: argparse.ArgumentParser) -> None:
    """``--soc-grid N`` and ``--ratio-grid N``, DP's grid sizes."""
    parser.add_argument("--soc-grid", type=int, metavar="N", help="DP: number of SOC grid points")
    parser.add_argument(
        "--ratio-grid", type=int, metavar="N", help="DP: number of CVT ratio candidates"
    )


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
