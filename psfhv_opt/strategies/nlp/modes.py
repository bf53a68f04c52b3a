"""The modes of an on/off schedule and what each contributes to the transcription.

A schedule assigns one mode to every step. Each mode (:class:`ModeSpec`) says

* which point of the shared backward model it evaluates (:func:`model_functions` builds
  one :class:`StepModel` per mode, mapped over that mode's steps only),
* which path rows its steps carry, with their bounds, and
* the bounds of the step variables (N, engine torque, regenerated share) on its steps.

Four modes exist: ``on`` (:func:`psfhv_opt.powertrain.evaluate_engine_on` at the step's
N), ``off`` (:func:`~psfhv_opt.powertrain.evaluate_engine_off`, N from the kinematics),
``release`` (engine on, a free flywheel started from rest: the step starts at SOC 0 and is
evaluated at half the flywheel speed of its end, the mean speed of a start at constant
torque, as the replay does; explicit Euler only) and ``held``
(:func:`~psfhv_opt.powertrain.evaluate_held`: engine on with the flywheel held at rest;
the SOC is 0 at the end of the step, and at its start too except with the explicit Euler
method, where a held step may start at SOC > 0 and the flywheel brake takes the SOC to 0
within the step, as in the replay; at standstill N = N_en and the engine idles). A
further mode is one more :class:`ModeSpec` in :data:`MODE_SPECS` and a name in
:data:`MODES`; the transcription loops over the modes.
"""

from __future__ import annotations

import types
from dataclasses import dataclass
from typing import Callable

import casadi as ca
import numpy as np

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.backend import CasadiNamespace
from psfhv_opt.components import engine as engine_model
from psfhv_opt.params import PSFHV, SYMBOLIC_DESIGN_PARAMETERS, with_design_values
from psfhv_opt.strategies.nlp.recorder import BranchRecorder

__all__ = [
    "MODES",
    "MODE_SPECS",
    "ModeSpec",
    "StepModel",
    "model_functions",
    "schedule_modes",
    "DESIGN_FIELDS",
    "design_parameters",
    "TORQUE_SCALE_NM",
    "SPEED_SCALE_RAD_S",
    "RATIO_ABOVE_N_EN",
    "TORQUE_TOL_ROW",
]

#: The modes of a schedule, in the order their equations and rows are laid out.
MODES = ("on", "off", "held", "release")
#: Design parameters that may enter the step functions as an input (co-design): those of
#: the registry that may be symbolic (:data:`psfhv_opt.params.SYMBOLIC_DESIGN_PARAMETERS`).
DESIGN_FIELDS = SYMBOLIC_DESIGN_PARAMETERS

TORQUE_SCALE_NM = 100.0  # torque variables and torque rows are in units of 100 N m
SPEED_SCALE_RAD_S = 100.0
# Engine-on N stays this far above N_en (f2 > 0). Small: creeping in the held mode needs
# N within 8e-4 of N_en at 0.1 km/h for the engine to reach idle (WLTC, t = 532 s), and
# the speed rows are in product form, well conditioned as f2 -> 0.
RATIO_ABOVE_N_EN = 1e-6
TORQUE_TOL_ROW = 1e-8  # [100 N m], below simulate's 1e-6 N m tolerance


def design_parameters(params: PSFHV, fields, symbols) -> PSFHV:
    """``params`` with the design ``fields`` (names of :data:`DESIGN_FIELDS`) replaced by
    ``symbols`` (CasADi, one per field); ``params`` itself when there are none."""
    fields = tuple(fields)
    unknown = sorted(set(fields) - set(DESIGN_FIELDS))
    if unknown:
        raise ValueError(f"design fields {unknown}: allowed are {list(DESIGN_FIELDS)}")
    if not fields:
        return params
    return with_design_values(
        params, {name: symbols[i] for i, name in enumerate(fields)}, symbolic=True
    )


@dataclass(frozen=True)
class StepModel:
    """The SX functions of one mode at one point of a step.

    Inputs of each: (w [-], N [-], regen [-], w_c3 [rad/s], T_c3 [N m], design, signs),
    w = sqrt(SOC) the flywheel's speed fraction;
    ``design`` holds the values of the transcription's design fields (empty for a fixed
    design); a mode ignores the variables it does not use (engine on: regen; engine off: N,
    which follows from the kinematics).
    """

    point: ca.Function  # -> (dSOC/dt [1/s], fuel rate [g/s])
    node: ca.Function  # -> (dSOC/dt, fuel rate, path outputs ..., kink arguments)
    kinks: ca.Function  # -> (kink arguments, their gradients in (w, N, regen), kink-major)
    n_kinks: int


