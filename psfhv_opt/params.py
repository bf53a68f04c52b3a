"""Immutable parameter sets for the PS-FHV and the paper's default preset.

Every field carries its unit in its name. Values from the paper's Table 2 are marked
``Table 2``; every other default is an assumption listed, with its reason, in
``docs/assumptions.md``. Variants for sweeps are built with :func:`dataclasses.replace`
or :meth:`PSFHV.with_design`. Numbers are validated once, when a parameter set is built;
:meth:`PSFHV.symbolic` builds one whose design ratios and flywheel inertia are CasADi
symbols (co-design), without the numeric checks.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from numbers import Integral, Real

__all__ = [
    "DesignParameter",
    "DESIGN_PARAMETERS",
    "SYMBOLIC_DESIGN_PARAMETERS",
    "design_parameter",
    "design_values",
    "with_design_values",
    "GearDesign",
    "Vehicle",
    "Engine",
    "Transmission",
    "Flywheel",
    "Fuel",
    "PSFHV",
    "default_params",
]

GRAVITY_M_S2 = 9.80665
RPM_TO_RAD_S = math.pi / 30.0


def _is_number(value) -> bool:
    """A finite real number: int, float or a numpy scalar, but not a boolean."""
    return (
        isinstance(value, Real)
        and not isinstance(value, bool)
        and type(value).__name__ != "bool_"
        and math.isfinite(value)
    )


def _plain_numbers(obj) -> None:
    """Replace numpy scalars in the fields of a frozen dataclass by Python int/float, so
    that a design built from numpy values prints, hashes and writes to TOML as plain numbers."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if _is_number(value) and type(value) not in (int, float):
            plain = int(value) if isinstance(value, Integral) else float(value)
            object.__setattr__(obj, f.name, plain)


def _require_positive(owner: str, **values: float) -> None:
    """Each value a finite number > 0 (no upper sanity bound)."""
    for name, value in values.items():
        if not (_is_number(value) and value > 0):
            raise ValueError(f"{owner}.{name} = {value!r}: must be a finite number > 0")


def _require_range(owner: str, name: str, value: float, lo: float, hi: float) -> None:
    """``lo <= value <= hi``."""
    if not (_is_number(value) and lo <= value <= hi):
        raise ValueError(f"{owner}.{name} = {value!r}: allowed range is [{lo}, {hi}]")


def _require_sane(owner: str, limits: dict[str, float], **values: float) -> None:
    """Each value a finite number in (0, limit]: the sanity ranges of docs/assumptions.md
    ("Validation ranges"), wide enough for any road vehicle, narrow enough to stop a typo
    (a mass of 1e12 kg) from reaching the solvers."""
    for name, value in values.items():
        hi = limits[name]
        if not (_is_number(value) and 0 < value <= hi):
            raise ValueError(f"{owner}.{name} = {value!r}: allowed range is (0, {hi:g}]")


# Upper sanity bounds per field (lower bound 0, exclusive); docs/assumptions.md.
@dataclass(frozen=True)
class DesignParameter:
    """One design parameter: where it lives in a :class:`PSFHV`, its unit, the range a
    value may take, and whether the model may take it as a symbol (CasADi, JAX).

    ``name`` is the one name the project uses for it (design files, sweeps and their
    tables, the co-design, the compiled path): a :class:`GearDesign` field by its bare name
    (``k1``), a field of any other section as ``section.field``
    (``flywheel.inertia_kg_m2``).
    """

    name: str
    unit: str
    bounds: tuple[float, float]  # a value must lie in (lower, upper]: the sanity range
    symbolic: bool  # PSFHV.symbolic may replace it (the model never branches on it)
    description: str

    @property
    def section(self) -> str:
        return self.name.rpartition(".")[0] or "design"

    @property
    def field(self) -> str:
        return self.name.rpartition(".")[2]

    def value(self, params: "PSFHV"):
        """Its value (a number, or a symbol) in ``params``."""
        return getattr(getattr(params, self.section), self.field)


