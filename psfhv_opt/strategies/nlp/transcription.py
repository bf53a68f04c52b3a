"""The transcription of one drive cycle on a fixed schedule: decision variables,
objective, dynamics, path rows and kink rows, as one CasADi MX graph around the mapped
SX step functions of each mode (:mod:`~.modes`); its bounds and initial guess.

:func:`cycle_graph` builds the expressions of one cycle from a block of decision
variables; :func:`build_transcription` wraps one cycle into a solvable NLP (cached by
design, schedule and method). The co-design NLP (:mod:`psfhv_opt.codesign`) stacks
several cycle graphs that share the design variables.
"""

from __future__ import annotations

import functools
import time
import types
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.params import PSFHV
from psfhv_opt.strategies.nlp.branches import KinkLayout
from psfhv_opt.strategies.nlp.collocation import METHODS, collocation_weights, discretise, layout
from psfhv_opt.strategies.nlp.modes import (
    MODE_SPECS,
    MODES,
    TORQUE_SCALE_NM,
    model_functions,
    schedule_modes,
)

__all__ = [
    "Transcription",
    "build_transcription",
    "cycle_graph",
    "bounds",
    "initial_guess",
    "DEFECT_SCALE",
    "NLP_MARGINS",
    "SOC_FLOOR",
]

# SOC defects are written in kJ of flywheel energy, so that Ipopt's constraint tolerance
# means a fraction of a joule per step instead of 1e-4 of a full flywheel.
DEFECT_SCALE = 1e-3
#: The margins [rad/s, -, N m, -, 1/s] that keep the NLP inside the limits the Euler replay
#: checks exactly (the defaults of ``nlp.solve``; the co-design NLP uses them too).
NLP_MARGINS = types.MappingProxyType(
    {"omega_e_rad_s": 0.01, "ratio": 1e-5, "torque_nm": 0.01, "soc": 1e-6, "shift_per_s": 1e-3}
)
#: Lowest SOC [-] a free step may reach where the schedule's trajectory runs below the SOC
#: margin (``bounds(soc_schedule=...)``): 0.01 J, ten times the replay's SOC tolerance
#: (1e-9), so that the open-loop replay of the solution stays at or above 0.
SOC_FLOOR = 1e-8


@dataclass
class Transcription:
    """A built NLP for one design, on/off schedule and method; solved many times.

    The cycle demand, the step lengths and the kink signs are NLP parameters; the bounds
    (SOC at both ends, which kink rows hold) are passed at solve time.
    """

    params: PSFHV
    n_steps: int
    method: str
    degree: int
    nlp: dict
    slices: dict
    n_x: int
    n_g: int
    rows: dict
    build_s: float
    solvers: dict
    engine_on: np.ndarray  # (n,) bool
    index: dict  # mode -> step indices of that mode
    n_kinks: dict  # mode -> kinks per step
    kinks_numeric: dict  # mode -> kink arguments and gradients, mapped over its steps
    kink_layout: KinkLayout  # where the kink parameters sit in p
    modes: np.ndarray = None  # (n,) mode name per step
    design_values: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def solver(
        self, ipopt_options: dict, verbose: bool = False, expand: bool = False
    ) -> ca.Function:
        """The Ipopt solver for these options, created on first use and kept.

        ``expand`` turns the MX graph into SX before the derivatives are generated: on full
        UDDS creation then takes ~2.4 s instead of ~0.3 s, and iterations about half as
        long, so it pays off from the second solve of the same instance on.
        """
        key = (tuple(sorted(ipopt_options.items())), bool(verbose), bool(expand))
        if key not in self.solvers:
            start = time.perf_counter()
            self.solvers[key] = ca.nlpsol(
                "psfhv_nlp",
                "ipopt",
                self.nlp,
                {
                    "print_time": bool(verbose),
                    "error_on_fail": False,
                    "expand": bool(expand),
                    "ipopt": {"sb": "yes", "print_level": 5 if verbose else 0, **ipopt_options},
                },
            )
            self.build_s += time.perf_counter() - start
        return self.solvers[key]