@dataclass(frozen=True)
class ModeSpec:
    """One mode of a schedule.

    ``row_names`` are the names of its path rows, in the order ``rows`` returns them;
    ``outputs(params, xp, exact, soc, ratio, regen, omega_c3, torque_c3, omega_c2)``
    evaluates the shared model and returns (dSOC/dt [1/s], fuel rate [g/s], path outputs);
    ``rows(path_outputs, columns, params, margin_speed)`` gives the path rows ``[(name,
    expression)]`` of the mode's steps (``columns(name)`` is the 1 x m row of a step
    variable on them, torque in N m); ``row_bounds(name, margins)`` their (lower, upper);
    ``bounds(params, braking, standstill, margins)`` the (lower, upper) of N, torque
    [100 N m] and regen on the mode's steps (``braking``, ``standstill``: which of them
    brake, which stand still); ``soc_held`` [-], if not None, the SOC at the end of the
    mode's steps (and at their start, but for ``brake_entry`` with the Euler method:
    the step may start at any SOC the flywheel brake can stop, its rate -SOC_start / dt);
    ``soc_start`` [-], if not None, the SOC at the start of its steps; ``soc_at_end``: its
    step functions read the SOC at the end of the step (explicit Euler only).
    """

    name: str
    engine_on: bool
    row_names: tuple
    outputs: Callable
    rows: Callable
    row_bounds: Callable
    bounds: Callable
    soc_held: float | None = None
    brake_entry: bool = False
    soc_start: float | None = None
    soc_at_end: bool = False


# --- engine on ------------------------------------------------------------------------------


def _engine_path(params, exact, out, ratio, omega_c3, omega_c2, clip_speed=False):
    """Engine-on path outputs: engine torque, f2 w_e, f2, WOT and motoring torque."""
    design, eng = params.design, params.engine
    omega_e = out["omega_e_rad_s"]
    if clip_speed:
        # a decoupled idling engine (held, standstill) has no lever speed: read the maps
        # at the speed the model uses, within [idle, max]
        omega_e = exact.clip(omega_e, eng.omega_idle_rad_s, eng.omega_max_rad_s)
    # The speed limits in the lever's product form f2 w_e = f3 w_c3 - f1 w_c2 (Eq. 5):
    # well conditioned where f2 -> 0 (N -> N_en) and w_e blows up.
    f1, f2, f3 = kinematics.lever_coefficients(design.k1, design.k2, design.k3, ratio, xp=exact)
    return [
        out["torque_e_nm"],
        f3 * omega_c3 - f1 * omega_c2,
        f2,
        engine_model.wot_torque_nm(eng, omega_e, xp=exact),
        engine_model.motoring_torque_nm(eng, omega_e, xp=exact),
    ]


def _on_outputs(params, xp, exact, soc, ratio, regen, omega_c3, torque_c3, omega_c2):
    pwr_wheel = 0.0 * soc  # only the brake bookkeeping uses it; SOC and fuel do not
    out = pt.evaluate_engine_on(params, omega_c3, torque_c3, pwr_wheel, omega_c2, ratio, xp=xp)
    return (
        out["soc_rate_per_s"],
        out["fuel_rate_g_s"],
        _engine_path(params, exact, out, ratio, omega_c3, omega_c2),
    )


def _on_rows(path, columns, params, margin_speed):
    torque_model_nm, f2_omega_e, f2, torque_wot_nm, torque_motoring_nm = path
    eng = params.engine
    torque_on = columns("torque")
    return [
        ("tie_torque", (torque_on - torque_model_nm) / TORQUE_SCALE_NM),
        (
            "omega_e_lo",
            (f2_omega_e - f2 * (eng.omega_idle_rad_s + margin_speed)) / SPEED_SCALE_RAD_S,
        ),
        (
            "omega_e_hi",
            (f2 * (eng.omega_max_rad_s - margin_speed) - f2_omega_e) / SPEED_SCALE_RAD_S,
        ),
        ("wot", (torque_on - torque_wot_nm) / TORQUE_SCALE_NM),
        ("motoring", (torque_on - torque_motoring_nm) / TORQUE_SCALE_NM),
    ]


def _on_row_bounds(name, margins):
    if name in ("omega_e_lo", "omega_e_hi"):
        return 0.0, np.inf
    if name == "wot":
        return -np.inf, -margins["torque_nm"] / TORQUE_SCALE_NM
    if name == "motoring":
        # No margin here: braking with the engine on sits at the fuel-cut torque by design.
        return -TORQUE_TOL_ROW, np.inf
    return 0.0, 0.0


def _on_bounds(params, braking, standstill, margins):
    design = params.design
    # Engine on needs f2 > 0 (N above N_en), or the speed rows in product form flip sign.
    n_en, _ = kinematics.mode_points(design.k1, design.k2, design.k3)
    wot_peak = params.engine.torque_max_nm * 1.5 / TORQUE_SCALE_NM
    return {
        "ratio": (max(design.n_min, n_en + RATIO_ABOVE_N_EN), design.n_max),
        "torque": (-wot_peak, wot_peak),
        "regen": (1.0, 1.0),
    }