#: The design parameters, by name (the registry: a new design parameter is a field of its
#: section's dataclass and a row here).
DESIGN_PARAMETERS: dict[str, DesignParameter] = {
    p.name: p
    for p in (
        DesignParameter("k1", "-", (0.0, 0.999), True, "PGS 1 ratio z_sun/z_ring (Table 2)"),
        DesignParameter("k2", "-", (0.0, 0.999), True, "PGS 2 ratio z_sun/z_ring (Table 2)"),
        DesignParameter("k3", "-", (0.0, 0.999), True, "PGS 3 ratio z_sun/z_ring (Table 2)"),
        DesignParameter("k_fd", "-", (0.0, 20.0), True, "final-drive reduction (Table 2)"),
        DesignParameter("k_fw", "-", (0.0, 100.0), True, "flywheel reduction (Table 2)"),
        DesignParameter("n_min", "-", (0.0, 20.0), False, "lowest CVT ratio (Table 2)"),
        DesignParameter("n_max", "-", (0.0, 20.0), False, "highest CVT ratio (Table 2)"),
        DesignParameter(
            "dn_max_per_s", "1/s", (0.0, 1000.0), False, "CVT shift-rate limit (assumption A7)"
        ),
        DesignParameter(
            "flywheel.inertia_kg_m2",
            "kg m^2",
            (0.0, 100.0),
            True,
            "flywheel rotor inertia (Table 2)",
        ),
    )
}


def design_parameter(name: str) -> DesignParameter:
    """The registered design parameter ``name``; ValueError naming the allowed ones."""
    if name not in DESIGN_PARAMETERS:
        raise ValueError(f"design parameter {name!r}: allowed are {list(DESIGN_PARAMETERS)}")
    return DESIGN_PARAMETERS[name]


def _section_limits(section: str) -> dict[str, float]:
    return {p.field: p.bounds[1] for p in DESIGN_PARAMETERS.values() if p.section == section}


_DESIGN_LIMITS = _section_limits("design")
_VEHICLE_LIMITS = {
    "mass_kg": 1e5,
    "drag_coefficient": 2.0,
    "frontal_area_m2": 20.0,
    "wheel_radius_m": 2.0,
    "air_density_kg_m3": 3.0,
}
_ENGINE_LIMITS = {
    "inertia_kg_m2": 20.0,
    "power_max_w": 2e6,
    "speed_power_max_rpm": 3e4,
    "torque_max_nm": 1e5,
    "speed_torque_max_rpm": 3e4,
    "torque_low_end_nm": 1e5,
    "speed_idle_rpm": 3e4,
    "speed_max_rpm": 3e4,
    "displacement_l": 50.0,
    "speed_best_efficiency_rpm": 3e4,
}
_FLYWHEEL_LIMITS = {**_section_limits("flywheel"), "speed_max_rpm": 2e5}
_FUEL_LIMITS = {"lower_heating_value_j_per_kg": 1.5e8, "density_kg_per_l": 2.0}


@dataclass(frozen=True)
class GearDesign:
    """Gear-set design: PGS ratios k_i = z_sun/z_ring [-], reductions [-], CVT range [-]."""

    k1: float = 0.37  # Table 2
    k2: float = 0.66  # Table 2
    k3: float = 0.33  # Table 2
    k_fd: float = 2.22  # Table 2: omega_c3 = k_fd * omega_wheel
    k_fw: float = 5.95  # Table 2: omega_fw = k_fw * omega_c2
    n_min: float = 0.5  # Table 2
    n_max: float = 2.5  # Table 2
    dn_max_per_s: float = 2.0  # assumption A7: CVT shift-rate limit [1/s]

    def __post_init__(self) -> None:
        _plain_numbers(self)
        _require_sane(
            "design",
            _DESIGN_LIMITS,
            k1=self.k1,
            k2=self.k2,
            k3=self.k3,
            k_fd=self.k_fd,
            k_fw=self.k_fw,
            n_min=self.n_min,
            n_max=self.n_max,
            dn_max_per_s=self.dn_max_per_s,
        )
        if self.k1 == self.k2:
            raise ValueError(
                f"design.k1 = {self.k1!r} equals design.k2 = {self.k2!r}: the lever is singular "
                "(f1, f2 divide by k2 - k1); k1 and k2 must differ"
            )
        if self.n_min >= self.n_max:
            raise ValueError(
                f"design.n_min = {self.n_min!r} must be below design.n_max = {self.n_max!r}"
            )

    @classmethod
    def symbolic(cls, base: "GearDesign | None" = None, **ratios) -> "GearDesign":
        """``base`` (default: the paper's design) with any of k1, k2, k3, k_fd, k_fw
        replaced, e.g. by CasADi SX/MX symbols; see :meth:`PSFHV.symbolic`."""
        unknown = sorted(set(ratios) - set(SYMBOLIC_DESIGN_FIELDS))
        if unknown:
            raise ValueError(
                f"GearDesign.symbolic: {unknown} cannot be symbolic; allowed: "
                f"{list(SYMBOLIC_DESIGN_FIELDS)}"
            )
        return _unchecked(cls() if base is None else base, **ratios)


