"""The Strategy protocol and the registry of the built-in strategies.

A strategy is a function

    solve(params: PSFHV, cycle: DriveCycle, soc_initial: float, *, <options>) -> Result

whose options are keyword-only parameters with defaults; it neither reads files nor
writes results, and its Result comes from the replay through the shared model
(:func:`psfhv_opt.simulation.replay`). The registry names each one with a
:class:`StrategySpec`: where its ``solve`` lives (imported on first use, so that listing
the strategies loads neither CasADi nor JAX), what it can do (:class:`Capabilities`), and
its options dataclass, made from the keyword options of ``solve`` so that the signature
stays the one place they are written. ``compare``, ``sweep-report``, the NLP's schedule
sources and the CLI's checks read their lists from here.

A new strategy is one module with its ``solve`` and one entry in :data:`STRATEGIES`.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from psfhv_opt.cycles import DriveCycle, check_cycle_size
from psfhv_opt.kinematics import check_design
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result

__all__ = [
    "Capabilities",
    "StrategySpec",
    "STRATEGIES",
    "REFERENCE",
    "run_strategy",
    "get_strategy",
    "strategy_names",
]


@dataclass(frozen=True)
class Capabilities:
    """What a strategy can do; the lists of ``compare``, the sweep report and the NLP's
    schedule sources are read from these flags."""

    #: its decisions use the past and present of the cycle only (a car could run it)
    causal: bool
    #: it runs DP's backward pass itself, on DP's grid options of the same names
    needs_dp: bool
    #: it can report the fuel at equal final SOC itself (its ``soc_correction`` option,
    #: :mod:`psfhv_opt.soc_correction`); the others are corrected by ``compare``
    corrects_soc: bool
    #: its decisions can be the NLP's on/off schedule by name (``nlp`` ``schedule=``): it
    #: ends near its initial SOC, the NLP's terminal SOC, without a DP run of its own
    provides_schedule: bool


_SOLVES: dict[str, Callable] = {}
_OPTIONS: dict[str, type] = {}


@dataclass(frozen=True)
class StrategySpec:
    """One registered strategy: its CLI name, its ``module:function``, its capabilities."""

    name: str
    target: str
    capabilities: Capabilities
    description: str

    @property
    def solve(self) -> Callable[..., Result]:
        """The strategy's ``solve`` (its module imported on first use)."""
        if self.name not in _SOLVES:
            module, _, function = self.target.partition(":")
            _SOLVES[self.name] = getattr(importlib.import_module(module), function)
        return _SOLVES[self.name]

    @property
    def options(self) -> type:
        """The options dataclass: one field per keyword option of :attr:`solve`, with its
        default (frozen; an unknown name is a ValueError, see :meth:`make_options`)."""
        if self.name not in _OPTIONS:
            _OPTIONS[self.name] = _options_dataclass(self.name, self.solve)
        return _OPTIONS[self.name]

    @property
    def option_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self.options))

    def check_options(self, options: Mapping) -> None:
        """ValueError naming the strategy if ``options`` holds a name it does not take."""
        unknown = sorted(set(options) - set(self.option_names))
        if unknown:
            raise ValueError(
                f"strategy {self.name!r}: unknown option(s) {unknown}; allowed: "
                + ", ".join(self.option_names)
            )

    def make_options(self, **options):
        """The options dataclass filled with ``options`` (the rest at their defaults)."""
        self.check_options(options)
        return self.options(**options)

    def __call__(self, params: PSFHV, cycle: DriveCycle, soc_initial: float, **options) -> Result:
        """Run the strategy; an options dataclass may be passed as ``options=``."""
        if "options" in options and dataclasses.is_dataclass(options["options"]):
            given = options.pop("options")
            options = {
                **{f.name: getattr(given, f.name) for f in dataclasses.fields(given)},
                **options,
            }
        self.check_options(options)
        return self.solve(params, cycle, soc_initial, **options)


