"""The equivalence-factor search: the s [-] whose pass ends at the target SOC.

:func:`find_equivalence_factor` is the one root-finder for every ECMS here (the PS-FHV's
tuned ECMS and the comparison vehicles' ECMS, :mod:`psfhv_opt.vehicles.control`). The
final-SOC error of a pass rises with s (a dearer stored energy is spent less) but is a
step function of it: one flipped decision cascades through the rest of the cycle
(docs/assumptions.md E5). The search therefore

1. widens the initial bracket, doubling its width each time, until the error changes sign;
2. runs Illinois regula falsi inside it, bisecting instead while an end's error is only a
   sign (a pass stopped by an empty or full store);
3. stops as soon as |error| <= tol, or when the bracket is narrower than
   ``resolution`` * s: it has then collapsed on a jump, and the end whose SOC ends high
   is returned, which a terminal correction (the PS-FHV's regeneration trim) can bring
   down.

docs/ecms.md ("Tuning s") gives the measured reason it is an in-house Illinois and not
scipy's ``brentq`` or ``toms748``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from psfhv_opt.strategies.ecms.passes import EcmsPass

__all__ = [
    "FactorSearch",
    "find_equivalence_factor",
    "PassTuner",
    "DEFAULT_BRACKET",
    "S_LIMITS",
    "S_RESOLUTION",
]

#: Initial bracket for the PS-FHV's equivalence factor s [-]. The break-even s is about
#: 1 / (fuel to flywheel efficiency); tuned runs of the default design land at 2.9-3.2 on
#: UDDS and HWFET with either loss model, and 2.85-3.7 over the paper-neighbourhood sweep.
DEFAULT_BRACKET = (2.9, 3.2)
#: The PS-FHV's s [-] is searched within these limits.
S_LIMITS = (1e-3, 100.0)
#: Relative bracket width at which the PS-FHV's search stops at a jump (E5).
S_RESOLUTION = 1e-3


@dataclass
class FactorSearch:
    """The outcome of :func:`find_equivalence_factor`."""

    s: float  # the factor found [-], or the bracket end whose SOC ends high
    converged: bool  # |error(s)| <= tol
    message: str  # why not, if not converged


def _illinois(
    func,
    lo: float,
    hi: float,
    f_lo: float,
    f_hi: float,
    tol: float,
    max_iter: int,
    resolution: float,
    is_proxy,
):
    """Bracketed root of a rising, possibly stepwise function; returns (x, f(x), converged)."""
    side = 0
    for _ in range(max_iter):
        x = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        if not lo < x < hi or is_proxy(lo) or is_proxy(hi):
            x = 0.5 * (lo + hi)
        fx = func(x)
        if abs(fx) <= tol:
            return x, fx, True
        if fx < 0:
            lo, f_lo = x, fx
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = x, fx
            if side == 1:
                f_lo *= 0.5
            side = 1
        if hi - lo <= resolution * hi:
            break
    # Collapsed on a jump: return the end with a positive error (the SOC ends high).
    return hi, func(hi), False


def find_equivalence_factor(
    error: Callable[[float], float],
    bracket: tuple[float, float],
    *,
    tol: float,
    limits: tuple[float, float],
    max_iter: int,
    resolution: float,
    is_proxy: Callable[[float], bool] = lambda s: False,
) -> FactorSearch:
    """The s [-] in ``limits`` with |error(s)| <= ``tol``, searched from ``bracket``.

    ``error(s)`` is the final-SOC error [-] of a pass at s, rising with s; nan means the
    pass cannot say (infeasible), which ends the search. ``is_proxy(s)`` says that
    error(s) is only a sign. ``error`` may be called again at an s it has seen (cache
    its passes). ``max_iter`` bounds the Illinois steps after the widening; ``resolution``
    [-] is the relative bracket width at which it gives up on landing.
    """
    lo, hi = bracket
    f_lo, f_hi = error(lo), error(hi)
    for f, s in ((f_lo, lo), (f_hi, hi)):
        if math.isnan(f):
            return FactorSearch(s, False, "infeasible")
        if abs(f) <= tol:
            return FactorSearch(s, True, "")
    # Widen by doubling the bracket width each time: tuned factors cluster near the
    # initial bracket, and a narrow first bracket saves bisections.
    width = hi - lo
    while f_lo > 0 and lo > limits[0]:
        hi, f_hi = lo, f_lo
        width *= 2.0
        lo = max(lo - width, limits[0])
        f_lo = error(lo)
        if math.isnan(f_lo):
            return FactorSearch(lo, False, "infeasible")
        if abs(f_lo) <= tol:
            return FactorSearch(lo, True, "")
    while f_hi < 0 and hi < limits[1]:
        lo, f_lo = hi, f_hi
        width *= 2.0
        hi = min(hi + width, limits[1])
        f_hi = error(hi)
        if math.isnan(f_hi):
            return FactorSearch(hi, False, "infeasible")
        if abs(f_hi) <= tol:
            return FactorSearch(hi, True, "")
    if not f_lo < 0 < f_hi:
        return FactorSearch(
            lo if f_lo > 0 else hi,
            False,
            (
                f"no bracket: the SOC error is {f_lo:+.4f} at s = {lo:g} and {f_hi:+.4f} at "
                f"s = {hi:g} (s searched in [{limits[0]:g}, {limits[1]:g}]); "
                "the cycle cannot be driven charge-sustaining"
            ),
        )
    s, f, converged = _illinois(error, lo, hi, f_lo, f_hi, tol, max_iter, resolution, is_proxy)
    if converged:
        return FactorSearch(s, True, "")
    return FactorSearch(
        s,
        False,
        f"the final-SOC error jumps across +-{tol:g} near "
        f"s = {s:.6g} (from {f:+.2e} to below -{tol:g})",
    )


class PassTuner:
    """The final-SOC error of the PS-FHV's ECMS pass at s, each pass run once and kept.

    ``run_pass(s)`` returns an :class:`EcmsPass`; ``passes`` maps s to it, ``history``
    lists (s, error) in the order run; ``progress`` shows a bar.
    """

    def __init__(
        self, run_pass: Callable[[float], EcmsPass], soc_target: float, progress: bool = False
    ) -> None:
        self.run_pass = run_pass
        self.soc_target = soc_target
        self.passes: dict[float, EcmsPass] = {}
        self.history: list[tuple[float, float]] = []
        self.bar = None
        if progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(desc="ECMS tuning s", unit="pass", leave=False)

    def error(self, result: EcmsPass) -> float:
        """Final-SOC error [-]; a pass stopped by an empty (full) flywheel counts as the
        SOC ending at 0 (1), so the root-finder moves s up (down); nan for other stops."""
        if result.ok:
            return result.soc_final - self.soc_target
        if result.soc_bound:
            return (0.0 if result.soc_bound < 0 else 1.0) - self.soc_target
        return math.nan

    def is_proxy(self, s: float) -> bool:
        """True if the pass at s stopped at an SOC bound (its error is only a sign)."""
        result = self.passes.get(s)
        return result is not None and not result.ok

    def __call__(self, s: float) -> float:
        if s not in self.passes:
            result = self.run_pass(s)
            self.passes[s] = result
            self.history.append((s, self.error(result)))
            if self.bar is not None:
                self.bar.update(1)
                self.bar.set_postfix(s=f"{s:.4f}", soc_error=f"{self.history[-1][1]:+.2e}")
        return self.error(self.passes[s])

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
