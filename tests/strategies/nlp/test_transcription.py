"""One cycle's transcription: the cache, the rows each mode's steps carry, the schedule."""

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.strategies import nlp
from psfhv_opt.strategies.nlp.modes import MODE_SPECS
from psfhv_opt.strategies.nlp.transcription import SOC_FLOOR, bounds


def test_transcription_is_built_once_per_design_schedule_and_method(params):
    on = np.arange(30) % 3 == 0
    first = nlp.build_transcription(params, on, "euler")
    assert nlp.build_transcription(params, on.copy(), "euler") is first
    # Mode names are the same schedule as bools.
    assert nlp.build_transcription(params, np.where(on, "on", "off"), "euler") is first
    assert nlp.build_transcription(params, ~on, "euler") is not first
    assert nlp.build_transcription(params, on, "trapezoidal") is not first
    assert nlp.build_transcription(params.with_design(k3=0.34), on, "euler") is not first
    # Each step carries its own mode's rows only: engine-on limits on the 10 engine-on
    # steps, the kinematic-N tie on the 20 engine-off steps, kink rows per mode.
    size = lambda name: first.rows[name].stop - first.rows[name].start  # noqa: E731
    assert size("wot") == size("omega_e_lo") == 10
    assert size("tie_ratio_off") == 20
    assert size("branch_on") == 10 * first.n_kinks["on"]
    assert size("branch_off") == 20 * first.n_kinks["off"]
    assert size("defects") == 30 and size("shift") == 29
    # The rows tile the constraint vector without gaps or overlaps.
    spans = sorted((s.start, s.stop) for s in first.rows.values())
    assert spans[0][0] == 0 and spans[-1][1] == first.n_g
    assert all(a[1] == b[0] for a, b in zip(spans, spans[1:]))


def test_bad_schedule_and_options_raise(params):
    with pytest.raises(ValueError, match="method"):
        nlp.build_transcription(params, [True, False], "simpson")
    with pytest.raises(ValueError, match="at least one step"):
        nlp.build_transcription(params, [], "euler")
    with pytest.raises(ValueError, match="degree"):
        nlp.build_transcription(params, [True], "radau", degree=9)
    with pytest.raises(ValueError, match="modes"):
        nlp.build_transcription(params, ["on", "coast"], "euler")


def test_bounds_follow_each_modes_spec(params, udds):
    cycle = udds.head(40)
    demand = pt.cycle_demand(params, cycle)
    on = demand.pwr_wheel_w > 5e3
    tr = nlp.build_transcription(params, on, "euler")
    margins = {
        "omega_e_rad_s": 1.0,
        "ratio": 1e-3,
        "torque_nm": 0.5,
        "soc": 1e-4,
        "shift_per_s": 1e-3,
    }
    lbx, ubx, lbg, ubg = bounds(tr, demand, 0.5, 0.55, margins)
    s = tr.slices
    # the state is the flywheel's speed fraction w = sqrt(SOC)
    assert lbx[s["speed"]][0] == ubx[s["speed"]][0] == pytest.approx(0.5**0.5, rel=1e-15)
    assert lbx[s["speed"]][-1] == ubx[s["speed"]][-1] == pytest.approx(0.55**0.5, rel=1e-15)
    assert np.all(lbx[s["speed"]][1:-1] ** 2 == pytest.approx(margins["soc"], rel=1e-12))
    braking = demand.torque_c3_nm < 0
    standstill = demand.omega_c3_rad_s <= 0
    for mode, steps in tr.index.items():
        want = MODE_SPECS[mode].bounds(params, braking[steps], standstill[steps], margins)
        for name, (lo, hi) in want.items():
            np.testing.assert_array_equal(lbx[s[name]][steps], np.broadcast_to(lo, steps.shape))
            np.testing.assert_array_equal(ubx[s[name]][steps], np.broadcast_to(hi, steps.shape))
        for name in MODE_SPECS[mode].row_names if steps.size else ():
            lo, hi = MODE_SPECS[mode].row_bounds(name, margins)
            assert np.all(lbg[tr.rows[name]] == lo) and np.all(ubg[tr.rows[name]] == hi)
    # Regeneration is free only on engine-off braking steps.
    free = lbx[s["regen"]] < ubx[s["regen"]]
    np.testing.assert_array_equal(free, braking & ~on)


def test_held_steps_end_at_soc_0_and_may_start_from_the_brakes_limit(params, udds):
    """Held steps: the SOC is 0 at their end; with Euler a held step after a free one may
    start at any SOC the flywheel brake can stop (its rate is then -SOC/dt), otherwise
    its start is held at 0 too. At standstill N = N_en. A release step starts at 0."""
    cycle = udds.head(40)
    demand = pt.cycle_demand(params, cycle)
    modes = np.where(demand.pwr_wheel_w > 5e3, "on", "off").astype(object)
    modes[20:24] = "held"
    margins = {
        "omega_e_rad_s": 1.0,
        "ratio": 1e-3,
        "torque_nm": 0.5,
        "soc": 1e-4,
        "shift_per_s": 1e-3,
    }
    limit = params.flywheel.brake_energy_max_j / params.flywheel.energy_max_j
    for method in ("euler", "trapezoidal"):
        tr = nlp.build_transcription(params, modes.astype(str), method)
        lbx, ubx, _, _ = bounds(tr, demand, 0.5, 0.5, margins)
        soc_lo, soc_hi = lbx[tr.slices["speed"]] ** 2, ubx[tr.slices["speed"]] ** 2
        assert np.all(soc_lo[21:25] == 0.0) and np.all(soc_hi[21:25] == 0.0)
        # entered from a free step: the brake takes at least the SOC margin (Euler)
        assert soc_lo[20] == (pytest.approx(margins["soc"]) if method == "euler" else 0.0)
        assert soc_hi[20] == (pytest.approx(limit) if method == "euler" else 0.0)
        # a schedule that enters the held mode from SOC 3e-7, and runs at 2e-5 before,
        # keeps its trajectory inside the bounds: the margin gives way to SOC_FLOOR there
        schedule = np.full(41, 0.5)
        schedule[18:21] = [2e-5, 5e-4, 3e-7]
        lbx, _, _, _ = bounds(tr, demand, 0.5, 0.5, margins, soc_schedule=schedule)
        soc_lo = lbx[tr.slices["speed"]] ** 2
        assert soc_lo[18] == pytest.approx(SOC_FLOOR)
        assert soc_lo[19] == pytest.approx(margins["soc"])
        assert soc_lo[20] == (pytest.approx(SOC_FLOOR) if method == "euler" else 0.0)
        assert np.all(soc_lo[21:25] == 0.0) and soc_lo[30] == pytest.approx(margins["soc"])
    n_en = params.design.k3 / params.design.k2
    modes[30] = "release"
    with pytest.raises(ValueError, match="need method = 'euler'"):
        nlp.build_transcription(params, modes.astype(str), "trapezoidal")
    tr = nlp.build_transcription(params, modes.astype(str), "euler")
    lbx, ubx, _, _ = bounds(tr, demand, 0.5, 0.5, margins)
    assert lbx[tr.slices["speed"]][30] == ubx[tr.slices["speed"]][30] == 0.0
    modes[0:3] = "held"  # UDDS starts at rest
    tr = nlp.build_transcription(params, modes.astype(str), "euler")
    lbx, ubx, _, _ = bounds(tr, demand, 0.0, 0.5, margins)
    assert np.all(lbx[tr.slices["ratio"]][:3] == n_en) and np.all(
        ubx[tr.slices["ratio"]][:3] == n_en
    )