@dataclass(frozen=True)
class Vehicle:
    """Vehicle body and road-load parameters."""

    mass_kg: float = 1734.0  # A1: sum of Table 2 masses 1221+157+331+25
    drag_coefficient: float = 0.26  # Table 2
    frontal_area_m2: float = 2.2  # A2
    rolling_coefficient: float = 0.009  # A3: Table 2 prints "0.09"
    wheel_radius_m: float = 0.31  # A4
    air_density_kg_m3: float = 1.2  # A5
    aux_power_w: float = 700.0  # Table 2 / Assumption 3 of the paper
    final_drive_efficiency: float = 0.98  # A6
    standstill_charging: bool = False  # A16: off, as in the paper

    def __post_init__(self) -> None:
        if not isinstance(self.standstill_charging, bool):
            raise ValueError(
                f"vehicle.standstill_charging = {self.standstill_charging!r}: must be true or false"
            )
        _plain_numbers(self)
        _require_sane(
            "vehicle",
            _VEHICLE_LIMITS,
            mass_kg=self.mass_kg,
            drag_coefficient=self.drag_coefficient,
            frontal_area_m2=self.frontal_area_m2,
            wheel_radius_m=self.wheel_radius_m,
            air_density_kg_m3=self.air_density_kg_m3,
        )
        _require_range("vehicle", "rolling_coefficient", self.rolling_coefficient, 0.0, 0.05)
        _require_range("vehicle", "aux_power_w", self.aux_power_w, 0.0, 1e5)
        _require_range("vehicle", "final_drive_efficiency", self.final_drive_efficiency, 0.5, 1.0)


