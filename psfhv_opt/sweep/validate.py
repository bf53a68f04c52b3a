"""Up-front validation of a study: every cycle loaded and size-checked, every strategy
resolved and its options probed, before any unit runs."""

from __future__ import annotations

import importlib

from psfhv_opt.sweep.config import PERFORMANCE, Study
from psfhv_opt.sweep.units import design_rows

__all__ = ["check_study", "resolve_function"]


def resolve_function(strategy: str):
    """The function a ``module:function`` strategy names (a plug-in with the signature of
    :func:`psfhv_opt.strategies.run_strategy` without its name); ValueError if it
    cannot be imported or is not callable."""
    module_name, _, func_name = strategy.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"strategy {strategy!r}: cannot import {module_name!r} ({exc})") from None
    solve = getattr(module, func_name, None)
    if not callable(solve):
        raise ValueError(
            f"strategy {strategy!r}: module {module_name!r} has no function {func_name!r}"
        )
    return solve


def check_study(study: Study) -> dict:
    """Validate everything a study will use before any unit runs; returns the loaded
    cycles (CycleSpec -> DriveCycle).

    Every cycle is loaded (and checked against the size limit); every strategy is
    resolved, and its options are checked by name and by a probe run on each cycle's
    first two steps with the first design that passes the screen (see
    :func:`psfhv_opt.checks.check_strategy_options`). ValueError names the problem.
    """
    from psfhv_opt.checks import check_strategy_options
    from psfhv_opt.cycles import check_cycle_size

    cycles = {}
    for index, spec in enumerate(study.cycles):
        try:
            cycle = spec.load()
            check_cycle_size(cycle)
        except ValueError as exc:
            raise ValueError(f"study.cycles[{index}] = {spec.label!r}: {exc}") from None
        cycles[spec] = cycle
    probe_params = next(
        (params for _, _, params, status, *_ in design_rows(study) if status == "ok"), None
    )
    for name in study.strategies:
        settings = dict(study.settings.get(name, {}))
        where = f"[strategy.{name}]" if settings else f"strategy {name!r}"
        if name == PERFORMANCE:
            from psfhv_opt.performance import performance_metrics

            _check_performance(
                where, performance_metrics, probe_params, study.soc_initial, settings
            )
            continue
        solve = resolve_function(name) if ":" in name else None
        if probe_params is None:
            continue
        for spec, cycle in cycles.items():
            try:
                check_strategy_options(
                    name, probe_params, cycle, study.soc_initial, settings, solve=solve
                )
            except ValueError as exc:
                raise ValueError(f"{where} on cycle {spec.label!r}: {exc}") from None
    return cycles


def _check_performance(where: str, metrics, params, soc_initial: float, settings: dict) -> None:
    import inspect

    allowed = [
        n for n, p in inspect.signature(metrics).parameters.items() if p.kind is p.KEYWORD_ONLY
    ]
    unknown = sorted(set(settings) - set(allowed))
    if unknown:
        raise ValueError(f"{where}: unknown option(s) {unknown}; allowed: {', '.join(allowed)}")
    if params is not None:
        try:
            metrics(params, soc_initial, **settings)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{where}: {str(exc).splitlines()[0]}") from None