def _options_dataclass(name: str, solve: Callable) -> type:
    """A frozen dataclass ``<Name>Options`` of the keyword-only parameters of ``solve``."""
    fields = []
    for parameter in inspect.signature(solve).parameters.values():
        if parameter.kind is parameter.VAR_KEYWORD:
            raise TypeError(
                f"strategy {name!r}: solve() takes **{parameter.name}; a "
                "strategy names every option it takes"
            )
        if parameter.kind is not parameter.KEYWORD_ONLY:
            continue
        annotation = (
            parameter.annotation if parameter.annotation is not parameter.empty else "object"
        )
        fields.append((parameter.name, annotation, dataclasses.field(default=parameter.default)))
    title = "".join(part.capitalize() for part in name.replace("_", "-").split("-"))
    options = dataclasses.make_dataclass(f"{title}Options", fields, frozen=True)
    options.__doc__ = (
        f"Options of the strategy {name!r}: the keyword options of "
        f"{solve.__module__}.{solve.__qualname__}, with their defaults."
    )
    options.__module__ = __name__
    return options


#: CLI name -> the strategy, in table order (``compare`` runs them in this order).
STRATEGIES: dict[str, StrategySpec] = {
    spec.name: spec
    for spec in (
        StrategySpec(
            "ecms",
            "psfhv_opt.strategies.ecms:solve",
            Capabilities(causal=False, needs_dp=False, corrects_soc=False, provides_schedule=True),
            "ECMS with the constant equivalence factor tuned to return to the initial "
            "SOC (knows the whole cycle through the tuning)",
        ),
        StrategySpec(
            "adaptive-ecms",
            "psfhv_opt.strategies.adaptive_ecms:solve",
            Capabilities(causal=True, needs_dp=False, corrects_soc=False, provides_schedule=True),
            "ECMS with the factor fed back from the SOC",
        ),
        StrategySpec(
            "launch-reserve-ecms",
            "psfhv_opt.strategies.launch_reserve_ecms:solve",
            Capabilities(causal=True, needs_dp=False, corrects_soc=True, provides_schedule=False),
            "causal ECMS with a speed-dependent SOC target and a launch reserve",
        ),
        StrategySpec(
            "ecms-oracle",
            "psfhv_opt.strategies.ecms_oracle:solve",
            Capabilities(causal=False, needs_dp=True, corrects_soc=False, provides_schedule=False),
            "DP's policy on ECMS's pass, or ECMS steered by DP's costate (a non-causal "
            "diagnostic that bounds the causal laws, not a controller)",
        ),
        StrategySpec(
            "dp",
            "psfhv_opt.strategies.dp:solve",
            Capabilities(causal=False, needs_dp=True, corrects_soc=False, provides_schedule=True),
            "dynamic programming over the flywheel SOC: the global optimum",
        ),
        StrategySpec(
            "nlp",
            "psfhv_opt.strategies.nlp:solve",
            Capabilities(causal=False, needs_dp=False, corrects_soc=False, provides_schedule=False),
            "direct-collocation NLP (CasADi/Ipopt) on another strategy's on/off schedule",
        ),
    )
}

#: The strategy every fuel gap is taken to (the global optimum on the shared model).
REFERENCE = "dp"


def get_strategy(name: str) -> StrategySpec:
    """The registered strategy ``name``; ValueError listing the names otherwise."""
    if name not in STRATEGIES:
        raise ValueError(f"strategy = {name!r}: allowed values are {', '.join(STRATEGIES)}")
    return STRATEGIES[name]


def strategy_names(**capabilities: bool) -> tuple[str, ...]:
    """The names of the strategies whose :class:`Capabilities` have the given values,
    in registry order (``strategy_names(provides_schedule=True)``)."""
    known = {f.name for f in dataclasses.fields(Capabilities)}
    unknown = sorted(set(capabilities) - known)
    if unknown:
        raise ValueError(f"unknown capabilities {unknown}; allowed: {', '.join(sorted(known))}")
    return tuple(
        name
        for name, spec in STRATEGIES.items()
        if all(getattr(spec.capabilities, k) == v for k, v in capabilities.items())
    )


def run_strategy(
    name: str, params: PSFHV, cycle: DriveCycle, soc_initial: float, **options
) -> Result:
    """Run the strategy called ``name`` (see :data:`STRATEGIES`) and return its Result.

    An unknown strategy or option is a ValueError that names it, for every strategy,
    before anything runs."""
    spec = get_strategy(name)
    if not 0.0 <= soc_initial <= 1.0:
        raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
    # the candidate sets assume every mode point is reachable (MODEL.md section 2)
    check_design(params.design)
    check_cycle_size(cycle)
    return spec(params, cycle, soc_initial, **options)