@dataclass(frozen=True)
class Engine:
    """Spark-ignition engine: WOT curve anchors and a Willans-line fuel model.

    The WOT torque rises quadratically from ``torque_low_end_nm`` at idle to the peak and
    falls as a power law past it, so that the power peaks at ``speed_power_max_rpm`` (see
    :mod:`psfhv_opt.components.engine`). A tabulated fuel map (CSV) replaces the Willans
    model when ``fuel_map_csv`` is set.
    """

    inertia_kg_m2: float = 0.18  # Table 2
    power_max_w: float = 119e3  # Table 2
    speed_power_max_rpm: float = 6000.0  # Table 2
    torque_max_nm: float = 201.0  # Table 2
    speed_torque_max_rpm: float = 5500.0  # Table 2 ("201 N m @ 5500 rpm")
    torque_low_end_nm: float = 145.0  # A9: WOT torque at speed_idle_rpm
    speed_idle_rpm: float = 1000.0  # A8: lowest loaded operating speed
    speed_max_rpm: float = 6500.0  # A8
    displacement_l: float = 2.0  # A10
    # Willans line: P_fuel = (T + T_fric(n)) * omega / e(n) * enrichment(T/T_wot)
    indicated_efficiency_max: float = 0.39  # A10
    indicated_efficiency_log_curvature: float = 0.04  # A10: e(n) = e_max - c ln(n/n_best)^2
    speed_best_efficiency_rpm: float = 2500.0  # A10
    fmep_bar: tuple[float, float, float] = (0.6, 0.13, 0.045)  # A10: a + b*n + c*n^2, n [krpm]
    enrichment_onset: float = 0.85  # A10: fraction of WOT torque where enrichment begins
    enrichment_gain: float = 2.0  # A10
    fuel_map_csv: str = ""  # optional tabulated map; empty = Willans model

    def __post_init__(self) -> None:
        if isinstance(self.fmep_bar, (list, tuple)):
            object.__setattr__(self, "fmep_bar", tuple(self.fmep_bar))
        _plain_numbers(self)
        _require_sane(
            "engine",
            _ENGINE_LIMITS,
            inertia_kg_m2=self.inertia_kg_m2,
            power_max_w=self.power_max_w,
            speed_power_max_rpm=self.speed_power_max_rpm,
            torque_max_nm=self.torque_max_nm,
            speed_torque_max_rpm=self.speed_torque_max_rpm,
            torque_low_end_nm=self.torque_low_end_nm,
            speed_idle_rpm=self.speed_idle_rpm,
            speed_max_rpm=self.speed_max_rpm,
            displacement_l=self.displacement_l,
            speed_best_efficiency_rpm=self.speed_best_efficiency_rpm,
        )
        _require_range(
            "engine", "indicated_efficiency_max", self.indicated_efficiency_max, 0.05, 0.6
        )
        _require_range(
            "engine",
            "indicated_efficiency_log_curvature",
            self.indicated_efficiency_log_curvature,
            0.0,
            1.0,
        )
        _require_range("engine", "enrichment_onset", self.enrichment_onset, 0.0, 1.0)
        _require_range("engine", "enrichment_gain", self.enrichment_gain, 0.0, 100.0)
        if not isinstance(self.fuel_map_csv, str):
            raise ValueError(
                f"engine.fuel_map_csv = {self.fuel_map_csv!r}: must be a file path "
                "(a string; empty for the Willans model)"
            )
        if not (
            self.speed_idle_rpm
            < self.speed_torque_max_rpm
            < self.speed_power_max_rpm
            <= self.speed_max_rpm
        ):
            raise ValueError(
                "engine speeds must satisfy speed_idle_rpm < speed_torque_max_rpm < "
                f"speed_power_max_rpm <= speed_max_rpm; got {self.speed_idle_rpm}, "
                f"{self.speed_torque_max_rpm}, {self.speed_power_max_rpm}, {self.speed_max_rpm}"
            )
        if (
            not isinstance(self.fmep_bar, tuple)
            or len(self.fmep_bar) != 3
            or not all(_is_number(c) for c in self.fmep_bar)
        ):
            raise ValueError(
                f"engine.fmep_bar = {self.fmep_bar!r}: needs 3 coefficients "
                "[a, b, c] in bar (fmep = a + b n + c n^2, n in krpm)"
            )
        object.__setattr__(self, "fmep_bar", tuple(float(c) for c in self.fmep_bar))

    @property
    def omega_idle_rad_s(self) -> float:
        return self.speed_idle_rpm * RPM_TO_RAD_S

    @property
    def omega_max_rad_s(self) -> float:
        return self.speed_max_rpm * RPM_TO_RAD_S


@dataclass(frozen=True)
class Transmission:
    """PGS and CVT efficiencies [-]. CVT: eta(N) = eta_peak - c * (ln N)^2.

    ``loss_model`` says what the efficiencies act on: ``"throughput"`` (default) charges
    the PGS loss on the lever throughput and the CVT loss on the power that really flows
    through the CVT, recirculation included; ``"lumped"`` is the paper's treatment, one
    efficiency eta_pgs * eta_cvt(N) on the output power only.
    """

    pgs_efficiency: float = 0.98  # paper Assumption 2
    cvt_efficiency_peak: float = 0.95  # A11 (Fig. 10 is not given in numbers)
    cvt_efficiency_log_curvature: float = 0.06  # A11
    loss_model: str = "throughput"  # A14

    def __post_init__(self) -> None:
        _plain_numbers(self)
        if self.loss_model not in ("throughput", "lumped"):
            raise ValueError(
                f"transmission.loss_model = {self.loss_model!r}: allowed values are "
                "'throughput' and 'lumped'"
            )
        _require_range("transmission", "pgs_efficiency", self.pgs_efficiency, 0.5, 1.0)
        _require_range("transmission", "cvt_efficiency_peak", self.cvt_efficiency_peak, 0.5, 1.0)
        _require_range(
            "transmission",
            "cvt_efficiency_log_curvature",
            self.cvt_efficiency_log_curvature,
            0.0,
            0.5,
        )


