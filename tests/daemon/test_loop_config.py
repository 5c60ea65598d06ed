"""Scheduler on an injected clock, control_step's edge (limits applied once, in the cascade), and daemon config errors."""

from __future__ import annotations

import asyncio
import math
import pathlib

import numpy as np
import pytest

from companion.config import ConfigError, load_controller_config
from companion.control.cascade import PositionCascade, Reference
from companion.daemon.config import load_daemon_config
from companion.daemon.estimate import EstimateState
from companion.frames import euler_from_quat, q_enu_flu_from_q_ned_frd
from companion.daemon.loop import FixedRateScheduler, control_step, daemon_cascade

ROOT = pathlib.Path(__file__).resolve().parents[2]
SITL = ROOT / "configs/daemon/sitl.yaml"


class FakeClock:
    """Simulated monotonic time: sleeping advances it; each step costs ``cost_ns(seq)``."""

    def __init__(self) -> None:
        self.t = 1_000_000_000

    def __call__(self) -> int:
        return self.t

    async def sleep(self, s: float) -> None:
        self.t += int(round(s * 1e9))
        await asyncio.sleep(0)


def test_scheduler_keeps_absolute_deadlines_and_counts_overruns():
    clock = FakeClock()
    calls = []

    def step(seq, deadline, period_s):
        calls.append((seq, deadline, clock.t))
        clock.t += 3_000_000 if seq != 10 else 25_000_000  # 3 ms, one 25 ms overrun

    sched = FixedRateScheduler(100.0, step, clock, clock.sleep, spin_s=0.0)
    asyncio.run(sched.run(max_loops=50))
    deadlines = [d for _, d, _ in calls]
    t0 = deadlines[0]
    assert all((d - t0) % 10_000_000 == 0 for d in deadlines), "deadlines on the absolute grid t0 + k*period"
    assert [s for s, _, _ in calls] == list(range(50))
    assert sched.stats.overruns == 1
    assert sched.stats.missed_deadlines == 2  # 25 ms step: deadlines at +10 and +20 ms skipped, not bunched
    assert deadlines[11] - deadlines[10] == 30_000_000
    assert all(start == d for _, d, start in calls), "every step starts at its deadline (no drift)"
    assert deadlines[-1] - t0 == (49 + 2) * 10_000_000


def test_scheduler_rejects_bad_rate():
    with pytest.raises(ValueError, match="loop.rate_hz"):
        FixedRateScheduler(0.0, lambda *a: None)


def _est(p, v=(0, 0, 0), yaw=0.0, off=0.0):
    return EstimateState(True, 0.0, np.array(p, float), np.array(v, float), np.array([1.0, 0, 0, 0]), yaw,
                         np.zeros(3), off, 0)


def _hovering_cascade(thrust_max_norm: float = 0.9, tilt_max_rad: float = math.radians(35)) -> PositionCascade:
    """The daemon's cascade (failsafe limits folded in) whose eps_hat has learned a hover thrust of
    0.5 (without it u_z ~ 0: no tilt possible)."""
    from companion.control.neural_fxsmc import NeuralFxSMCState

    cascade = daemon_cascade(load_controller_config(ROOT / "configs/vehicle.yaml"), thrust_max_norm,
                             math.degrees(tilt_max_rad))
    s = cascade.snapshot()
    cascade.restore(NeuralFxSMCState(s.w_hat, np.array([0.0, 0.0, -0.5]), s.centres))
    return cascade


def test_control_step_lateral_sign_and_frame_out():
    cascade = _hovering_cascade()
    # the vehicle is 1 m west of the reference (ENU x = -1): it must tilt to accelerate east
    cmd = control_step(cascade, _est([-1.0, 0, 1]), Reference.hold([0, 0, 1], 0.0), 0.01, False)
    assert cmd.finite and 0.0 < cmd.thrust_norm <= 0.9
    q_enu = q_enu_flu_from_q_ned_frd(cmd.q_d_ned_frd)
    from companion.frames import quat_to_rot
    thrust_dir_enu = quat_to_rot(q_enu) @ np.array([0, 0, 1.0])
    assert thrust_dir_enu[0] > 0.01, "thrust tilted east, toward the reference"
    # in NED the same target pitches the nose... heading east (yaw_enu 0) is NED yaw +90 deg
    assert math.isclose(euler_from_quat(cmd.q_d_ned_frd)[2], math.pi / 2, abs_tol=1e-6)
    # a mission-frame yaw offset (VO re-based) rotates q_d's heading by it
    cmd2 = control_step(_hovering_cascade(0.9, 0.6), _est([0, 0, 1], off=0.5), Reference.hold([0, 0, 1], 0.0), 0.01, False)
    assert math.isclose(euler_from_quat(q_enu_flu_from_q_ned_frd(cmd2.q_d_ned_frd))[2], 0.5, abs_tol=1e-6)


