"""Design bounds from physics, not a box: what a planetary set and a gear mesh can be built
as, and the class of every constraint that is active at an optimum.

* **Planetary ratios** k = z_sun / z_ring of a simple set with z_ring = z_sun + 2 z_planet
  (:class:`PlanetaryRules`): no tooth below ``teeth_min`` (no undercut at a 20 degree
  pressure angle), a ring of at most ``ring_teeth_max`` teeth (the package), and
  ``planets`` planets that fit side by side (adjacency). That bounds k to
  [teeth_min / ring_teeth_max, 1 - 2 teeth_min / ring_teeth_max]. The assembly condition
  ((z_sun + z_ring) divisible by the number of planets) has no continuous form: an
  optimum is rounded to the nearest tooth counts that meet it (:meth:`tooth_counts`).
* **Reductions** k_FD and k_fw (:class:`MeshRules`): one external helical stage whose
  pinion has at least ``pinion_teeth_min`` teeth and whose wheel at most
  ``wheel_teeth_max``; the ratio lies in [1, wheel_teeth_max / pinion_teeth_min].

* **Flywheel inertia** (:class:`RotorRules`), under the rotor rule of
  :meth:`psfhv_opt.params.Flywheel.rotor_rule_changes` (a steel disc of fixed aspect
  ratio at its burst-margin tip speed; the radius goes as I^(1/5)): a rotor no wider than
  the package (``radius_max_m``) and no faster than its bearings (``speed_max_rpm``).

The defaults and their reasons are assumptions G11-G13 in docs/assumptions.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "PlanetaryRules",
    "MeshRules",
    "RotorRules",
    "classify_active",
    "PHYSICAL",
    "BOX",
]

PHYSICAL = "physical"
BOX = "box"


@dataclass(frozen=True)
class PlanetaryRules:
    """Tooth-count limits of a simple planetary set (k = z_sun / z_ring)."""

    teeth_min: int = 17  # sun and planet: no undercut at 20 deg without profile shift
    ring_teeth_max: int = 100  # a 150 mm ring pitch circle at module 1.5 mm
    planets: int = 3
    tip_clearance_teeth: float = 2.0  # two addenda between neighbouring planet tips

    def ratio_range(self) -> tuple[float, float]:
        """[k_min, k_max] of any realisable set (the adjacency bound included)."""
        lo = self.teeth_min / self.ring_teeth_max
        hi = 1.0 - 2.0 * self.teeth_min / self.ring_teeth_max
        # adjacency: (z_s + z_p) sin(pi / planets) >= z_p + clearance, with z_s = k z_r
        # and z_p = (1 - k) z_r / 2, at the largest ring
        s = math.sin(math.pi / self.planets)
        z_r = self.ring_teeth_max
        k_adj = (0.5 * (1.0 - s) + self.tip_clearance_teeth / z_r) / (0.5 * (1.0 + s))
        # rounded: 1 - 2 * 17 / 100 is 0.66 (the paper's k2), not 0.6599999999999999
        return round(max(lo, k_adj), 12), round(hi, 12)

    def feasible(self, z_sun: int, z_planet: int) -> tuple[bool, str]:
        """Whether a set of these teeth can be built, and why not."""
        z_ring = z_sun + 2 * z_planet
        if min(z_sun, z_planet) < self.teeth_min:
            return False, f"a gear below {self.teeth_min} teeth"
        if z_ring > self.ring_teeth_max:
            return False, f"ring of {z_ring} teeth above {self.ring_teeth_max}"
        if (z_sun + z_ring) % self.planets:
            return False, f"(z_sun + z_ring) = {z_sun + z_ring} not divisible by {self.planets}"
        if (z_sun + z_planet) * math.sin(
            math.pi / self.planets
        ) < z_planet + self.tip_clearance_teeth:
            return False, "neighbouring planets collide"
        return True, ""

    def tooth_counts(self, k: float) -> dict:
        """The buildable set (z_sun, z_planet, z_ring) whose ratio is nearest to ``k``."""
        best = None
        for z_ring in range(3 * self.teeth_min, self.ring_teeth_max + 1):
            for z_sun in range(self.teeth_min, z_ring - 2 * self.teeth_min + 1):
                if (z_ring - z_sun) % 2:
                    continue
                z_planet = (z_ring - z_sun) // 2
                ok, _ = self.feasible(z_sun, z_planet)
                if not ok:
                    continue
                error = abs(z_sun / z_ring - k)
                # nearest ratio; among equals the smaller set
                key = (round(error, 12), z_ring)
                if best is None or key < best[0]:
                    best = (key, z_sun, z_planet, z_ring)
        if best is None:
            raise ValueError(f"no planetary set meets {self}")
        _, z_sun, z_planet, z_ring = best
        return {
            "z_sun": z_sun,
            "z_planet": z_planet,
            "z_ring": z_ring,
            "k": z_sun / z_ring,
            "k_error": z_sun / z_ring - k,
        }


@dataclass(frozen=True)
class MeshRules:
    """One external helical reduction stage."""

    pinion_teeth_min: int = 14  # helical pinion with profile shift
    wheel_teeth_max: int = 100

    def ratio_range(self) -> tuple[float, float]:
        return 1.0, round(self.wheel_teeth_max / self.pinion_teeth_min, 12)


@dataclass(frozen=True)
class RotorRules:
    """The flywheel rotor of the rotor rule (G13): a solid steel disc whose tip speed is
    its burst margin's, calibrated so that Table 2's rotor (0.054 kg m^2) reaches it at
    Table 2's 60 000 rpm."""

    density_kg_m3: float = 7850.0  # steel
    stress_allowed_pa: float = 1.0e9  # 4340 steel, 1500 MPa yield, burst margin 1.5
    poisson_ratio: float = 0.3
    radius_max_m: float = 0.125  # a 250 mm rotor: a 300 mm containment beside the CVT
    speed_max_rpm: float = 100000.0  # the bearings' limit (grease-free, vacuum)
    reference_inertia_kg_m2: float = 0.054  # Table 2
    reference_speed_rpm: float = 60000.0  # Table 2

    @property
    def tip_speed_m_s(self) -> float:
        """The burst-margin tip speed: the centre stress of a solid disc,
        (3 + nu) / 8 rho v^2, at the allowed stress [m/s]."""
        factor = (3.0 + self.poisson_ratio) / 8.0
        return math.sqrt(self.stress_allowed_pa / (factor * self.density_kg_m3))

    def geometry(self, inertia_kg_m2: float) -> dict:
        """Radius [m], thickness [m], mass [kg] and maximum speed [rpm] of the rotor of
        this inertia [kg m^2] (speed ~ I^(-1/5) as in the rotor rule)."""
        speed_rpm = self.reference_speed_rpm * (inertia_kg_m2 / self.reference_inertia_kg_m2) ** (
            -1.0 / 5.0
        )
        radius_m = self.tip_speed_m_s / (speed_rpm * math.pi / 30.0)
        mass_kg = 2.0 * inertia_kg_m2 / radius_m**2
        thickness_m = mass_kg / (self.density_kg_m3 * math.pi * radius_m**2)
        return {
            "radius_m": radius_m,
            "thickness_m": thickness_m,
            "rotor_mass_kg": mass_kg,
            "speed_max_rpm": speed_rpm,
            "tip_speed_m_s": self.tip_speed_m_s,
        }

    def inertia_range(self) -> tuple[float, float]:
        """[I_min, I_max] [kg m^2]: the bearings' speed limit and the package radius."""
        ref = self.geometry(self.reference_inertia_kg_m2)
        lo = self.reference_inertia_kg_m2 * (self.reference_speed_rpm / self.speed_max_rpm) ** 5
        hi = self.reference_inertia_kg_m2 * (self.radius_max_m / ref["radius_m"]) ** 5
        return round(lo, 6), round(hi, 6)


