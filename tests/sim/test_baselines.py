"""Baselines: the reconstruction details of FxSMC [14], CSMC [1], CSMC+NN, and the shared interface."""

import numpy as np
import pytest

from companion.control.baselines import CSMC, CSMCNN, FxSMC, FxSMCGains, make
from companion.control.cascade import AttitudeTarget, Reference
from sitl_mock.world.tuned import load_tuned_config

CFG = load_tuned_config()
REF = Reference.hold([0.0, 0.0, 1.0])


def test_fxsmc_piecewise_term_is_c1_at_the_switch():
    f = FxSMC(CFG, FxSMCGains(eps0=0.05, p2=0.6))
    e0 = 0.05
    lo, hi = f._beta(np.array([e0 - 1e-9])), f._beta(np.array([e0 + 1e-9]))
    assert lo[0][0] == pytest.approx(hi[0][0], abs=1e-8)  # value continuous
    assert lo[1][0] == pytest.approx(hi[1][0], rel=1e-6)  # derivative continuous
    assert np.isfinite(f._beta(np.array([0.0]))[1][0])  # no singularity at e = 0


@pytest.mark.parametrize("ctl", [FxSMC(CFG), CSMC(CFG)])
def test_model_based_baselines_hover_on_their_nominal_weight(ctl):
    out = ctl.step(np.array([0.0, 0.0, 1.0]), np.zeros(3), REF, 0.005)
    assert isinstance(out, AttitudeTarget)
    assert out.thrust == pytest.approx(2.3 * 9.8)  # nominal m g at zero error
    assert out.roll_d_rad == 0.0 and out.pitch_d_rad == 0.0


def test_csmc_nn_learns_the_bias_without_m_or_g():
    ctl = CSMCNN(CFG)
    for _ in range(100):
        ctl.step(np.array([0.0, 0.0, 0.9]), np.zeros(3), REF, 0.005)  # below the reference: s_z < 0
    assert ctl.eps_hat[2] < 0  # u = ... - eps_hat: thrust grows
    assert make("csmc-nn", CFG).thrust_unit == "N"


def test_lateral_error_tilts_toward_the_reference():
    for name in ("fxsmc", "csmc", "csmc-nn"):
        out = make(name, CFG).step(np.array([-1.0, 0.0, 1.0]), np.zeros(3), REF, 0.005)
        assert out.u_p[0] > 0, name  # reference to the east (+x): push toward +x
        if name != "csmc-nn":  # (CSMC+NN has learned no hover thrust yet: u_z = 0, no tilt defined)
            assert out.pitch_d_rad > 0, name  # nose down
