"""Design constraints as rows of the co-design NLP, written through the shared model.

* The lever screen (MODEL.md section 2): n_min <= N_en = k3/k2, N_en < N_fn (k1 < k2),
  N_fn = k3/k1 <= n_max; linear in the k's.
* Top speed and gradeability are steady force balances at wide-open throttle with the
  flywheel held at rest (SOC 0), as in :func:`psfhv_opt.performance.top_speed` and
  :func:`~psfhv_opt.performance.gradeability` ("steady"): a design reaches ``speed`` on
  ``grade`` iff some CVT ratio N gives an engine-on operating point of
  :func:`psfhv_opt.powertrain.evaluate_engine_on` (road demand at that speed, zero
  acceleration, w_c2 = 0) with the engine speed in [idle, max] and the engine torque at
  or below its WOT curve. N is one more NLP variable per point ("there exists N").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.backend import CasadiNamespace
from psfhv_opt.components import engine as engine_model
from psfhv_opt.params import PSFHV
from psfhv_opt.strategies.nlp.modes import (
    RATIO_ABOVE_N_EN,
    SPEED_SCALE_RAD_S,
    TORQUE_SCALE_NM,
    design_parameters,
)

__all__ = [
    "LEVER_MARGIN",
    "lever_rows",
    "SteadyPoint",
    "steady_rows",
    "steady_point_function",
    "steady_point_guess",
]

#: Lower bound of the lever-screen rows k3 - n_min k2 and n_max k1 - k3 [-]: above Ipopt's
#: constraint tolerance (1e-8), so that a returned design passes the exact screen of
#: :func:`psfhv_opt.kinematics.design_feasibility`. A start on the edge (the paper's
#: design: N_en = n_min) is moved inside by this much.
LEVER_MARGIN = 1e-7
_ORDER_MARGIN = 1e-3  # k2 - k1 >= this: the lever stays far from singular (f divide by k2 - k1)


def lever_rows(params: PSFHV, fields=("k1", "k2", "k3")):
    """Rows (expressions in the design of ``params``) and their lower bounds [-]:
    k3 - n_min k2 >= 0, n_max k1 - k3 >= 0, k2 - k1 >= 1e-3; only those that depend on one
    of the free ``fields`` (a row of fixed ratios is a number the start already passed)."""
    d = params.design
    rows = [
        ("lever_n_en", d.k3 - d.n_min * d.k2, LEVER_MARGIN, ("k2", "k3")),
        ("lever_n_fn", d.n_max * d.k1 - d.k3, LEVER_MARGIN, ("k1", "k3")),
        ("lever_order", d.k2 - d.k1, _ORDER_MARGIN, ("k1", "k2")),
    ]
    return [
        (name, expr, lower) for name, expr, lower, uses in rows if any(f in fields for f in uses)
    ]


@dataclass(frozen=True)
class SteadyPoint:
    """A steady operating point the design must reach: ``speed_kmh`` on ``grade_pct``."""

    name: str
    speed_kmh: float
    grade_pct: float

    @property
    def speed_mps(self) -> float:
        return self.speed_kmh / 3.6

    @property
    def grade_rad(self) -> float:
        return math.atan(self.grade_pct / 100.0)


def steady_rows(
    params: PSFHV, point: SteadyPoint, ratio, margin_speed_rad_s: float, margin_torque_nm: float, xp
):
    """The four rows of :func:`steady_point_function` at CVT ratio ``ratio`` [-] (numpy or
    CasADi, by ``xp``), each >= 0 where ``params`` holds ``point`` there."""
    d, eng = params.design, params.engine
    demand = pt.wheel_demand(params, point.speed_mps, 0.0, point.grade_rad, 1.0, xp=xp)
    omega_c3 = demand.omega_c3_rad_s
    torque_c3 = demand.torque_c3_nm
    # One point: a number, or a 1 x 1 CasADi expression when k_fd is a design variable.
    first = lambda v: v[0] if isinstance(v, (ca.SX, ca.MX)) else float(np.ravel(v)[0])  # noqa: E731
    omega_c3, torque_c3 = first(omega_c3), first(torque_c3)
    out = pt.evaluate_engine_on(params, omega_c3, torque_c3, 0.0, 0.0, ratio, xp=xp)
    _, f2, f3 = kinematics.lever_coefficients(d.k1, d.k2, d.k3, ratio, xp=xp)
    f2_omega_e = f3 * omega_c3  # f1 w_c2 = 0: the flywheel is held at rest
    torque_wot = engine_model.wot_torque_nm(eng, out["omega_e_rad_s"], xp=xp)
    return [
        ratio - d.k3 / d.k2 - RATIO_ABOVE_N_EN,
        (f2_omega_e - f2 * (eng.omega_idle_rad_s + margin_speed_rad_s)) / SPEED_SCALE_RAD_S,
        (f2 * (eng.omega_max_rad_s - margin_speed_rad_s) - f2_omega_e) / SPEED_SCALE_RAD_S,
        (torque_wot - out["torque_e_nm"] - margin_torque_nm) / TORQUE_SCALE_NM,
    ]


def steady_point_function(
    base: PSFHV,
    fields,
    point: SteadyPoint,
    margin_speed_rad_s: float = 1.0,
    margin_torque_nm: float = 0.5,
) -> ca.Function:
    """(N [-], design values) -> 4 rows, each >= 0 where the design holds ``point`` at N:
    N above N_en, engine speed above idle and below its maximum (product form, [100 rad/s]),
    WOT torque minus the needed engine torque minus the margin [100 N m]."""
    ratio = ca.SX.sym("n_ratio")
    design = ca.SX.sym("design", len(tuple(fields)))
    params = design_parameters(base, fields, [design[i] for i in range(design.numel())])
    rows = steady_rows(
        params, point, ratio, margin_speed_rad_s, margin_torque_nm, CasadiNamespace()
    )
    return ca.Function(f"steady_{point.name}", [ratio, design], [ca.vertcat(*rows)])


def steady_point_guess(params: PSFHV, point: SteadyPoint, n_points: int = 801) -> tuple:
    """The CVT ratio [-] with the largest smallest row at ``point`` on a numeric design, and
    that row value (>= 0 where the point is held)."""
    from psfhv_opt.backend import NUMPY

    d = params.design
    n_en = d.k3 / d.k2
    low = max(d.n_min, n_en + 2 * RATIO_ABOVE_N_EN)
    # Near N_en the engine speed f3 w_c3 / f2 varies fastest (steep grades): refine there.
    grid = np.unique(
        np.concatenate(
            [np.linspace(low, d.n_max, n_points), low + np.geomspace(1e-6, 0.3, n_points)]
        )
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        rows = np.vstack(
            [
                np.broadcast_to(r, grid.shape)
                for r in steady_rows(params, point, grid, 1.0, 0.5, NUMPY)
            ]
        )
    worst = np.nan_to_num(rows.min(axis=0), nan=-np.inf)
    best = int(np.argmax(worst))
    return float(grid[best]), float(worst[best])
