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

The flywheel inertia has no rule here yet (a rotor rule that prices a larger inertia in
mass and spin loss is not built): a co-design in these bounds keeps it fixed. The
defaults and their reasons are assumptions G11-G12 in docs/assumptions.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["PlanetaryRules", "MeshRules", "physical_bounds", "classify_active", "PHYSICAL", "BOX"]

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


def physical_bounds(
    planetary: PlanetaryRules | None = None,
    mesh: MeshRules | None = None,
    fields=("k1", "k2", "k3", "k_fd", "k_fw"),
) -> dict:
    """field -> (low, high) from the rules (the flywheel inertia has none)."""
    planetary = planetary or PlanetaryRules()
    mesh = mesh or MeshRules()
    out = {}
    for name in fields:
        if name in ("k1", "k2", "k3"):
            out[name] = planetary.ratio_range()
        elif name in ("k_fd", "k_fw"):
            out[name] = mesh.ratio_range()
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