# --- engine off -----------------------------------------------------------------------------


def _off_outputs(params, xp, exact, soc, ratio, regen, omega_c3, torque_c3, omega_c2):
    pwr_wheel = 0.0 * soc
    out = pt.evaluate_engine_off(params, omega_c3, torque_c3, pwr_wheel, omega_c2, regen, xp=xp)
    return out["soc_rate_per_s"], out["fuel_rate_g_s"], [out["n_ratio"]]


def _off_rows(path, columns, params, margin_speed):
    return [("tie_ratio_off", columns("ratio") - path[0])]


def _off_row_bounds(name, margins):
    return 0.0, 0.0


def _off_bounds(params, braking, standstill, margins):
    design, m_ratio = params.design, margins["ratio"]
    return {
        "ratio": (design.n_min + m_ratio, design.n_max - m_ratio),
        "torque": (0.0, 0.0),
        "regen": (np.where(braking, 0.0, 1.0), 1.0),
    }


# --- engine on, flywheel held ---------------------------------------------------------------


def _held_outputs(params, xp, exact, soc, ratio, regen, omega_c3, torque_c3, omega_c2):
    # Carrier 2 is at rest whatever the SOC variable; the flywheel brake's rate on a step
    # entered from SOC > 0 is the transcription's (it needs dt).
    zero = 0.0 * soc
    out = pt.evaluate_held(params, omega_c3, torque_c3, zero, ratio, zero, 1.0, xp=xp)
    return (
        out["soc_rate_per_s"],
        out["fuel_rate_g_s"],
        _engine_path(params, exact, out, ratio, omega_c3, zero, clip_speed=True),
    )


def _held_rows(path, columns, params, margin_speed):
    return [(f"{name}_held", row) for name, row in _on_rows(path, columns, params, margin_speed)]


def _held_row_bounds(name, margins):
    return _on_row_bounds(name.removesuffix("_held"), margins)


def _held_bounds(params, braking, standstill, margins):
    bounds = _on_bounds(params, braking, standstill, margins)
    n_en, _ = kinematics.mode_points(params.design.k1, params.design.k2, params.design.k3)
    lo, hi = bounds["ratio"]
    # at standstill the engine is decoupled (N = N_en, f2 = 0) and idles
    bounds["ratio"] = (np.where(standstill, n_en, lo), np.where(standstill, n_en, hi))
    return bounds


# --- engine on, the flywheel released from rest ---------------------------------------------


def _release_outputs(params, xp, exact, soc, ratio, regen, omega_c3, torque_c3, omega_c2):
    # ``soc`` is the SOC at the end of the step and ``omega_c2`` its speed: a rotor started
    # from rest at constant torque turns at half of it on average (the replay's rule,
    # powertrain.omega_c2_from_rest_rad_s, written without dt).
    mean = 0.5 * omega_c2
    out = pt.evaluate_engine_on(params, omega_c3, torque_c3, 0.0 * soc, mean, ratio, xp=xp)
    return (
        out["soc_rate_per_s"],
        out["fuel_rate_g_s"],
        _engine_path(params, exact, out, ratio, omega_c3, mean),
    )


def _suffixed(suffix: str):
    rows = lambda path, columns, params, margin: [  # noqa: E731
        (f"{name}_{suffix}", row) for name, row in _on_rows(path, columns, params, margin)
    ]
    bounds = lambda name, margins: _on_row_bounds(name.removesuffix(f"_{suffix}"), margins)  # noqa: E731
    names = tuple(
        f"{name}_{suffix}" for name in ("tie_torque", "omega_e_lo", "omega_e_hi", "wot", "motoring")
    )
    return names, rows, bounds


#: Mode name -> its :class:`ModeSpec` (read-only).
MODE_SPECS = types.MappingProxyType(
    {
        "on": ModeSpec(
            "on",
            True,
            ("tie_torque", "omega_e_lo", "omega_e_hi", "wot", "motoring"),
            _on_outputs,
            _on_rows,
            _on_row_bounds,
            _on_bounds,
        ),
        "off": ModeSpec(
            "off", False, ("tie_ratio_off",), _off_outputs, _off_rows, _off_row_bounds, _off_bounds
        ),
        "held": ModeSpec(
            "held",
            True,
            tuple(
                f"{name}_held"
                for name in ("tie_torque", "omega_e_lo", "omega_e_hi", "wot", "motoring")
            ),
            _held_outputs,
            _held_rows,
            _held_row_bounds,
            _held_bounds,
            soc_held=0.0,
            brake_entry=True,
        ),
        "release": ModeSpec(
            "release",
            True,
            _suffixed("release")[0],
            _release_outputs,
            _suffixed("release")[1],
            _suffixed("release")[2],
            _on_bounds,
            soc_start=0.0,
            soc_at_end=True,
        ),
    }
)