@dataclass(frozen=True)
class Flywheel:
    """Flywheel energy storage: rotor inertia, speed limit and spin loss."""

    inertia_kg_m2: float = 0.054  # Table 2
    speed_max_rpm: float = 60000.0  # Table 2
    spin_loss_at_max_w: float = 1000.0  # A12 (Fig. 12 is not given in numbers)
    spin_loss_windage_fraction: float = 0.8  # A12: share of the loss that goes as omega^2
    spin_loss_csv: str = ""  # optional curve: columns speed_rpm, spin_loss_w
    # A15: the flywheel brake that stops the rotor to hold it (per engagement, one step)
    brake_power_max_w: float = 60e3
    brake_energy_max_j: float = 60e3
    # G13: the rotor rule. With it on, a change of the inertia (by the design registry)
    # scales the rotor at a fixed shape, material and burst-margin tip speed.
    rotor_scaling: bool = False
    module_mass_kg: float = 25.0  # Table 2: the FESS's mass (in vehicle.mass_kg, A1)

    def __post_init__(self) -> None:
        _plain_numbers(self)
        if not isinstance(self.rotor_scaling, bool):
            raise ValueError(
                f"flywheel.rotor_scaling = {self.rotor_scaling!r}: must be true or false"
            )
        if self.rotor_scaling and self.spin_loss_csv:
            raise ValueError(
                "flywheel.rotor_scaling = true scales the spin-loss model (A12); it cannot "
                f"scale a loaded curve (flywheel.spin_loss_csv = {self.spin_loss_csv!r})"
            )
        _require_range("flywheel", "module_mass_kg", self.module_mass_kg, 0.0, 1e4)
        _require_sane(
            "flywheel",
            _FLYWHEEL_LIMITS,
            inertia_kg_m2=self.inertia_kg_m2,
            speed_max_rpm=self.speed_max_rpm,
        )
        _require_positive(
            "flywheel",
            brake_power_max_w=self.brake_power_max_w,
            brake_energy_max_j=self.brake_energy_max_j,
        )
        _require_range("flywheel", "spin_loss_at_max_w", self.spin_loss_at_max_w, 0.0, 1e5)
        _require_range(
            "flywheel", "spin_loss_windage_fraction", self.spin_loss_windage_fraction, 0.0, 1.0
        )
        if not isinstance(self.spin_loss_csv, str):
            raise ValueError(
                f"flywheel.spin_loss_csv = {self.spin_loss_csv!r}: must be a file "
                "path (a string; empty for the loss model)"
            )

    @classmethod
    def symbolic(cls, base: "Flywheel | None" = None, *, inertia_kg_m2) -> "Flywheel":
        """``base`` (default: Table 2's flywheel) with the rotor inertia [kg m^2] replaced,
        e.g. by a CasADi symbol; see :meth:`PSFHV.symbolic`."""
        return _unchecked(cls() if base is None else base, inertia_kg_m2=inertia_kg_m2)

    @property
    def omega_max_rad_s(self) -> float:
        return self.speed_max_rpm * RPM_TO_RAD_S

    @property
    def energy_max_j(self) -> float:
        return 0.5 * self.inertia_kg_m2 * self.omega_max_rad_s**2

    def rotor_rule_changes(self, inertia_kg_m2) -> tuple[dict, object]:
        """The rotor rule (assumption G13): the flywheel fields at a new inertia [kg m^2]
        for a rotor of this one's shape, material and burst-margin tip speed, and the
        change of the vehicle mass [kg]; ``inertia_kg_m2`` may be a symbol.

        At a fixed aspect ratio the radius goes as I^(1/5), so with the tip speed at its
        burst margin the maximum speed goes as I^(-1/5), the rotor's (and the module's)
        mass as I^(3/5) (E_max = m v_tip^2 / 4 for a solid disc: as I^(3/5) too), and the
        spin loss at the maximum speed (windage ~ w^3 r^5, bearings ~ m w) as I^(2/5)."""
        scale = inertia_kg_m2 / self.inertia_kg_m2
        module_mass_kg = self.module_mass_kg * scale ** (3.0 / 5.0)
        changes = {
            "inertia_kg_m2": inertia_kg_m2,
            "speed_max_rpm": self.speed_max_rpm * scale ** (-1.0 / 5.0),
            "spin_loss_at_max_w": self.spin_loss_at_max_w * scale ** (2.0 / 5.0),
            "module_mass_kg": module_mass_kg,
        }
        return changes, module_mass_kg - self.module_mass_kg


