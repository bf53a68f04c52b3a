"""Fuel sensitivities to the design: dFuel/dtheta per cycle and combined, by the envelope
theorem on the NLP at a fixed design and schedule, and their checks by finite differences.

At a design theta the NLP on DP's schedule is solved with the design as variables held
by equal bounds. At its solution the derivative of the optimal fuel in theta is the
Lagrangian's derivative, which Ipopt returns as the multipliers of those bounds:
dF*/dtheta = -lam_x (the schedule and the kink sides held; envelope theorem). Units:
g per unit of the parameter, L/100 km per unit, and the elasticity (theta/F) dF/dtheta.

Ipopt's default tol 1e-6 leaves ~5e-6 of the objective in error, as large as a small
derivative's change over a 1e-3 step. So each cycle's solve is polished by a tight
re-solve from itself (:class:`HeldNLP`, :data:`TIGHT_LEVELS`), which ends at Ipopt's
success status, and the differences of :func:`fd_check_nlp` re-solve tightly from it with its kink
sides held: then they measure the same value function that the envelope differentiates.
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from psfhv_opt import kinematics
from psfhv_opt.params import PSFHV
from psfhv_opt.strategies import run_strategy
from psfhv_opt.strategies.nlp.ipopt import IPOPT_DEFAULTS, kink_blocks, run_ipopt
from psfhv_opt.codesign.problem import (
    CODESIGN_IPOPT,
    OBJECTIVE_SCALE,
    CodesignProblem,
    CycleTerm,
    RoundSettings,
)
from psfhv_opt.codesign.space import DESIGN_FIELDS, UNITS, DesignSpace, design_values

__all__ = [
    "sensitivity_space",
    "cycle_value",
    "HeldNLP",
    "TIGHT_IPOPT",
    "TIGHT_LEVELS",
    "sensitivities",
    "fd_check_nlp",
    "fd_check_dp",
    "dp_fuel_l_per_100km",
    "FD_RTOL",
    "SENSITIVITY_COLUMNS",
    "KINK_GAP",
    "KINK_GAP_KEPT",
    "kink_verdict",
]

SENSITIVITY_COLUMNS = (
    "cycle",
    "parameter",
    "unit",
    "value",
    "fuel_g",
    "fuel_l_per_100km",
    "dfuel_g_per_unit",
    "dfuel_l_per_100km_per_unit",
    "elasticity",
    "ipopt_status",
)


def sensitivity_space(params: PSFHV, fields=DESIGN_FIELDS) -> DesignSpace:
    """A design space around ``params`` (bounds at half and twice each value; they do not
    bind: the design is held)."""
    ref = design_values(params, fields)
    return DesignSpace(params, tuple(fields), 0.5 * ref, 2.0 * ref)


def cycle_value(
    space: DesignSpace,
    term: CycleTerm,
    schedule,
    theta,
    soc_initial: float,
    models: dict | None = None,
    tol: float = 1e-6,
):
    """The fixed-design NLP on ``schedule`` at theta: its RoundResult (objective [L/100 km],
    envelope gradient [L/100 km per unit])."""
    settings = RoundSettings(soc_initial=soc_initial, trust_region=None, fix_design=True, tol=tol)
    return CodesignProblem(
        space,
        [CycleTerm(term.name, term.cycle, 1.0)],
        {term.name: schedule},
        theta,
        settings,
        models,
    ).solve()


#: Ipopt options of the tight re-solves (:class:`HeldNLP`): a warm start from the base
#: solution with its multipliers and no acceptable-level exit, so a solve ends at Ipopt's
#: success status or not at all. At the default tol 1e-6 a cold solve keeps ~5e-6 of the
#: objective in error, the order of a 1e-3 step's change of HWFET's fuel.
TIGHT_IPOPT = {
    "acceptable_iter": 0,
    "warm_start_init_point": "yes",
}
#: The tolerance ladder, tightest first: (tol, mu_init, warm-start push, max_iter). A
#: barrier far below the start's complementarity stalls (full UDDS at the paper's design:
#: mu_init 1e-11 and tol 1e-10, 1e-9 or 1e-8 all end at the iteration limit, the dual
#: infeasibility jumping from 5e-8 to ~10 on the first step), so each rung starts its
#: barrier near its own tolerance; a solve that fails a rung tries the next.
TIGHT_LEVELS = (
    (1e-10, 1e-11, 1e-12, 60),
    (1e-8, 1e-9, 1e-10, 40),
    (1e-6, 1e-7, 1e-9, 150),
)


def _level_options(level) -> dict:
    tol, mu, push, max_iter = level
    return {
        **TIGHT_IPOPT,
        "tol": tol,
        "mu_init": mu,
        "max_iter": max_iter,
        "warm_start_bound_push": push,
        "warm_start_bound_frac": push,
        "warm_start_slack_bound_push": push,
        "warm_start_slack_bound_frac": push,
        "warm_start_mult_bound_push": push,
    }


class HeldNLP:
    """The fixed-design NLP of one cycle on its schedule, solved at a base design, and
    tight re-solves at designs near it with the kink sides of the base solution.

    The base is solved as :func:`cycle_value` does (tol 1e-6, the kink sides settled by
    its branch passes); then it is re-solved from itself down the ladder
    :data:`TIGHT_LEVELS` (``tight``: the tightest rung that ends at Ipopt's success status;
    ``level`` its index). :meth:`solve` re-solves at another design from ``tight``: the same kink
    signs and imposed kink rows, the cycle's bounds read at that design. Its objective is
    then the value function whose derivative the envelope gives (the schedule and the
    kink sides held), to Ipopt's tight tolerance.
    """

    def __init__(
        self,
        space: DesignSpace,
        term: CycleTerm,
        schedule,
        theta,
        soc_initial: float,
        models: dict | None = None,
        tight_options: dict | None = None,
    ):
        self.space, self.term = space, term
        self.theta = np.asarray(theta, dtype=float)
        settings = RoundSettings(soc_initial=soc_initial, trust_region=None, fix_design=True)
        self.problem = CodesignProblem(
            space,
            [CycleTerm(term.name, term.cycle, 1.0)],
            {term.name: schedule},
            self.theta,
            settings,
            models,
        )
        self.options = {**IPOPT_DEFAULTS, **CODESIGN_IPOPT, **(tight_options or {})}
        self.level = 0
        self.base = self.problem.solve()  # RoundResult (re-simulated), loose tolerance
        fixed = self.problem.branch_solve
        self.patterns = fixed.patterns
        self._start = fixed.final
        self.tight = self.solve(self.theta)
        if self.tight["status"] == "Solve_Succeeded":
            self._start = self.tight["run"]
            self.level = self.tight["level"]

    @property
    def ok(self) -> bool:
        """The base solve is ok and its tight re-solve ended at Ipopt's success status."""
        return self.base.status == "ok" and self.tight["status"] == "Solve_Succeeded"

    @property
    def objective_l_per_100km(self) -> float:
        """The fuel [L/100 km] of the tight solve (the loose one's where it failed)."""
        return self.tight["objective_l_per_100km"] if self.ok else self.base.objective_l_per_100km

    @property
    def gradient_l_per_100km(self) -> np.ndarray:
        """dF/dtheta [L/100 km per unit] of the tight solve (the loose one's where it failed)."""
        return self.tight["gradient_l_per_100km"] if self.ok else self.base.gradient_l_per_100km

    def solve(self, theta) -> dict:
        """The held-design NLP at ``theta`` [units of each field], warm from the base:
        ``objective_l_per_100km``, ``gradient_l_per_100km`` (the envelope, per unit),
        Ipopt's ``status``, ``iterations``, the ``run`` and the wall ``solve_s``."""
        start = time.perf_counter()
        problem, theta = self.problem, np.asarray(theta, dtype=float)
        x0, lbx, ubx, lbg, ubg = problem.bounds_and_start(theta)
        n_z = self.space.size
        p = np.zeros(problem.n_p)
        for cb in problem.cycles:
            for b in kink_blocks(cb, cb.term.name, cb.x_offset, cb.g_offset, cb.p_offset):
                kinks = self.patterns[b.key]
                p[b.p] = kinks.parameters()
                lbg[b.g] = np.where(kinks.active.ravel(order="F"), 0.0, -np.inf)
        x0 = np.clip(self._start["x"], lbx, ubx)
        x0[:n_z] = lbx[:n_z]
        lam = (self._start["lam_x"], self._start["lam_g"])
        iterations = 0
        for level in range(self.level, len(TIGHT_LEVELS)):
            opts = {**self.options, **_level_options(TIGHT_LEVELS[level])}
            run = run_ipopt(problem, opts, False, x0, p, lbx, ubx, lbg, ubg, lam)
            iterations += run["iterations"]
            if run["status"] == "Solve_Succeeded":
                break
        gradient = -run["lam_x"][:n_z] / OBJECTIVE_SCALE / self.space.reference
        return {
            "theta": theta,
            "objective_l_per_100km": run["f"] / OBJECTIVE_SCALE,
            "gradient_l_per_100km": gradient,
            "status": run["status"],
            "tol": TIGHT_LEVELS[level][0],
            "level": level,
            "iterations": iterations,
            "run": run,
            "solve_s": time.perf_counter() - start,
        }