def test_control_step_nan_never_leaves_finite():
    cascade = daemon_cascade(load_controller_config(ROOT / "configs/vehicle.yaml"), 0.9, math.degrees(0.6))
    cmd = control_step(cascade, _est([math.nan, 0, 1]), Reference.hold([0, 0, 1]), 0.01, False)
    assert not cmd.finite


def test_control_step_tilt_clamp():
    cascade = _hovering_cascade(0.9, math.radians(10))
    cmd = control_step(cascade, _est([-30.0, 0, 1], v=(-5, 0, 0)), Reference.hold([0, 0, 1]), 0.01, False)
    assert cmd.finite
    r, p, _ = euler_from_quat(q_enu_flu_from_q_ned_frd(cmd.q_d_ned_frd))
    assert math.hypot(r, p) <= math.radians(10) + 1e-6


def test_control_step_checks_the_finished_command():
    """A non-finite value that enters after the cascade (the VO frame's heading) is caught too:
    finiteness is judged on everything the sent command is built from."""
    cmd = control_step(_hovering_cascade(), _est([0, 0, 1], off=math.nan), Reference.hold([0, 0, 1]), 0.01, False)
    assert cmd.target.finite and not cmd.finite and np.isnan(cmd.q_d_ned_frd).all() and math.isnan(cmd.thrust_norm)


def test_failsafe_limits_fold_into_the_cascade():
    """failsafe.thrust_max_norm / tilt_max_deg tighter than the controller's: the cascade applies
    them (once, with its anti-windup); looser ones change nothing."""
    own_tilt_deg = load_controller_config(ROOT / "configs/vehicle.yaml").output.tilt_max_deg
    loose = _hovering_cascade(0.9, math.radians(own_tilt_deg + 10))
    assert loose.tilt_max_deg == own_tilt_deg and not loose.tilt_bound_by_extra  # the controller's own limit
    tight = _hovering_cascade(0.3, math.radians(10))
    assert tight.tilt_max_deg == 10.0 and tight.tilt_bound_by_extra
    cmd = control_step(tight, _est([0, 0, -5.0]), Reference.hold([0, 0, 1]), 0.01, True)  # far below: full thrust
    assert cmd.finite and cmd.thrust_norm == 0.3 and cmd.target.thrust_saturated
    eps0 = tight.snapshot().eps_hat.copy()
    control_step(tight, _est([0, 0, -5.0]), Reference.hold([0, 0, 1]), 0.01, True)
    np.testing.assert_array_equal(tight.snapshot().eps_hat, eps0)  # clamped: no axis adapts


def test_shipped_daemon_configs_load():
    for path in (ROOT / "configs/daemon").glob("*.yaml"):
        cfg = load_daemon_config(path)
        assert cfg.controller.output.thrust_unit == "normalized"


@pytest.mark.parametrize(
    "override, key, fragment",
    [
        ({"loop.rate_hz": 400}, "loop.rate_hz", "[20, 250]"),
        ({"failsafe.vo_grace": 1}, "failsafe.vo_grace", "known key"),
        ({"link.url": "udp:127.0.0.1"}, "link.url", "udpin:HOST:PORT"),
        ({"link.url": "/dev/ttyTHS1:12345"}, "link.url", "baud"),
        ({"vo.source": "camera"}, "vo.source", "udp, mavlink, replay"),
        ({"vo.source": "replay"}, "vo.replay.path", "MCAP"),
        ({"failsafe.geofence": {"min_enu_m": [0, 0, 0], "max_enu_m": [1, -1, 1]}}, "failsafe.geofence.min_enu_m[1]", "<"),
        ({"failsafe.tilt_max_deg": "30"}, "failsafe.tilt_max_deg", "finite number"),
        ({"preflight.params": {"EKF2_HGT_REF": {"eq": "vision"}}}, "preflight.params.EKF2_HGT_REF.eq", "number"),
        ({"controller": "../sim.yaml"}, "controller", "normalized"),
        ({"controller": "missing.yaml"}, "<file>", "readable"),
        ({"socket": {"unix": None, "tcp_port": None}}, "socket", "socket.unix"),
    ],
)
def test_config_errors_name_file_key_and_range(override, key, fragment):
    with pytest.raises(ConfigError) as info:
        load_daemon_config(SITL, override)
    msg = str(info.value)
    assert info.value.key == key, msg
    assert fragment in msg and "sitl.yaml" in msg or fragment in msg and "missing.yaml" in msg, msg


def test_offboard_loss_action_rule_uses_px4_enum():
    """COM_OBL_RC_ACT: PX4's failsafe.h enum has 4 = Land and 5 = Hold; 2 is Stabilized, which a
    vision-only vehicle must not fall back to when the daemon dies."""
    from companion.daemon.config import DEFAULT_PARAM_RULES
    from companion.daemon.preflight import _rule_ok

    rule = DEFAULT_PARAM_RULES["COM_OBL_RC_ACT"]
    assert _rule_ok(rule, 4) and _rule_ok(rule, 5)
    assert not _rule_ok(rule, 2) and not _rule_ok(rule, 3)