@dataclass(frozen=True)
class Fuel:
    """Gasoline properties."""

    lower_heating_value_j_per_kg: float = 42.6e6  # A13
    density_kg_per_l: float = 0.745  # A13

    def __post_init__(self) -> None:
        _plain_numbers(self)
        _require_sane(
            "fuel",
            _FUEL_LIMITS,
            lower_heating_value_j_per_kg=self.lower_heating_value_j_per_kg,
            density_kg_per_l=self.density_kg_per_l,
        )


def check_type(section: str, f: dataclasses.Field, value) -> None:
    """ValueError unless ``value`` has the kind of the field's default (number, string,
    list of numbers); booleans are not numbers."""
    default = f.default
    where = f"{section}.{f.name} = {value!r}"
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"{where}: must be a string")
    elif isinstance(default, tuple):
        if (
            not isinstance(value, (list, tuple))
            or len(value) != len(default)
            or not all(_is_number(v) for v in value)
        ):
            raise ValueError(f"{where}: must be a list of {len(default)} numbers")
    elif isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{where}: must be true or false")
    elif isinstance(default, (int, float)):
        if isinstance(value, bool):
            raise ValueError(f"{where}: must be a number, not a boolean")
        if not _is_number(value):
            raise ValueError(f"{where}: must be a finite number")


#: The design parameters the model may take as symbols, in the registry's order (the
#: order of a co-design vector and of the compiled path's traced design).
SYMBOLIC_DESIGN_PARAMETERS = tuple(p.name for p in DESIGN_PARAMETERS.values() if p.symbolic)
#: The :class:`GearDesign` fields among them (what :meth:`GearDesign.symbolic` takes).
SYMBOLIC_DESIGN_FIELDS = tuple(
    p.field for p in DESIGN_PARAMETERS.values() if p.symbolic and p.section == "design"
)


def _unchecked(instance, **changes):
    """A copy of a frozen parameter dataclass with ``changes``, without the checks of
    ``__post_init__`` (for symbolic fields, which have no value to check)."""
    copy = object.__new__(type(instance))
    for item in dataclasses.fields(instance):
        object.__setattr__(copy, item.name, changes.get(item.name, getattr(instance, item.name)))
    return copy


_SECTIONS = {
    "design": GearDesign,
    "vehicle": Vehicle,
    "engine": Engine,
    "transmission": Transmission,
    "flywheel": Flywheel,
    "fuel": Fuel,
}