def sensitivities(
    params: PSFHV,
    terms,
    soc_initial: float = 0.6,
    *,
    fields=DESIGN_FIELDS,
    dp_options: dict | None = None,
    schedules: dict | None = None,
    models: dict | None = None,
) -> dict:
    """dFuel/dtheta at ``params`` on each cycle term and combined (the terms' weights).

    Returns ``table`` (a DataFrame of :data:`SENSITIVITY_COLUMNS`, one row per cycle and
    parameter, cycle "combined" for the weighted sum), ``schedules`` (DP's Results),
    ``values`` (per cycle RoundResult of the loose solve), ``held`` (per cycle
    :class:`HeldNLP`, whose tight solve gives the derivatives) and the wall time. The
    status is "ok" only where every tight solve ended at Ipopt's success status.
    """
    start = time.perf_counter()
    space = sensitivity_space(params, fields)
    theta = space.reference
    dp_options = {"soc_grid": 601, "ratio_grid": 101} if dp_options is None else dp_options
    schedules = dict(schedules or {})
    models = {} if models is None else models
    rows, values, held = [], {}, {}
    combined_fuel, combined_grad = 0.0, np.zeros(space.size)
    total_weight = sum(t.weight for t in terms)
    for term in terms:
        if term.name not in schedules:
            schedules[term.name] = run_strategy("dp", params, term.cycle, soc_initial, **dp_options)
        nlp = HeldNLP(space, term, schedules[term.name], theta, soc_initial, models)
        held[term.name], values[term.name] = nlp, nlp.base
        fuel_l, grad_l = nlp.objective_l_per_100km, nlp.gradient_l_per_100km
        fuel_g = (
            nlp.base.results[term.name].summary["fuel_g"]
            if term.name in nlp.base.results
            else float("nan")
        )
        grams_per_l100 = fuel_g / nlp.base.objective_l_per_100km
        for i, name in enumerate(space.fields):
            rows.append(
                {
                    "cycle": term.name,
                    "parameter": name,
                    "unit": UNITS[name],
                    "value": theta[i],
                    "fuel_g": fuel_g,
                    "fuel_l_per_100km": fuel_l,
                    "dfuel_g_per_unit": grad_l[i] * grams_per_l100,
                    "dfuel_l_per_100km_per_unit": grad_l[i],
                    "elasticity": grad_l[i] * theta[i] / fuel_l,
                    "ipopt_status": nlp.tight["status"],
                }
            )
        combined_fuel += term.weight / total_weight * fuel_l
        combined_grad += term.weight / total_weight * grad_l
    if len(terms) > 1:
        for i, name in enumerate(space.fields):
            rows.append(
                {
                    "cycle": "combined",
                    "parameter": name,
                    "unit": UNITS[name],
                    "value": theta[i],
                    "fuel_g": float("nan"),
                    "fuel_l_per_100km": combined_fuel,
                    "dfuel_g_per_unit": float("nan"),
                    "dfuel_l_per_100km_per_unit": combined_grad[i],
                    "elasticity": combined_grad[i] * theta[i] / combined_fuel,
                    "ipopt_status": "",
                }
            )
    ok = all(v.status == "ok" and held[k].ok for k, v in values.items())
    return {
        "table": pd.DataFrame(rows, columns=list(SENSITIVITY_COLUMNS)),
        "schedules": schedules,
        "values": values,
        "held": held,
        "space": space,
        "status": "ok" if ok else "failed",
        "wall_s": time.perf_counter() - start,
    }


