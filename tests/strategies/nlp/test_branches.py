"""The model's branches with a fixed side: the recorder, the sign pattern, the flips."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.strategies import nlp
from psfhv_opt.strategies.nlp.branches import KinkLayout, Kinks, kinks_to_flip
from psfhv_opt.strategies.nlp.recorder import BranchRecorder
from psfhv_opt.strategies.nlp.modes import model_functions

NO_DESIGN = ca.DM(0, 1)


def test_recorder_signs_only_decision_dependent_branches():
    x, c = ca.SX.sym("x"), ca.SX.sym("c")
    recorder = BranchRecorder(x)
    value = recorder.abs(x - 1.0) + recorder.abs(c) + recorder.fmax(x, 2.0) + recorder.fmin(c, 1)
    assert len(recorder.signs) == 2  # |x - 1| and fmax(x, 2); the branches of c stay exact
    f = ca.Function("f", [x, c, ca.vertcat(*recorder.signs)], [value])
    # With the signs of the point the formula equals the exact one.
    for xv, cv in ((3.0, -2.0), (0.5, 0.3), (1.5, 4.0)):
        signs = [np.sign(xv - 1.0), np.sign(xv - 2.0)]
        exact = abs(xv - 1.0) + abs(cv) + max(xv, 2.0) + min(cv, 1.0)
        assert float(f(xv, cv, signs)) == pytest.approx(exact, rel=1e-15)


def test_sign_fixed_model_equals_the_exact_model_on_its_branch(params):
    # With each kink's sign read from the exact model at a point, the sign-fixed step
    # function must give the exact model's values there (only the derivatives differ).
    exact = model_functions(params)
    fixed = model_functions(params, fix_branches=True)
    assert exact["on"].n_kinks == exact["off"].n_kinks == 0
    assert fixed["on"].n_kinks > 0 and fixed["off"].n_kinks > 0
    n_en, _ = kinematics.mode_points(params.design.k1, params.design.k2, params.design.k3)
    rng = np.random.default_rng(6)
    for _ in range(40):
        mode = "on" if rng.integers(0, 2) else "off"
        point = [
            rng.uniform(0.2, 0.9),
            rng.uniform(n_en + 0.05, params.design.n_max),
            rng.uniform(0.0, 1.0),
            rng.uniform(5.0, 80.0),
            rng.uniform(-300.0, 300.0),
        ]
        signs = np.ones(fixed[mode].n_kinks)
        for i in range(signs.size):  # nested kinks: read in recording order
            arguments = np.array(fixed[mode].kinks(*point, NO_DESIGN, signs)[0]).ravel()
            signs[i] = 1.0 if arguments[i] >= 0 else -1.0
        want = exact[mode].node(*point, NO_DESIGN, ca.DM(0, 1))[:-1]
        got = fixed[mode].node(*point, NO_DESIGN, signs)[:-1]
        for value_exact, value_fixed in zip(want, got):
            assert float(value_fixed) == pytest.approx(float(value_exact), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize(
    "loss_model, kinks",
    [
        # Counted at commit ae2c57b, before the namespace was passed in (the recorder then
        # patched a shared namespace and read the caller's module name), plus one: the braking
        # split's "the engine node absorbs" branch, declared as ``select`` since (it was an
        # exact where, and the NLP stepped across it on US06). Held (carrier 2 at rest): the
        # on-kinks that do not depend on w_c2, |f2 w_e| = |f3 w_c3| and |f1 w_c2| = 0 are no
        # decision's. Release: the on-kinks.
        ("throughput", {"on": 7, "off": 3, "held": 5, "release": 7}),
        ("lumped", {"on": 4, "off": 1, "held": 4, "release": 4}),
    ],
)
def test_branches_the_nlp_sign_fixes_are_the_models_own(params, udds, loss_model, kinks):
    params = dataclasses.replace(
        params, transmission=dataclasses.replace(params.transmission, loss_model=loss_model)
    )
    models = model_functions(params, fix_branches=True)
    assert {mode: model.n_kinks for mode, model in models.items()} == kinks
    # Which they are, in the order the model evaluates them; the clamps of map inputs
    # (engine speed, N, T_e to [T_motoring, T_wot], SOC >= 0) are not among them.
    d = params.design
    soc, ratio, regen, omega_c3 = 0.6, 1.2, 0.7, 40.0
    omega_c2 = float(pt.omega_c2_rad_s_from_soc(params, soc))
    f1, f2, f3 = kinematics.lever_coefficients(d.k1, d.k2, d.k3, ratio)
    f2_omega_e = f3 * omega_c3 - f1 * omega_c2
    _, omega_r = kinematics.sun_ring_speeds(d.k1, d.k2, f2_omega_e / f2, omega_c2)
    torque_c3 = 150.0  # driving: the braking branch sits on its driving side
    on = np.array(
        models["on"].kinks(
            soc**0.5, ratio, regen, omega_c3, torque_c3, NO_DESIGN, np.ones(kinks["on"])
        )[0]
    ).ravel()
    if loss_model == "throughput":
        # |f2| (coupling), |f2 w_e|, |f1 w_c2|, |N w_r|, the engine absorbs (select), the
        # braking fmax, |tau|
        np.testing.assert_allclose(
            on[[0, 1, 2, 3, 6]], [f2, f2_omega_e, f1 * omega_c2, ratio * omega_r, torque_c3 / f3]
        )
    else:  # |f2|, select, the braking fmax, |tau| (the lumped loss rests on |f3 w_c3|)
        np.testing.assert_allclose(on[[0, 3]], [f2, torque_c3 / f3])
    assert on[-2] > 0 and on[-3] > 0  # driving: the engine node absorbs, above the cut
    n_off = float(kinematics.cvt_ratio_for_engine_off(d.k1, d.k2, d.k3, omega_c3, omega_c2))
    _, omega_r_off = kinematics.sun_ring_speeds(d.k1, d.k2, 0.0, omega_c2)
    off = np.array(
        models["off"].kinks(
            soc**0.5, ratio, regen, omega_c3, -torque_c3, NO_DESIGN, np.ones(kinks["off"])
        )[0]
    ).ravel()
    want_off = [regen * -torque_c3 / f3]  # |tau| of the flywheel's share
    if loss_model == "throughput":
        want_off = [
            kinematics.lever_f1(d.k1, d.k2, d.k3, n_off) * omega_c2,
            n_off * omega_r_off,
        ] + want_off
    np.testing.assert_allclose(off, want_off)
    # On full UDDS every step carries its own mode's kinks, and only those.
    demand = pt.cycle_demand(params, udds)
    on_steps = demand.pwr_wheel_w > 5e3
    tr = nlp.build_transcription(params, on_steps, "euler")
    for mode, steps in (("on", on_steps.sum()), ("off", (~on_steps).sum())):
        rows = tr.rows[f"branch_{mode}"]
        assert rows.stop - rows.start == kinks[mode] * steps


def test_only_active_rows_pushed_across_are_flipped():
    kinks = Kinks(
        signs=np.ones((2, 3)),
        scale=np.ones(2),
        active=np.array([[True, True, False], [True, True, True]]),
    )
    g = np.array([[0.0, 0.0, 0.0], [0.5, 1e-9, 0.0]])
    lam = np.array([[-1.0, 1.0, -1.0], [-1.0, -1.0, -1e-9]])
    # Row (0,0): active, pushed -> flip; (0,1): pulled back; (0,2): not imposed;
    # (1,0): not at zero; (1,1): at zero and pushed; (1,2): multiplier below the threshold.
    np.testing.assert_array_equal(
        kinks_to_flip(kinks, g, lam), [[True, False, False], [False, True, False]]
    )


def test_kink_layout_places_each_modes_parameters_where_its_symbols_read_them():
    # Modes without steps or without kinks get no entries; the numbers a pattern packs
    # are the values its symbols take, sign (kink i, step k) at column k.
    layout = KinkLayout(
        {"on": 2, "off": 1, "held": 3, "release": 0},
        {"on": 3, "off": 2, "held": 0, "release": 4},
        offset=5,
    )
    assert layout.modes == ("on", "off")
    assert layout.size == 2 * 4 + 1 * 3
    assert layout.slice("on") == slice(5, 13) and layout.slice("off") == slice(13, 16)
    with pytest.raises(KeyError):
        layout.slice("held")
    p = ca.MX.sym("p", 5 + layout.size)
    signs, scales = layout.symbols(p)
    assert signs["held"].shape == (3, 0) and signs["release"].shape == (0, 4)
    patterns = {
        "on": Kinks(
            np.array([[1.0, -1.0, 1.0], [-1.0, -1.0, 1.0]]),
            np.array([2.0, 3.0]),
            np.ones((2, 3), bool),
        ),
        "off": Kinks(np.array([[-1.0, 1.0]]), np.array([7.0]), np.ones((1, 2), bool)),
    }
    values = np.zeros(5 + layout.size)
    for m, kinks in patterns.items():
        values[layout.slice(m)] = kinks.parameters()
    read = ca.Function("read", [p], [signs["on"], scales["on"], signs["off"], scales["off"]])
    got = [np.array(v) for v in read(values)]
    np.testing.assert_array_equal(got[0], patterns["on"].signs)
    np.testing.assert_array_equal(got[1].ravel(), patterns["on"].scale)
    np.testing.assert_array_equal(got[2], patterns["off"].signs)
    np.testing.assert_array_equal(got[3].ravel(), patterns["off"].scale)