def physical_bounds(
    planetary: PlanetaryRules | None = None,
    mesh: MeshRules | None = None,
    fields=("k1", "k2", "k3", "k_fd", "k_fw"),
    rotor: RotorRules | None = None,
) -> dict:
    """field -> (low, high) from the rules (the flywheel inertia under the rotor rule)."""
    planetary = planetary or PlanetaryRules()
    mesh = mesh or MeshRules()
    rotor = rotor or RotorRules()
    out = {}
    for name in fields:
        if name in ("k1", "k2", "k3"):
            out[name] = planetary.ratio_range()
        elif name in ("k_fd", "k_fw"):
            out[name] = mesh.ratio_range()
        elif name == "flywheel.inertia_kg_m2":
            out[name] = rotor.inertia_range()
    return out


def classify_active(names_values: dict, tol: float = 1e-6) -> list:
    """Rows of the active constraints at an optimum: name, value [its unit], bound,
    class (physical or box) and what it is. ``names_values`` maps a constraint name to
    (value, bound, class, description); active means |value - bound| <= tol (relative
    to the bound's magnitude, at least tol)."""
    rows = []
    for name, (value, bound, kind, what) in names_values.items():
        scale = max(abs(bound), 1.0)
        if abs(value - bound) <= tol * scale:
            rows.append(
                {
                    "constraint": name,
                    "value": float(value),
                    "bound": float(bound),
                    "class": kind,
                    "what": what,
                }
            )
    return rows