#: Relative agreement the check asks of the envelope against the differences (issue 23).
FD_RTOL = 0.02


def fd_check_nlp(
    sens: dict,
    terms,
    soc_initial: float = 0.6,
    rel_step: float = 1e-3,
    models: dict | None = None,
    *,
    richardson: bool = False,
    loose: bool = False,
) -> pd.DataFrame:
    """Central finite differences of the held-design NLP against the envelope derivatives
    of :func:`sensitivities` [L/100 km per unit], one row per cycle and parameter.

    Each difference re-solves at theta +- rel_step theta_i tightly from the base solution
    with its kink sides (:meth:`HeldNLP.solve`); ``passed`` asks all of them at Ipopt's
    success status and agreement within :data:`FD_RTOL`. ``richardson`` adds the
    extrapolation (4 D(h) - D(2h)) / 3 from two more solves at +- 2h; ``loose`` adds the
    difference of cold solves at tol 1e-6 (:func:`cycle_value`, the check before the
    tight re-solves) for comparison. ``soc_initial`` and ``models`` serve ``loose``.
    """
    space, rows = sens["space"], []
    theta = space.reference
    models = {} if models is None else models
    for term in terms:
        nlp = sens["held"][term.name]
        envelope_all = nlp.gradient_l_per_100km

        def central(i, step, solver):
            shift = np.zeros(space.size)
            shift[i] = step
            plus, minus = solver(theta + shift), solver(theta - shift)
            return (plus[0] - minus[0]) / (2.0 * step), plus[1:], minus[1:]

        def tight(point):
            out = nlp.solve(point)
            return out["objective_l_per_100km"], out["status"], out["iterations"], out["tol"]

        def cold(point):
            out = cycle_value(space, term, sens["schedules"][term.name], point, soc_initial, models)
            return out.objective_l_per_100km, out.ipopt_status, out.iterations, 1e-6

        for i, name in enumerate(space.fields):
            h = rel_step * theta[i]
            fd, plus, minus = central(i, h, tight)
            envelope = envelope_all[i]
            statuses = [plus[0], minus[0]]
            row = {
                "cycle": term.name,
                "parameter": name,
                "value": theta[i],
                "envelope": envelope,
                "finite_difference": fd,
                "elasticity": envelope * theta[i] / nlp.objective_l_per_100km,
                "relative_error": abs(envelope - fd) / max(abs(fd), 1e-300),
                "ipopt_base": nlp.tight["status"],
                "ipopt_plus": plus[0],
                "ipopt_minus": minus[0],
                "iterations_plus_minus": f"{plus[1]}/{minus[1]}",
                "tol_base": nlp.tight["tol"],
                "tol_plus_minus": f"{plus[2]:.0e}/{minus[2]:.0e}",
            }
            if richardson:
                fd2, plus2, minus2 = central(i, 2.0 * h, tight)
                extrapolated = (4.0 * fd - fd2) / 3.0
                statuses += [plus2[0], minus2[0]]
                row["finite_difference_2h"] = fd2
                row["richardson"] = extrapolated
                row["relative_error_richardson"] = abs(envelope - extrapolated) / max(
                    abs(extrapolated), 1e-300
                )
            if loose:
                fd_loose, plus_l, minus_l = central(i, h, cold)
                row["finite_difference_loose"] = fd_loose
                row["relative_error_loose"] = abs(nlp.base.gradient_l_per_100km[i] - fd_loose) / (
                    max(abs(fd_loose), 1e-300)
                )
                row["ipopt_loose"] = f"{plus_l[0]}/{minus_l[0]}"
            success = all(s == "Solve_Succeeded" for s in statuses) and nlp.ok
            row["status"] = "ok" if success else "failed"
            row["passed"] = bool(success and row["relative_error"] <= FD_RTOL)
            rows.append(row)
    return pd.DataFrame(rows)