def build_transcription(
    params: PSFHV,
    engine_on,
    method: str = "euler",
    degree: int = 3,
    abs_epsilon: float | None = None,
    margin_speed: float = 1.0,
    fix_branches: bool = True,
) -> Transcription:
    """Build (and cache by design, schedule and method) the collocated NLP.

    ``engine_on`` is the schedule, one entry per step: bools (engine on/off) or mode names
    of :data:`~psfhv_opt.strategies.nlp.modes.MODES`. Each mode's steps get their own
    mapped model, so each step carries only its mode's equations and rows. With
    ``fix_branches`` every kink of the model has a per-step sign (NLP parameter) and a
    row ``scale * sign * argument >= 0`` (``rows["branch_on"]``/``["branch_off"]``,
    kink-major within a step).
    """
    schedule = tuple(schedule_modes(engine_on).tolist())
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: allowed values are {', '.join(METHODS)}")
    at_end = sorted({m for m in schedule if MODE_SPECS[m].soc_at_end})
    if at_end and method != "euler":
        raise ValueError(
            f"schedule modes {at_end} need method = 'euler' (their steps are "
            f"evaluated at the SOC of their end); got {method!r}"
        )
    if len(schedule) < 1:
        raise ValueError("engine_on: the schedule needs at least one step")
    if not isinstance(degree, int) or not 2 <= degree <= 6:
        raise ValueError(f"degree = {degree!r}: allowed range is 2..6 (Radau points per step)")
    return _build(
        params,
        schedule,
        method,
        degree,
        abs_epsilon,
        margin_speed,
        bool(fix_branches) and not abs_epsilon,
    )


def cycle_graph(
    models: dict,
    modes: np.ndarray,
    method: str,
    degree: int,
    block,
    omega_c3,
    torque_c3,
    dt,
    signs: dict,
    kink_scale: dict,
    design,
    energy_kj,
    params: PSFHV,
    margin_speed: float,
) -> tuple:
    """The objective and rows of one cycle on a fixed schedule.

    ``block(name)`` returns the 1 x k row of a decision variable (:func:`layout`);
    ``omega_c3`` [rad/s], ``torque_c3`` [N m] and ``dt`` [s] are 1 x n rows; ``signs[m]``
    (kinks x steps of mode m) and ``kink_scale[m]`` the kink parameters; ``design`` the
    step functions' design input; ``energy_kj`` the flywheel's E_max [kJ] (the defect
    scale). Returns (fuel [g], rows ``[(name, expression)]`` in layout order).
    """
    n = int(np.size(modes))
    index = {m: np.flatnonzero(modes == m) for m in MODES}
    # Steps are evaluated mode by mode; this puts the concatenation (on, off) back in order.
    order = np.argsort(np.concatenate([index[m] for m in MODES]), kind="stable").tolist()
    # The state is the flywheel's speed fraction w = sqrt(SOC): the step functions take it,
    # the defects are written in SOC = w^2 (collocation.discretise).
    speed, ratio, dn = block("speed"), block("ratio"), block("dn")
    torque_nm = TORQUE_SCALE_NM * block("torque")
    regen = block("regen")
    speed_start, speed_end = speed[:, :n], speed[:, 1:]
    maps = {
        m: (
            models[m].point.map(index[m].size, "thread", 2),
            models[m].node.map(index[m].size, "thread", 2),
        )
        for m in MODES
        if index[m].size
    }

    def columns(row, m):
        return row[:, index[m].tolist()]

    def step_args(m):
        return (
            columns(ratio, m),
            columns(regen, m),
            columns(omega_c3, m),
            columns(torque_c3, m),
            design,
            signs[m],
        )

    def at(speed_row):
        """dSOC/dt and fuel rate (1 x n) at one state w per step."""
        rates, fuels = [], []
        for m in maps:
            rate, fuel = maps[m][0](columns(speed_row, m), *step_args(m))
            rates.append(rate)
            fuels.append(fuel)
        return ca.horzcat(*rates)[:, order], ca.horzcat(*fuels)[:, order]

    # --- objective and dynamics (collocated SOC, exact N integrator) ------------------
    nodes = {
        m: maps[m][1](
            columns(speed_end if MODE_SPECS[m].soc_at_end else speed_start, m), *step_args(m)
        )
        for m in maps
    }
    rate_start = ca.horzcat(*[nodes[m][0] for m in maps])[:, order]
    fuel_start = ca.horzcat(*[nodes[m][1] for m in maps])[:, order]
    if method == "euler":
        # steps whose flywheel brake takes the SOC to the held value within the step
        entry, target = np.zeros(n), np.zeros(n)
        for m in MODES:
            if MODE_SPECS[m].brake_entry:
                entry[index[m]], target[index[m]] = 1.0, MODE_SPECS[m].soc_held
        if entry.any():
            entry, target = ca.DM(entry).T, ca.DM(target).T
            rate_start = rate_start + entry * ((target - speed_start**2) / dt - rate_start)
    fuel_g, defects = discretise(
        method, degree, dt, speed_start, speed_end, block, at, rate_start, fuel_start
    )
    rows = [("defects", energy_kj * ca.vertcat(*defects))]
    if n > 1:
        rows.append(("shift", ratio[:, 1:] - ratio[:, :-1] - dt[:, :-1] * dn))

    # --- path constraints (at the start of each step, where simulate checks them) -----
    variables = {"torque": torque_nm, "ratio": ratio, "regen": regen}
    for m in nodes:
        path = list(nodes[m])[2:-1]
        rows.extend(
            MODE_SPECS[m].rows(
                path, lambda name, m=m: columns(variables[name], m), params, margin_speed
            )
        )
    for m in maps:
        if models[m].n_kinks:
            # sign * argument >= 0 keeps each kink on the side its sign selects.
            rows.append(
                (
                    f"branch_{m}",
                    signs[m] * nodes[m][-1] * ca.repmat(kink_scale[m], 1, index[m].size),
                )
            )
    return fuel_g, rows