def schedule_modes(engine_on, flywheel_held=None, from_rest=None) -> np.ndarray:
    """Mode names per step from an engine on/off schedule (bools; ``flywheel_held``, bools,
    marks the held steps, ``from_rest`` the engine-on steps that start a free flywheel
    from rest) or from mode names."""
    values = np.asarray(engine_on).ravel()
    if values.dtype.kind in "USO":
        bad = sorted(set(values.tolist()) - set(MODES))
        if bad:
            raise ValueError(f"schedule modes {bad}: allowed values are {', '.join(MODES)}")
        return values.astype(str)
    modes = np.where(values.astype(bool), "on", "off")
    if from_rest is not None:
        modes = np.where(
            np.asarray(from_rest, dtype=bool).ravel() & (modes == "on"), "release", modes
        )
    if flywheel_held is not None:
        modes = np.where(np.asarray(flywheel_held, dtype=bool).ravel(), "held", modes)
    return modes


def model_functions(
    params: PSFHV, abs_epsilon: float | None = None, fix_branches: bool = False, design_fields=()
) -> dict:
    """The :class:`StepModel` of every mode from the shared model, by mode name.

    Engine-on node outputs: dSOC/dt, fuel rate, engine torque [N m], f2 w_e [rad/s], f2 [-],
    WOT torque [N m], motoring torque [N m], kink arguments. Engine-off node outputs:
    dSOC/dt, fuel rate (0), kinematic N [-], kink arguments. With ``fix_branches`` the kinks
    are sign-fixed (:class:`~psfhv_opt.strategies.nlp.recorder.BranchRecorder`), otherwise
    there are none. ``design_fields`` (names of :data:`DESIGN_FIELDS`) become the
    functions' ``design`` input, through :meth:`psfhv_opt.params.PSFHV.symbolic`.
    """
    if abs_epsilon and fix_branches:
        raise ValueError(
            "abs_epsilon and fix_branches exclude each other: smooth |x| or "
            "sign-fixed |x|, not both"
        )
    speed, ratio, regen, omega_c3, torque_c3 = (
        ca.SX.sym(name) for name in ("speed", "n_ratio", "regen", "omega_c3", "torque_c3")
    )
    design = ca.SX.sym("design", len(tuple(design_fields)))
    evaluated = design_parameters(params, design_fields, [design[i] for i in range(design.numel())])
    decision = ca.vertcat(speed, ratio, regen)
    exact = CasadiNamespace()
    # The state is the flywheel's speed fraction w = sqrt(SOC): carrier 2 turns at w times
    # its speed at SOC 1, with no square root (smooth at an empty flywheel).
    omega_c2 = speed * pt.omega_c2_rad_s_from_soc(evaluated, 1.0, xp=exact)
    soc = speed**2
    models = {}
    for mode in MODES:
        recorder = BranchRecorder(decision) if fix_branches else None
        xp = recorder if recorder is not None else CasadiNamespace(abs_epsilon or None)
        rate, fuel, path_outputs = MODE_SPECS[mode].outputs(
            evaluated, xp, exact, soc, ratio, regen, omega_c3, torque_c3, omega_c2
        )
        outputs = [rate, fuel] + path_outputs
        signs, arguments = ca.SX.sym("signs", 0, 1), ca.SX(0, 1)
        if recorder is not None and recorder.signs:
            # Kinks that reach no output (e.g. inside the ``feasible`` flag) are dropped.
            every = ca.vertcat(*outputs)
            used = [i for i, s in enumerate(recorder.signs) if ca.depends_on(every, s)]
            unused = [s for i, s in enumerate(recorder.signs) if i not in used]
            kept = [recorder.arguments[i] for i in used]
            if unused:
                kept = ca.substitute(kept, unused, [ca.SX(1.0)] * len(unused))
            signs = ca.vertcat(*[recorder.signs[i] for i in used])
            arguments = ca.vertcat(*kept)
        inputs = [speed, ratio, regen, omega_c3, torque_c3, design, signs]
        models[mode] = StepModel(
            point=ca.Function(f"point_{mode}", inputs, [rate, fuel]),
            node=ca.Function(f"node_{mode}", inputs, outputs + [arguments]),
            kinks=ca.Function(
                f"kinks_{mode}", inputs, [arguments, ca.vec(ca.jacobian(arguments, decision).T)]
            ),
            n_kinks=int(arguments.numel()),
        )
    return models