def dp_fuel_l_per_100km(space: DesignSpace, term, point, soc_initial, dp_options, cache=None):
    """DP's fuel [L/100 km] at design ``point`` on ``term``'s cycle; ``cache`` (a dict,
    optional) keeps each design's value by (cycle, design, grid)."""
    key = (term.name, tuple(float(v) for v in point), tuple(sorted(dp_options.items())))
    if cache is not None and key in cache:
        return cache[key]
    dp = run_strategy("dp", space.params(point), term.cycle, soc_initial, **dp_options)
    value = dp.summary["fuel_l_per_100km"] if dp.ok else float("nan")
    if cache is not None:
        cache[key] = value
    return value


def fd_check_dp(
    sens: dict,
    terms,
    soc_initial: float = 0.6,
    rel_step: float = 0.03,
    dp_options: dict | None = None,
    *,
    noise_dp_options: dict | None = None,
    cache: dict | None = None,
) -> pd.DataFrame:
    """Finite differences of DP's fuel [L/100 km per unit] (a fresh DP at each perturbed
    design) and whether their sign agrees with the envelope derivative. Central where
    both perturbed designs pass the lever screen, one-sided into the screen otherwise (the
    paper's design sits on its edge N_en = n_min).

    With ``noise_dp_options`` (another grid, a finer one to read the grid's error
    against), DP's grid noise on the difference is estimated per cycle as
    2 |F(grid) - F(other grid)| / width at the base design: the distance reads the error of
    each fuel, and two such errors over the difference's width bound its noise.
    ``sign_tested`` is where |difference| exceeds that noise; ``cache`` (a dict) keeps DP's
    fuels between calls.
    """
    space, rows = sens["space"], []
    theta = space.reference
    dp_options = {"soc_grid": 601, "ratio_grid": 101} if dp_options is None else dp_options
    cache = {} if cache is None else cache

    def fuel(point, term, options=dp_options):
        return dp_fuel_l_per_100km(space, term, point, soc_initial, options, cache)

    for term in terms:
        nlp = sens["held"][term.name]
        error = float("nan")
        if noise_dp_options is not None:
            error = abs(fuel(theta, term) - fuel(theta, term, noise_dp_options))
        for i, name in enumerate(space.fields):
            h = rel_step * theta[i]
            ends = []
            for sign in (1.0, -1.0):
                point = theta.copy()
                point[i] += sign * h
                ok = kinematics.design_feasibility(space.params(point).design)[0]
                ends.append(point if ok else theta.copy())
            width = ends[0][i] - ends[1][i]
            fd = (fuel(ends[0], term) - fuel(ends[1], term)) / width
            envelope = nlp.gradient_l_per_100km[i]
            noise = 2.0 * error / width
            rows.append(
                {
                    "cycle": term.name,
                    "parameter": name,
                    "value": theta[i],
                    "envelope": envelope,
                    "dp_finite_difference": fd,
                    "dp_noise": noise,
                    "kind": "central" if width > 1.5 * h else "one-sided",
                    "elasticity": envelope * theta[i] / nlp.objective_l_per_100km,
                    "sign_agrees": bool(np.sign(fd) == np.sign(envelope)),
                    "sign_tested": bool(abs(fd) > noise) if np.isfinite(noise) else True,
                }
            )
    return pd.DataFrame(rows)