def stack_rows(rows, offset: int = 0) -> tuple[list, dict]:
    """Vectorised rows and their slices by name, starting at row ``offset``."""
    g, slices, begin = [], {}, offset
    for name, expr in rows:
        g.append(ca.vec(expr))
        slices[name] = slice(begin, begin + int(expr.numel()))
        begin += int(expr.numel())
    return g, slices


@functools.lru_cache(maxsize=8)
def _build(
    params: PSFHV,
    schedule: tuple,
    method: str,
    degree: int,
    abs_epsilon: float | None,
    margin_speed: float,
    fix_branches: bool,
) -> Transcription:
    start = time.perf_counter()
    n = len(schedule)
    modes = np.array(schedule)
    index = {m: np.flatnonzero(modes == m) for m in MODES}
    models = model_functions(params, abs_epsilon, fix_branches)
    slices, n_x = layout(n, method, degree)

    # --- decision variables and parameters ---------------------------------------------
    x = ca.MX.sym("x", n_x)
    block = lambda name: x[slices[name]].T  # noqa: E731
    # Parameters: demand and step lengths, then the kink signs and row scales.
    kinks = KinkLayout(
        {m: models[m].n_kinks for m in MODES}, {m: int(index[m].size) for m in MODES}, offset=3 * n
    )
    p = ca.MX.sym("p", 3 * n + kinks.size)
    omega_c3, torque_c3, dt = (p[i * n : (i + 1) * n].T for i in range(3))
    signs, kink_scale = kinks.symbols(p)
    energy_kj = params.flywheel.energy_max_j * DEFECT_SCALE
    fuel_g, rows = cycle_graph(
        models,
        modes,
        method,
        degree,
        block,
        omega_c3,
        torque_c3,
        dt,
        signs,
        kink_scale,
        ca.DM(0, 1),
        energy_kj,
        params,
        margin_speed,
    )
    g, row_slices = stack_rows(rows)
    g_all = ca.vertcat(*g)

    # --- solver (built once per Ipopt option set; bounds and parameters at solve time) --
    # The graph stays MX around the mapped SX step functions: derivatives are mapped too,
    # so creating the solver costs little even for a full cycle.
    nlp = {"x": x, "p": p, "f": fuel_g, "g": g_all}
    kinks_numeric = {
        m: models[m].kinks.map(index[m].size) for m in MODES if index[m].size and models[m].n_kinks
    }
    engine_on = np.array([MODE_SPECS[m].engine_on for m in schedule], dtype=bool)
    return Transcription(
        params,
        n,
        method,
        degree,
        nlp,
        slices,
        n_x,
        int(g_all.numel()),
        row_slices,
        time.perf_counter() - start,
        {},
        engine_on,
        index,
        {m: models[m].n_kinks for m in MODES},
        kinks_numeric,
        kinks,
        modes,
    )


