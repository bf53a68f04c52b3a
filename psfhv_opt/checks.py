"""Up-front checks of user input, so that a mistake is one clear error before any work runs.

* :func:`check_soc`: a state of charge, finite and in [0, 1].
* :func:`check_strategy_options`: a strategy's keyword options, by name against its
  ``solve()`` signature and by value through a probe run on the cycle's first two steps
  (each strategy validates its options before it computes anything, so the probe costs
  milliseconds and raises exactly what the real run would raise).
* :func:`output_dir`, :func:`output_file`: an output path that can really be written,
  checked by creating it (or a temporary file beside it), which also works for root.
"""

from __future__ import annotations

import inspect
import math
import os
import tempfile
from numbers import Real
from pathlib import Path

__all__ = [
    "check_soc",
    "check_strategy_options",
    "strategy_solve_function",
    "output_dir",
    "output_file",
    "output_files",
]


def check_soc(value, name: str = "soc_initial") -> float:
    """``value`` as a float if it is a finite number in [0, 1]; ValueError otherwise."""
    if (
        isinstance(value, bool)
        or not isinstance(value, Real)
        or not math.isfinite(value)
        or not 0.0 <= value <= 1.0
    ):
        raise ValueError(f"{name} = {value!r}: allowed range is [0, 1]")
    return float(value)


def strategy_solve_function(name: str):
    """The ``solve(params, cycle, soc_initial, **options)`` of a built-in strategy."""
    from psfhv_opt.strategies import get_strategy

    return get_strategy(name).solve


def _check_option_names(label: str, solve, options: dict) -> None:
    """Unknown option names of a ``module:function`` strategy raise ValueError, unless it
    takes a ``**kwargs`` catch-all."""
    parameters = inspect.signature(solve).parameters
    if any(p.kind is p.VAR_KEYWORD for p in parameters.values()):
        return
    named = [
        n for n, p in parameters.items() if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
    ][3:]
    unknown = sorted(set(options) - set(named))
    if unknown:
        raise ValueError(f"{label}: unknown option(s) {unknown}; allowed: {', '.join(named)}")


def check_strategy_options(
    strategy: str, params, cycle, soc_initial: float, options: dict, solve=None
) -> None:
    """ValueError naming the strategy if ``options`` would make it raise on ``cycle``.

    ``solve`` is a ``module:function`` strategy's function (None: the built-in
    ``strategy``). The probe runs ``solve`` on the first two steps of ``cycle`` from
    ``soc_initial`` with ``options``; a run that merely fails on so short a piece (status
    not ``ok``) passes, a raised exception does not. A DP inside it checks the memory of
    a run over the whole ``cycle`` (:mod:`psfhv_opt.strategies.dp.memory`).
    """
    from psfhv_opt.cycles import DriveCycle
    from psfhv_opt.strategies.dp.memory import planned_steps

    from psfhv_opt.strategies import get_strategy

    label = f"strategy {strategy!r}"
    builtin = solve is None
    if builtin:  # the registry's check: the options dataclass of the strategy
        get_strategy(strategy).check_options(options)
    else:
        _check_option_names(label, solve, options)
    probe = DriveCycle(
        f"{cycle.name}[probe]", cycle.time_s[:3], cycle.speed_mps[:3], cycle.grade_percent[:3]
    )
    try:
        with planned_steps(cycle.n_steps):  # the DP inside checks the whole cycle's memory
            _probe(strategy, solve, builtin, params, probe, soc_initial, options)
    except (ValueError, TypeError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"{label}: {message}") from None


def _probe(strategy, solve, builtin, params, probe, soc_initial, options) -> None:
    if builtin:
        from psfhv_opt.strategies import run_strategy

        run_strategy(strategy, params, probe, soc_initial, **{"progress": False, **options})
    else:
        solve(params, probe, soc_initial, **{"progress": False, **options})


def _probe_writable(folder: Path, what: str) -> None:
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".psfhv-write-probe-"):
            pass
    except OSError as exc:
        raise ValueError(
            f"{what}: cannot write to {str(folder)!r} ({exc.strerror or type(exc).__name__})"
        ) from None


def output_dir(path, flag: str, create: bool = True) -> Path:
    """Create the output directory ``path`` (given as ``flag``) and check it is writable;
    with ``create=False`` nothing is created: the directory, or the nearest existing one
    above it, must be writable."""
    if not str(path).strip():
        raise ValueError(f"{flag}: the path is empty")
    path = Path(path)
    what = f"{flag} {str(path)!r}"
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} exists and is not a directory")
    if not create:
        above = path
        while not above.exists() and above != above.parent:
            above = above.parent
        if not above.is_dir():
            raise ValueError(f"{what}: {str(above)!r} above it is not a directory")
        _probe_writable(above, what)
        return path
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(
            f"{what}: cannot create the directory ({exc.strerror or type(exc).__name__})"
        ) from None
    _probe_writable(path, what)
    return path


def output_file(path, flag: str, suffixes: tuple[str, ...] | None = None) -> Path:
    """Check that the file ``path`` (given as ``flag``) has an allowed suffix and can be
    written; creates its parent directory. Returns the path."""
    if not str(path).strip():
        raise ValueError(f"{flag}: the path is empty")
    path = Path(path)
    what = f"{flag} {str(path)!r}"
    if suffixes and path.suffix.lower() not in suffixes:
        raise ValueError(f"{what}: the suffix must be {' or '.join(suffixes)}")
    if path.is_dir():
        raise ValueError(f"{what} is a directory, not a file")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{what} exists and is not writable")
    output_dir(path.parent if str(path.parent) else Path("."), flag)
    if path.exists():
        try:
            with open(path, "ab"):
                pass
        except OSError as exc:
            raise ValueError(
                f"{what}: cannot write ({exc.strerror or type(exc).__name__})"
            ) from None
    return path


def output_files(folder, names, flag: str) -> list[Path]:
    """Check that the files ``names`` can be written in the output directory ``folder``
    (given as ``flag``, already checked by :func:`output_dir`): none of them is a
    directory or a read-only file. Returns their paths."""
    paths = []
    for name in names:
        path = Path(folder) / name
        what = f"{flag}: {str(path)!r}"
        if path.is_dir():
            raise ValueError(f"{what} is a directory, not a file")
        if path.exists() and not os.access(path, os.W_OK):
            raise ValueError(f"{what} exists and is not writable")
        paths.append(path)
    return paths