#: Kink test of :func:`kink_verdict`. On a smooth value function the right and left
#: differences part by f'' h, so their gap shrinks with the step (to 0.3 of itself from
#: 1e-3 to 3e-4); across a corner it stays. A kink: every solve at Ipopt's success, the
#: gap at both steps above KINK_GAP (relative to the larger side) and the smaller step's
#: gap at least KINK_GAP_KEPT of the larger step's.
KINK_GAP = 0.02
KINK_GAP_KEPT = 0.65


def _extrapolated(h1, d1, h2, d2):
    """A one-sided difference extrapolated to step 0, linear in the step."""
    return (h1 * d2 - h2 * d1) / (h1 - h2)


def kink_verdict(steps: pd.DataFrame) -> pd.DataFrame:
    """Per parameter and pair of consecutive steps of a step study (rows of ``parameter``,
    ``rel_step``, ``right_difference``, ``left_difference``, ``envelope``, ``ipopt_plus``,
    ``ipopt_minus``, ``design``, ``cycle``), largest pair first: the right and left
    differences at each, the right-left gap, whether the pair sees a corner
    (:data:`KINK_GAP`, :data:`KINK_GAP_KEPT`: a corner at the design, or one nearer to it
    than the smaller step, which only a smaller pair tells apart), the envelope against
    the one-sided difference (smaller step, and extrapolated to step 0) on the side it
    matches, and against the smaller step's central difference."""

    def rel(a, b):
        return abs(a - b) / max(abs(a), abs(b), 1e-300)

    rows = []
    for field, all_steps in steps.groupby("parameter", sort=False):
        all_steps = all_steps.sort_values("rel_step", ascending=False)
        for j in range(len(all_steps) - 1):
            g = all_steps.iloc[j : j + 2]
            large, small = g.iloc[0], g.iloc[1]
            ok = bool(
                (
                    (g["ipopt_plus"] == "Solve_Succeeded") & (g["ipopt_minus"] == "Solve_Succeeded")
                ).all()
            )
            gap_small = rel(small["right_difference"], small["left_difference"])
            gap_large = rel(large["right_difference"], large["left_difference"])
            env = small["envelope"]
            sides = {}
            for side in ("right", "left"):
                d_s, d_l = small[f"{side}_difference"], large[f"{side}_difference"]
                d0 = _extrapolated(large["rel_step"], d_l, small["rel_step"], d_s)
                sides[side] = (d_s, d_l, d0, abs(env - d_s) / abs(d_s), abs(env - d0) / abs(d0))
            side = min(sides, key=lambda k: sides[k][3])
            kink = (
                ok
                and min(gap_small, gap_large) > KINK_GAP
                and gap_small >= KINK_GAP_KEPT * gap_large
            )
            rows.append(
                {
                    "design": small["design"],
                    "cycle": small["cycle"],
                    "parameter": field,
                    "steps": f"{large['rel_step']:g}/{small['rel_step']:g}",
                    "envelope": env,
                    **{
                        f"{k}_{s}": sides[k][j]
                        for k in ("right", "left")
                        for j, s in ((1, "large"), (0, "small"), (2, "extrapolated"))
                    },
                    "central_small": 0.5 * (small["right_difference"] + small["left_difference"]),
                    "envelope_vs_central_small": abs(
                        env - 0.5 * (small["right_difference"] + small["left_difference"])
                    )
                    / abs(0.5 * (small["right_difference"] + small["left_difference"])),
                    "gap_large": gap_large,
                    "gap_small": gap_small,
                    "all_success": ok,
                    "verdict": "kink"
                    if kink
                    else ("smooth" if gap_small <= KINK_GAP else "unresolved"),
                    "envelope_side": side,
                    "envelope_vs_side_small": sides[side][3],
                    "envelope_vs_side_extrapolated": sides[side][4],
                }
            )
    return pd.DataFrame(rows)