def bounds(
    tr,
    demand: pt.StepDemand,
    soc_initial: float,
    soc_final: float,
    margins: dict,
    offset: int = 0,
    n_x: int | None = None,
    n_g: int | None = None,
    lbx=None,
    ubx=None,
    lbg=None,
    ubg=None,
    soc_schedule=None,
):
    """lbx, ubx, lbg, ubg of one cycle's transcription (numbers, so the solver is not
    rebuilt). ``tr`` carries params, slices, modes, index and rows; with ``offset`` (the
    cycle's first variable) the cycle's entries are written into given arrays.
    ``soc_schedule`` (n + 1 values [-], optional) is the schedule's SOC at the step
    boundaries: the SOC margin is waived where that trajectory lies closer to empty."""
    params, s = tr.params, tr.slices
    design = params.design
    inf = np.inf
    if lbx is None:
        n_x = tr.n_x if n_x is None else n_x
        n_g = tr.n_g if n_g is None else n_g
        lbx, ubx = np.full(n_x, -inf), np.full(n_x, inf)
        lbg, ubg = np.zeros(n_g), np.zeros(n_g)
    at = lambda name: slice(s[name].start + offset, s[name].stop + offset)  # noqa: E731
    # SOC bounds, written as bounds of the speed fraction w = sqrt(SOC) at the end
    soc_lo, soc_hi = margins["soc"], 1.0 - margins["soc"]
    soc_lb, soc_ub = {}, {}
    for name in ("speed", "speed_mid", "speed_col"):
        if name in s:
            size = s[name].stop - s[name].start
            soc_lb[name], soc_ub[name] = np.full(size, soc_lo), np.full(size, soc_hi)
    lo, hi = soc_lb["speed"], soc_ub["speed"]
    entry = np.zeros(tr.n_steps + 1, dtype=bool)  # nodes a free step hands to a held one
    for m in MODES:
        spec, steps = MODE_SPECS[m], tr.index[m]
        if spec.soc_start is not None and steps.size:
            lo[steps] = hi[steps] = spec.soc_start
        if spec.soc_held is None or not steps.size:
            continue
        held = spec.soc_held
        # the SOC at the end of the mode's steps and at their inner points; at their start
        # too, unless the flywheel brake may take it there within the step (Euler)
        if spec.brake_entry and tr.method == "euler":
            fw = params.flywheel
            limit = (
                np.minimum(
                    fw.brake_energy_max_j,
                    fw.brake_power_max_w * np.asarray(demand.dt_s, dtype=float)[steps],
                )
                / fw.energy_max_j
            )
            lo[steps] = held + soc_lo
            hi[steps] = np.minimum(hi[steps], held + limit)
            entry[steps] = True
            nodes = steps + 1
        else:
            nodes = np.unique(np.concatenate([steps, steps + 1]))
        lo[nodes] = hi[nodes] = held
        entry[nodes] = False
        if "speed_mid" in s:
            soc_lb["speed_mid"][steps] = soc_ub["speed_mid"][steps] = held
        if "speed_col" in s:
            inner = (s["speed_col"].stop - s["speed_col"].start) // tr.n_steps
            cols = (steps[:, None] * inner + np.arange(inner)[None, :]).ravel()
            soc_lb["speed_col"][cols] = soc_ub["speed_col"][cols] = held
    if soc_schedule is not None:
        # The margin never excludes the schedule's own trajectory: where it runs closer to
        # an empty flywheel (DP's schedules come to rest through SOC 1e-7), the bound
        # there is SOC_FLOOR; a free step may hand a held one any SOC above it.
        close = np.asarray(soc_schedule, dtype=float) < lo
        lo[:] = np.where((lo < hi) & (close | entry), SOC_FLOOR, lo)
    lo[0] = hi[0] = soc_initial
    lo[-1] = hi[-1] = soc_final
    for name in soc_lb:
        lbx[at(name)] = np.sqrt(np.clip(soc_lb[name], 0.0, 1.0))
        ubx[at(name)] = np.sqrt(np.clip(soc_ub[name], 0.0, 1.0))
    braking = np.asarray(demand.torque_c3_nm, dtype=float) < 0
    standstill = np.asarray(demand.omega_c3_rad_s, dtype=float) <= 0
    for m in MODES:
        steps = tr.index[m]
        if not steps.size:
            continue
        for name, (lo, hi) in (
            MODE_SPECS[m].bounds(params, braking[steps], standstill[steps], margins).items()
        ):
            lbx[at(name)][steps] = lo
            ubx[at(name)][steps] = hi
    dn_max = max(design.dn_max_per_s - margins["shift_per_s"], 0.0)
    lbx[at("dn")], ubx[at("dn")] = -dn_max, dn_max

    rows = tr.rows
    for m in MODES:
        for name in MODE_SPECS[m].row_names:
            if name in rows:
                lbg[rows[name]], ubg[rows[name]] = MODE_SPECS[m].row_bounds(name, margins)
            if name.startswith("motoring") and name in rows:
                # A braking engine-on step holds the engine at or above its motoring torque
                # by the model's own branch (regeneration down to the fuel cut); the row
                # would repeat the torque tie there, identically active at the cut, which
                # broke Ipopt's constraint qualification (US06 at t = 445 s).
                sl = rows[name]
                lbg[sl.start : sl.stop][braking[tr.index[m]]] = -inf
        if f"branch_{m}" in rows:  # imposed per kink at solve time, from the sign pattern
            lbg[rows[f"branch_{m}"]], ubg[rows[f"branch_{m}"]] = -inf, inf
    return lbx, ubx, lbg, ubg