@dataclass(frozen=True)
class PSFHV:
    """The complete parameter set of one PS-FHV."""

    design: GearDesign = field(default_factory=GearDesign)
    vehicle: Vehicle = field(default_factory=Vehicle)
    engine: Engine = field(default_factory=Engine)
    transmission: Transmission = field(default_factory=Transmission)
    flywheel: Flywheel = field(default_factory=Flywheel)
    fuel: Fuel = field(default_factory=Fuel)

    def with_design(self, **changes: float) -> "PSFHV":
        """Return a copy with gear-design fields changed (k1, k2, k3, k_fd, ...)."""
        return dataclasses.replace(self, design=dataclasses.replace(self.design, **changes))

    @classmethod
    def symbolic(
        cls, base: "PSFHV | None" = None, *, flywheel_inertia_kg_m2=None, **ratios
    ) -> "PSFHV":
        """A parameter set whose design ratios (any of k1, k2, k3, k_fd, k_fw [-]) and
        flywheel inertia [kg m^2] may be CasADi SX/MX symbols or expressions (co-design).

        The other fields come from ``base`` (default: the paper's preset), validated as
        numbers. The numeric checks of the replaced fields (k1 != k2, ranges, lever order)
        are skipped: a symbol has no value. Check the numbers before substituting them
        (:func:`psfhv_opt.kinematics.check_design`). The whole backward model of
        :mod:`psfhv_opt.powertrain` evaluates on such a set with a CasADi namespace
        (``xp=``); numpy-only paths (the lean ``*_rates*`` functions, the strategies,
        :meth:`with_design`) need numbers.
        """
        values = dict(ratios)
        if flywheel_inertia_kg_m2 is not None:
            values["flywheel.inertia_kg_m2"] = flywheel_inertia_kg_m2
        return with_design_values(cls() if base is None else base, values, symbolic=True)

    @property
    def inertia_fw_carrier_kg_m2(self) -> float:
        """Flywheel rotor reflected to carrier 2, I_fc = I_fw k_fw^2 [kg m^2]."""
        return self.flywheel.inertia_kg_m2 * self.design.k_fw**2

    @property
    def inertia_vehicle_carrier_kg_m2(self) -> float:
        """Vehicle mass reflected to carrier 3, I_FD = M r^2 / k_fd^2 [kg m^2]."""
        return self.vehicle.mass_kg * self.vehicle.wheel_radius_m**2 / self.design.k_fd**2

    def to_dict(self) -> dict[str, dict[str, object]]:
        return {name: dataclasses.asdict(getattr(self, name)) for name in _SECTIONS}

    @classmethod
    def from_dict(cls, data: dict[str, dict[str, object]]) -> "PSFHV":
        """Build from ``{section: {field: value}}`` (a parsed design file); every section,
        key and value type is checked (ValueError naming it)."""
        if not isinstance(data, dict):
            raise ValueError(f"a design must be a table of sections; got {data!r}")
        unknown = set(data) - set(_SECTIONS)
        if unknown:
            raise ValueError(
                f"unknown design-file section(s) {sorted(unknown)}; allowed: {sorted(_SECTIONS)}"
            )
        parts = {}
        for name, klass in _SECTIONS.items():
            values = data.get(name, {})
            if not isinstance(values, dict):
                raise ValueError(
                    f"{name} = {values!r}: must be a table [{name}] of key = value lines"
                )
            values = dict(values)
            allowed = {f.name for f in dataclasses.fields(klass)}
            bad = set(values) - allowed
            if bad:
                raise ValueError(
                    f"unknown key(s) {sorted(bad)} in [{name}]; allowed: {sorted(allowed)}"
                )
            for f in dataclasses.fields(klass):
                if f.name in values:
                    check_type(name, f, values[f.name])
            if "fmep_bar" in values:
                values["fmep_bar"] = tuple(values["fmep_bar"])
            try:
                parts[name] = klass(**values)
            except TypeError as exc:  # a type the checks above do not know: still one line
                raise ValueError(f"[{name}]: {exc}") from None
        return cls(**parts)


def default_params() -> PSFHV:
    """The paper's Table 2 design, with the documented assumptions for the gaps."""
    return PSFHV()


def design_values(params: PSFHV, names=SYMBOLIC_DESIGN_PARAMETERS) -> tuple:
    """The values (numbers or symbols) of the design parameters ``names`` in ``params``."""
    return tuple(design_parameter(name).value(params) for name in names)


def with_design_values(params: PSFHV, values, *, symbolic: bool = False) -> PSFHV:
    """``params`` with the design parameters in ``values`` ({name: value}) replaced.

    Numbers are validated as when a parameter set is built; with ``symbolic=True`` the
    values may be CasADi or JAX symbols, only parameters that may be symbolic are allowed,
    and their checks are skipped (see :meth:`PSFHV.symbolic`)."""
    by_section: dict[str, dict] = {}
    for name, value in dict(values).items():
        parameter = design_parameter(name)
        if symbolic and not parameter.symbolic:
            raise ValueError(
                f"design parameter {name!r} cannot be symbolic; allowed: "
                f"{list(SYMBOLIC_DESIGN_PARAMETERS)}"
            )
        by_section.setdefault(parameter.section, {})[parameter.field] = value
    flywheel_changes = by_section.get("flywheel", {})
    if params.flywheel.rotor_scaling and "inertia_kg_m2" in flywheel_changes:
        # G13: a larger rotor is slower at its burst margin and heavier
        changes, mass_change_kg = params.flywheel.rotor_rule_changes(
            flywheel_changes["inertia_kg_m2"]
        )
        flywheel_changes.update(changes)
        by_section["vehicle"] = {"mass_kg": params.vehicle.mass_kg + mass_change_kg}
    replace = _unchecked if symbolic else dataclasses.replace
    return dataclasses.replace(
        params,
        **{
            section: replace(getattr(params, section), **changes)
            for section, changes in by_section.items()
        },
    )
