"""Fuel sensitivities to the design: dFuel/dtheta per cycle and combined, by the envelope
theorem on the NLP at a fixed design and schedule, and their checks by finite differences.

At a design theta the NLP on DP's schedule is solved with the design as variables held
by equal bounds. At its solution the derivative of the optimal fuel in theta is the
Lagrangian's derivative, which Ipopt returns as the multipliers of those bounds:
dF*/dtheta = -lam_x (the schedule and the kink sides held; envelope theorem). Units:
g per unit of the parameter, L/100 km per unit, and the elasticity (theta/F) dF/dtheta.
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from psfhv_opt import kinematics
from psfhv_opt.params import PSFHV
from psfhv_opt.strategies import run_strategy
from psfhv_opt.codesign.problem import CodesignProblem, CycleTerm, RoundSettings
from psfhv_opt.codesign.space import DESIGN_FIELDS, UNITS, DesignSpace, design_values

__all__ = [
    "sensitivity_space",
    "cycle_value",
    "sensitivities",
    "fd_check_nlp",
    "fd_check_dp",
    "SENSITIVITY_COLUMNS",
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
    ``values`` (per cycle RoundResult) and the wall time.
    """
    start = time.perf_counter()
    space = sensitivity_space(params, fields)
    theta = space.reference
    dp_options = {"soc_grid": 601, "ratio_grid": 101} if dp_options is None else dp_options
    schedules = dict(schedules or {})
    models = {} if models is None else models
    rows, values = [], {}
    combined_fuel, combined_grad = 0.0, np.zeros(space.size)
    total_weight = sum(t.weight for t in terms)
    for term in terms:
        if term.name not in schedules:
            schedules[term.name] = run_strategy("dp", params, term.cycle, soc_initial, **dp_options)
        value = cycle_value(space, term, schedules[term.name], theta, soc_initial, models)
        values[term.name] = value
        fuel_l = value.objective_l_per_100km
        fuel_g = (
            value.results[term.name].summary["fuel_g"]
            if term.name in value.results
            else float("nan")
        )
        grad_l = value.gradient_l_per_100km
        grams_per_l100 = fuel_g / fuel_l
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
                }
            )
    return {
        "table": pd.DataFrame(rows, columns=list(SENSITIVITY_COLUMNS)),
        "schedules": schedules,
        "values": values,
        "space": space,
        "status": "ok" if all(v.status == "ok" for v in values.values()) else "failed",
        "wall_s": time.perf_counter() - start,
    }


def fd_check_nlp(
    sens: dict, terms, soc_initial: float = 0.6, rel_step: float = 1e-3, models: dict | None = None
) -> pd.DataFrame:
    """Central finite differences of the fixed-schedule NLP against the envelope
    derivatives of :func:`sensitivities`: one row per cycle and parameter with both
    derivatives [L/100 km per unit] and their relative difference."""
    space, rows = sens["space"], []
    theta = space.reference
    models = {} if models is None else models
    for term in terms:
        schedule = sens["schedules"][term.name]
        value = sens["values"][term.name]
        for i, name in enumerate(space.fields):
            h = rel_step * theta[i]
            step = np.zeros(space.size)
            step[i] = h
            plus = cycle_value(space, term, schedule, theta + step, soc_initial, models)
            minus = cycle_value(space, term, schedule, theta - step, soc_initial, models)
            fd = (plus.objective_l_per_100km - minus.objective_l_per_100km) / (2.0 * h)
            envelope = value.gradient_l_per_100km[i]
            rows.append(
                {
                    "cycle": term.name,
                    "parameter": name,
                    "envelope": envelope,
                    "finite_difference": fd,
                    "elasticity": envelope * theta[i] / value.objective_l_per_100km,
                    "relative_error": abs(envelope - fd) / max(abs(fd), 1e-300),
                    "status": "ok" if plus.status == minus.status == "ok" else "failed",
                }
            )
    return pd.DataFrame(rows)


def fd_check_dp(
    sens: dict,
    terms,
    soc_initial: float = 0.6,
    rel_step: float = 0.03,
    dp_options: dict | None = None,
) -> pd.DataFrame:
    """Finite differences of DP's fuel [L/100 km per unit] (a fresh DP at each perturbed
    design) and whether their sign agrees with the envelope derivative. Central where
    both perturbed designs pass the lever screen, one-sided into the screen otherwise (the
    paper's design sits on its edge N_en = n_min)."""
    space, rows = sens["space"], []
    theta = space.reference
    dp_options = {"soc_grid": 601, "ratio_grid": 101} if dp_options is None else dp_options
    fuel_at = {}

    def fuel(point, term):
        key = (term.name, tuple(point))
        if key not in fuel_at:
            dp = run_strategy("dp", space.params(point), term.cycle, soc_initial, **dp_options)
            fuel_at[key] = dp.summary["fuel_l_per_100km"]
        return fuel_at[key]

    for term in terms:
        value = sens["values"][term.name]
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
            envelope = value.gradient_l_per_100km[i]
            rows.append(
                {
                    "cycle": term.name,
                    "parameter": name,
                    "envelope": envelope,
                    "dp_finite_difference": fd,
                    "kind": "central" if width > 1.5 * h else "one-sided",
                    "elasticity": envelope * theta[i] / value.objective_l_per_100km,
                    "sign_agrees": bool(np.sign(fd) == np.sign(envelope)),
                }
            )
    return pd.DataFrame(rows)
