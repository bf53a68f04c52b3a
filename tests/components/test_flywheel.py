"""The flywheel: SOC, speed and energy from each other, and a spin-loss curve from CSV."""

import numpy as np
import pytest

from psfhv_opt.components import flywheel
from psfhv_opt.params import RPM_TO_RAD_S


def test_flywheel_state_conversions_are_consistent(params):
    fw = params.flywheel
    soc = np.linspace(0, 1, 11)
    omega = flywheel.omega_fw_rad_s_from_soc(fw, soc)
    np.testing.assert_allclose(flywheel.soc_from_omega_fw_rad_s(fw, omega), soc, atol=1e-15)
    energy = flywheel.energy_j_from_soc(fw, soc)
    np.testing.assert_allclose(energy, 0.5 * fw.inertia_kg_m2 * omega**2, rtol=1e-12)
    np.testing.assert_allclose(flywheel.soc_from_energy_j(fw, energy), soc, atol=1e-15)
    loss = flywheel.spin_loss_w(fw, omega)
    assert loss[0] == 0 and loss[-1] == pytest.approx(fw.spin_loss_at_max_w)
    assert np.all(np.diff(loss) > 0)


def test_spin_loss_curve_from_csv(tmp_path):
    import dataclasses
    from psfhv_opt.params import Flywheel

    path = tmp_path / "spin.csv"
    path.write_text("speed_rpm,spin_loss_w\n0,0\n30000,200\n60000,900\n")
    fw = Flywheel(spin_loss_csv=str(path))
    assert float(flywheel.spin_loss_w(fw, 45000 * RPM_TO_RAD_S)) == pytest.approx(550.0)
    with pytest.raises(ValueError, match="does not exist"):
        flywheel.spin_loss_w(dataclasses.replace(fw, spin_loss_csv=str(tmp_path / "x.csv")), 1.0)