def initial_guess(
    tr, frame, regen: np.ndarray, soc_initial: float, soc_final: float, dt: np.ndarray, warm: bool
) -> np.ndarray:
    """x0 from the schedule's trajectory (warm) or from flat SOC and N_fn (cold)."""
    params, n, s = tr.params, tr.n_steps, tr.slices
    design = params.design
    on = tr.engine_on
    x0 = np.zeros(tr.n_x)
    if warm:
        soc = np.append(frame["soc"].to_numpy(float), frame["soc_end"].to_numpy(float)[-1])
        ratio = frame["n_ratio"].to_numpy(float)
        torque = np.where(on, frame["torque_e_nm"].to_numpy(float), 0.0)
    else:
        soc = np.linspace(soc_initial, soc_final, n + 1)
        _, n_fn = kinematics.mode_points(design.k1, design.k2, design.k3)
        ratio = np.full(n, np.clip(n_fn + 0.1, design.n_min, design.n_max))
        torque = np.where(on, 0.5 * params.engine.torque_max_nm, 0.0)
        regen = np.ones(n)
    soc = np.clip(soc, 0.0, 1.0)
    soc[0], soc[-1] = soc_initial, soc_final
    x0[s["speed"]] = np.sqrt(soc)
    x0[s["ratio"]] = np.clip(ratio, design.n_min, design.n_max)
    x0[s["dn"]] = np.clip(
        np.diff(x0[s["ratio"]]) / dt[:-1], -design.dn_max_per_s, design.dn_max_per_s
    )
    x0[s["torque"]] = torque / TORQUE_SCALE_NM
    x0[s["regen"]] = regen
    if "speed_mid" in s:
        x0[s["speed_mid"]] = np.sqrt(0.5 * (soc[:-1] + soc[1:]))
    if "speed_col" in s:
        tau, _, _ = collocation_weights(tr.degree)
        inner = tau[1:-1]
        x0[s["speed_col"]] = np.sqrt(
            soc[:-1, None] + np.outer(soc[1:] - soc[:-1], np.ones_like(inner)) * inner[None, :]
        ).ravel()
    return x0
