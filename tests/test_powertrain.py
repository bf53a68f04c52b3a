"""The shared backward model: backends agree, power balance closes, kinematics hold."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.backend import NUMPY, casadi_namespace
from psfhv_opt.params import PSFHV
from psfhv_opt.simulation import simulate

RNG = np.random.default_rng(7)
SINKS = (
    "pwr_loss_engine_w",
    "pwr_loss_pgs_w",
    "pwr_loss_cvt_w",
    "pwr_loss_fd_w",
    "pwr_brake_w",
    "pwr_aux_w",
    "pwr_wheel_w",
)


def residual(out):
    """fuel + flywheel output - every sink [W]; zero when the balance closes."""
    return out["pwr_fuel_w"] + out["pwr_fw_w"] - sum(out[k] for k in SINKS)


def random_inputs(params, udds, n):
    demand = pt.cycle_demand(params, udds)
    k = RNG.integers(0, demand.n_steps, n)
    soc = RNG.uniform(0.05, 1.0, n)
    return (
        demand.omega_c3_rad_s[k],
        demand.torque_c3_nm[k],
        demand.pwr_wheel_w[k],
        pt.omega_c2_rad_s_from_soc(params, soc),
        RNG.uniform(0.5, 2.5, n),
        RNG.uniform(0.0, 1.0, n),
    )


@pytest.mark.parametrize("loss_model", ["throughput", "lumped"])
def test_numpy_and_casadi_backends_agree(params, udds, loss_model):
    params = dataclasses.replace(
        params, transmission=dataclasses.replace(params.transmission, loss_model=loss_model)
    )
    w3, t3, pw, w2, n, r = (ca.SX.sym(s) for s in ("w3", "t3", "pw", "w2", "n", "r"))
    xp = casadi_namespace()
    on = pt.evaluate_engine_on(params, w3, t3, pw, w2, n, xp=xp)
    off = pt.evaluate_engine_off(params, w3, t3, pw, w2, r, xp=xp)
    keys = sorted(on)
    f_on = ca.Function("on", [w3, t3, pw, w2, n], [on[k] for k in keys])
    f_off = ca.Function("off", [w3, t3, pw, w2, r], [off[k] for k in keys])
    inputs = random_inputs(params, udds, 200)
    num_on = pt.evaluate_engine_on(params, *inputs[:5])
    num_off = pt.evaluate_engine_off(params, *inputs[:4], inputs[5])
    checked = 0
    for i in range(200):
        sym_on = f_on(*(x[i] for x in inputs[:5]))
        sym_off = f_off(*(x[i] for x in inputs[:4]), inputs[5][i])
        for key, a, b in zip(keys, sym_on, sym_off):
            for sym, num in ((a, num_on[key][i]), (b, num_off[key][i])):
                num = float(num)
                if abs(num) > 1e8:  # an infeasible candidate near N_en (f2 -> 0)
                    continue
                assert float(sym) == pytest.approx(num, rel=1e-9, abs=1e-9), key
                checked += 1
    assert checked > 200 * len(keys)


def test_power_balance_closes_for_every_candidate(params, udds):
    inputs = random_inputs(params, udds, 5000)
    on = pt.evaluate_engine_on(params, *inputs[:5])
    off = pt.evaluate_engine_off(params, *inputs[:4], inputs[5])
    for out in (on, off):
        ok = out["feasible"]
        assert ok.sum() > 100
        scale = np.abs(out["pwr_fuel_w"][ok]) + np.abs(out["pwr_wheel_w"][ok]) + 1.0
        assert np.max(np.abs(residual(out)[ok]) / scale) < 1e-12
        for key in (
            "pwr_loss_pgs_w",
            "pwr_loss_cvt_w",
            "pwr_loss_fd_w",
            "pwr_brake_w",
            "pwr_spin_w",
            "pwr_loss_engine_w",
        ):
            assert np.all(out[key][ok] >= -1e-9), key


def test_lossless_lever_gives_the_lever_torques(params):
    lossless = dataclasses.replace(
        params,
        transmission=dataclasses.replace(
            params.transmission,
            pgs_efficiency=1.0,
            cvt_efficiency_peak=1.0,
            cvt_efficiency_log_curvature=0.0,
        ),
        vehicle=dataclasses.replace(params.vehicle, aux_power_w=0.0, final_drive_efficiency=1.0),
    )
    d = lossless.design
    omega_c3, torque_c3, omega_c2 = 150.0, 120.0, 700.0
    N = np.linspace(0.9, 2.5, 30)
    out = pt.evaluate_engine_on(lossless, omega_c3, torque_c3, torque_c3 * omega_c3, omega_c2, N)
    f1, f2, f3 = kinematics.lever_coefficients(d.k1, d.k2, d.k3, N)
    tau = torque_c3 / f3
    np.testing.assert_allclose(out["torque_e_nm"], f2 * tau, rtol=1e-12)
    np.testing.assert_allclose(out["pwr_fw_w"], f1 * tau * omega_c2, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(
        out["omega_e_rad_s"], kinematics.engine_speed(d.k1, d.k2, d.k3, N, omega_c3, omega_c2)
    )
    np.testing.assert_allclose(
        out["pwr_engine_w"] + out["pwr_fw_w"], torque_c3 * omega_c3, rtol=1e-12
    )


def test_engine_off_holds_the_engine_and_fixes_n(params):
    d = params.design
    omega_c2 = float(pt.omega_c2_rad_s_from_soc(params, 0.6))
    out = pt.evaluate_engine_off(
        params, np.array([0.0, 60.0]), np.array([0.0, 80.0]), np.array([0.0, 4800.0]), omega_c2
    )
    n_en, n_fn = kinematics.mode_points(d.k1, d.k2, d.k3)
    assert out["n_ratio"][0] == pytest.approx(n_fn)
    assert out["pwr_fw_w"][0] == pytest.approx(params.vehicle.aux_power_w)
    assert np.all(out["fuel_rate_g_s"] == 0) and np.all(out["omega_e_rad_s"] == 0)
    f1, _, f3 = kinematics.lever_coefficients(d.k1, d.k2, d.k3, out["n_ratio"][1])
    assert f1 * omega_c2 == pytest.approx(f3 * 60.0)
    assert out["feasible"].all()
    # a flywheel at rest cannot drive a moving car
    out = pt.evaluate_engine_off(params, 60.0, 80.0, 4800.0, 0.0)
    assert not out["feasible"]


def test_engine_on_at_low_speed_with_spinning_flywheel_forces_recharge(params):
    """MODEL.md 4b: with f1 > 0 the engine would fall below idle, so only N > N_fn is feasible."""
    d = params.design
    demand = pt.wheel_demand(params, 3.0, 0.1, 0.0)
    omega_c2 = float(pt.omega_c2_rad_s_from_soc(params, 0.6))
    N = np.linspace(d.n_min, d.n_max, 401)
    out = pt.evaluate_engine_on(
        params, demand.omega_c3_rad_s, demand.torque_c3_nm, demand.pwr_wheel_w, omega_c2, N
    )
    _, n_fn = kinematics.mode_points(d.k1, d.k2, d.k3)
    assert out["feasible"].any()
    assert np.all(N[out["feasible"]] > n_fn)
    assert np.all(out["pwr_fw_w"][out["feasible"]] < 0)


def test_braking_splits_between_flywheel_and_friction_brake(params):
    demand = pt.wheel_demand(params, 15.0, -1.5, 0.0)
    omega_c2 = float(pt.omega_c2_rad_s_from_soc(params, 0.5))
    args = (demand.omega_c3_rad_s, demand.torque_c3_nm, demand.pwr_wheel_w, omega_c2)
    full = pt.evaluate_engine_off(params, *args, 1.0)
    none = pt.evaluate_engine_off(params, *args, 0.0)
    assert full["pwr_brake_w"] == pytest.approx(0.0, abs=1e-9)
    assert full["pwr_fw_w"] < 0  # the flywheel absorbs
    assert none["pwr_brake_w"] == pytest.approx(-float(demand.pwr_wheel_w))
    assert none["pwr_fw_w"] == pytest.approx(params.vehicle.aux_power_w)
    # engine on while braking: fuel cut where the engine can absorb, never negative fuel
    on = pt.evaluate_engine_on(params, *args, np.linspace(0.5, 2.5, 81))
    ok = on["feasible"]
    assert (
        ok.any() and np.all(on["fuel_rate_g_s"][ok] >= 0) and np.all(on["pwr_brake_w"][ok] >= -1e-9)
    )


def test_mode_classification():
    modes = pt.classify_mode(
        speed_mps=[0, 5, 5, 5, 5, 5, 5],
        engine_on=[False, False, False, True, True, True, True],
        pwr_c3_w=[0, 1e4, -1e4, 1e4, 1e4, 1e4, -1e3],
        pwr_fw_w=[700, 1e4, -8e3, 5e3, 10.0, -5e3, -500],
    )
    assert list(modes) == [
        pt.Mode.STANDSTILL,
        pt.Mode.FLYWHEEL_DRIVE,
        pt.Mode.REGEN,
        pt.Mode.ASSIST,
        pt.Mode.ENGINE_DRIVE,
        pt.Mode.RECHARGE,
        pt.Mode.ENGINE_BRAKING,
    ]


def test_replay_closes_the_energy_balance_and_reports_infeasibility(params, udds):
    head = udds.head(60)
    result = simulate(params, head, 0.9, engine_on=False, n_ratio=1.0)
    energy = result.summary["energy_mj"]
    assert result.summary["status"] == "ok"
    assert result.summary["fuel_g"] == 0
    assert abs(energy["closure_residual"]) < 1e-9
    assert result.summary["soc_final"] < 0.9
    # flywheel energy drawn = every sink the flywheel fed
    drawn = -energy["flywheel_delta"]
    fed = sum(
        energy[k]
        for k in (
            "pgs_loss",
            "cvt_loss",
            "final_drive_loss",
            "spin_loss",
            "aux",
            "rolling",
            "aero",
            "grade",
            "kinetic",
            "brake_heat",
        )
    )
    assert drawn == pytest.approx(fed, rel=1e-9)
    # a flywheel at 2 % cannot carry UDDS: the report names the step and the reason
    failed = simulate(params, udds, 0.02, engine_on=False, n_ratio=1.0)
    assert failed.summary["status"] == "infeasible"
    assert failed.summary["message"].startswith("step ")
    assert "outside" in failed.summary["message"]
    assert np.isfinite(failed.summary["fuel_g"])


def test_feasible_engine_on_rates_over_many_steps(params, udds):
    """engine_on_rates_feasible with one row per (step, SOC), traction and braking rows
    mixed (ECMS's use), keeps exactly the candidates evaluate_engine_on marks feasible,
    with its rates to 1e-12."""
    rng = np.random.default_rng(11)
    demand = pt.cycle_demand(params, udds)
    steps = rng.integers(0, demand.n_steps, 300)
    w3 = demand.omega_c3_rad_s[steps][:, None]
    t3 = demand.torque_c3_nm[steps][:, None]
    assert (t3 < 0).any() and (t3 > 0).any()
    w2 = pt.omega_c2_rad_s_from_soc(params, rng.uniform(0.0, 1.0, (steps.size, 1)))
    ratio = np.linspace(params.design.n_min, params.design.n_max, 41)
    full = pt.evaluate_engine_on(params, w3, t3, 0.0, w2, ratio)
    index, fuel_rate, soc_rate = pt.engine_on_rates_feasible(params, w3, t3, w2, ratio)
    assert index.size > 0
    np.testing.assert_array_equal(index, np.flatnonzero(full["feasible"]))
    np.testing.assert_allclose(fuel_rate, full["fuel_rate_g_s"].ravel()[index], rtol=1e-12)
    np.testing.assert_allclose(soc_rate, full["soc_rate_per_s"].ravel()[index], rtol=1e-12)


def test_lean_engine_off_rates_equal_the_full_evaluation(params, udds):
    """engine_off_rates (ECMS's and DP's engine-off path) gives evaluate_engine_off's SOC
    rate, ratio and feasibility bit for bit, braking rows and both regen shares included."""
    rng = np.random.default_rng(3)
    demand = pt.cycle_demand(params, udds)
    steps = rng.integers(0, demand.n_steps, 400)
    w3 = demand.omega_c3_rad_s[steps][:, None]
    t3 = demand.torque_c3_nm[steps][:, None]
    w2 = pt.omega_c2_rad_s_from_soc(params, rng.uniform(0.0, 1.0, (steps.size, 1)))
    regen = np.array([1.0, 0.0])
    full = pt.evaluate_engine_off(params, w3, t3, demand.pwr_wheel_w[steps][:, None], w2, regen)
    lean = pt.engine_off_rates(params, w3, t3, w2, regen)
    assert full["feasible"].any() and not full["feasible"].all()
    for key in ("soc_rate_per_s", "n_ratio", "feasible"):
        np.testing.assert_array_equal(np.broadcast_to(lean[key], full[key].shape), full[key])


@pytest.mark.parametrize("loss_model", ["throughput", "lumped"])
def test_symbolic_design_parameters_evaluate_the_numeric_model(params, udds, loss_model):
    # The design ratios and the flywheel inertia as CasADi symbols: the demand, engine on
    # and engine off (losses, SOC rate, fuel, every key) evaluate symbolically and, with
    # the numbers substituted, give the numeric model's values (co-design builds on this).
    params = dataclasses.replace(
        params, transmission=dataclasses.replace(params.transmission, loss_model=loss_model)
    )
    names = ("k1", "k2", "k3", "k_fd", "k_fw")
    ratios = {name: ca.SX.sym(name) for name in names}
    inertia = ca.SX.sym("inertia_fw_kg_m2")
    symbolic = PSFHV.symbolic(params, flywheel_inertia_kg_m2=inertia, **ratios)
    xp = casadi_namespace()
    cycle = udds.head(300)  # drive, brake and standstill steps
    rng = np.random.default_rng(5)
    soc, ratio, regen = (
        rng.uniform(lo, hi, cycle.n_steps) for lo, hi in ((0.05, 0.95), (0.5, 2.5), (0.0, 1.0))
    )
    outputs, numbers = [], []
    for p, space in ((symbolic, xp), (params, NUMPY)):
        demand = pt.cycle_demand(p, cycle, xp=space)
        args = (
            demand.omega_c3_rad_s,
            demand.torque_c3_nm,
            demand.pwr_wheel_w,
            pt.omega_c2_rad_s_from_soc(p, soc, xp=space),
        )
        on = pt.evaluate_engine_on(p, *args, ratio, xp=space)
        off = pt.evaluate_engine_off(p, *args, regen, xp=space)
        values = (
            [demand.omega_c3_rad_s, demand.torque_c3_nm]
            + [on[k] for k in sorted(on)]
            + [off[k] for k in sorted(off)]
        )
        (outputs if space is xp else numbers).extend(values)
    design = ca.vertcat(*ratios.values(), inertia)
    keys = (
        ["omega_c3", "torque_c3"]
        + [f"on {k}" for k in sorted(on)]
        + [f"off {k}" for k in sorted(off)]
    )
    for key, expr in zip(keys, outputs):
        if key.endswith(("fuel_rate_g_s", "soc_rate_per_s")) and key.startswith("on"):
            assert ca.depends_on(ca.SX(expr), design[:3]), key  # the lever ratios reach them
    assert ca.depends_on(ca.vertcat(*outputs[:2]), ratios["k_fd"])
    assert ca.depends_on(ca.SX(outputs[keys.index("off soc_rate_per_s")]), inertia)
    values = ca.Function("model", [design], outputs)(
        [getattr(params.design, name) for name in names] + [params.flywheel.inertia_kg_m2]
    )
    for key, value, number in zip(keys, values, numbers):
        value = np.asarray(value, dtype=float).ravel()
        number = np.broadcast_to(np.asarray(number, dtype=float), value.shape)
        # Round-off differs between SX and numpy evaluation order: where a quantity is zero
        # (fuel cut-off, a zero demand) a residue of 1e-17 is not a model difference, so the
        # absolute tolerance scales with the key's magnitude.
        scale = float(np.max(np.abs(number), initial=1.0))
        np.testing.assert_allclose(value, number, rtol=1e-12, atol=1e-12 * scale, err_msg=key)


def test_symbolic_constructor_keeps_the_rest_numeric_and_checked(params):
    k1 = ca.SX.sym("k1")
    symbolic = PSFHV.symbolic(params, k1=k1)
    assert symbolic.design.k1 is k1 and symbolic.design.k2 == params.design.k2
    assert symbolic.flywheel == params.flywheel and symbolic.engine == params.engine
    with pytest.raises(ValueError, match="n_min"):
        PSFHV.symbolic(params, n_min=ca.SX.sym("n_min"))  # bounds stay numbers
