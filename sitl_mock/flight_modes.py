"""What the vehicle flies in each nav_state: PX4's flight tasks, navigator and multicopter controllers.

Given the commander's status (:class:`sitl_mock.commander.Commander`: armed, nav_state, offboard
setpoint, sticks, home, landed), :meth:`FlightModeManager.control` produces the thrust and
torques for the plant and the attitude target ATTITUDE_TARGET reports. Pure logic, no I/O and no
clocks; frames: the estimator's local frame with ENU axes, FLU body.

- Position, Altitude, Stabilized, Manual (FlightTaskManual*): sticks with a dead zone
  (MPC_HOLD_DZ 0.1): climb rate MPC_Z_VEL_MAX_UP / _DN, horizontal velocity MPC_VEL_MANUAL
  (Position) or tilt up to 35 deg (Altitude, Stabilized, Manual), yaw rate MPC_MAN_Y_MAX; Stabilized and
  Manual thrust from the throttle stick (hover at mid-stick). Releasing a stick holds there.
- Offboard: attitude + thrust (through the attitude loop), body rates + thrust (rate loop
  only), or position / velocity (through the position loop), as the setpoint says.
- Navigator: Takeoff climbs to MIS_TAKEOFF_ALT (or NAV_TAKEOFF's altitude) above home at
  MPC_TKO_SPEED then switches to Hold; Hold holds where the mode was entered; Land and Descend
  descend at MPC_LAND_SPEED (Descend level); Return flies home at the current altitude then lands.
- Controllers: ``sitl_mock.world.px4_like`` (mc_pos_control's PositionControl with the
  hover-thrust estimator, mc_att_control + mc_rate_control as AttitudeLoop) or, as inner loop,
  the paper's attitude Neural-FxSMC (``attitude_neural``). With ground contact while landing the
  thrust is cut to MPC_THR_MIN (mc_pos_control); landed and not climbing, thrust 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from companion.frames import euler_from_quat, quat_from_euler, wrap_pi
from sitl_mock.estimator import Ekf2Estimate
from sitl_mock.nav_states import Nav
from sitl_mock.params import ParamStore
from sitl_mock.world.inner_loop import InnerLoop
from sitl_mock.world.px4_like import RateControl
from sitl_mock.world.px4_position import HoverThrustParams, PositionControl, PositionGains

if TYPE_CHECKING:
    from sitl_mock.commander import Commander


@dataclass
class OffboardTarget:
    """Latest offboard setpoint (local frame ENU/FLU). ``kind``: attitude, rates, position, velocity."""

    kind: str = ""
    t_s: float = -math.inf
    q_d_enu_flu: np.ndarray | None = None
    rates_flu_rad_s: np.ndarray | None = None
    thrust_norm: float = 0.0
    p_enu_m: np.ndarray | None = None
    v_enu_m_s: np.ndarray | None = None
    yaw_enu_rad: float = float("nan")
    yaw_rate_enu_rad_s: float = 0.0


@dataclass(frozen=True)
class ControlOutput:
    """What goes to the plant and to ATTITUDE_TARGET: newtons, N m (FLU), the attitude target."""

    thrust_n: float
    torque_flu_nm: np.ndarray
    thrust_norm: float
    q_d_enu_flu: np.ndarray
    rate_sp_flu_rad_s: np.ndarray


@dataclass(frozen=True)
class Sticks:
    """MANUAL_CONTROL normalised: ``pitch`` x (+1 forward), ``roll`` y (+1 right), ``throttle``
    z in [0, 1], ``yaw`` r (+1 clockwise), as PX4's manual_control_setpoint."""

    pitch: float = 0.0
    roll: float = 0.0
    throttle: float = 0.5
    yaw: float = 0.0


class FlightModeManager:
    """Setpoints per nav_state and the controllers below them (see the module docstring).

    ``thrust_n_from_norm`` maps the normalised collective to newtons (the plant's motor model);
    ``attitude_neural`` is an ``AttitudeNeuralFxSMC`` replacing the PX4 attitude loop, or None.
    ``last_thrust_norm`` and ``hover_thrust_norm`` are what the land detector reads.
    """

    def __init__(self, params: ParamStore, inertia_kg_m2, max_torque_nm: float,
                 thrust_n_from_norm: Callable[[float], float], attitude_neural=None):
        self.params = params
        self.thrust_n_from_norm = thrust_n_from_norm
        # attitude target -> torques: PX4's attitude P + rate PID, or the paper's AttitudeNeuralFxSMC if given
        self.inner = (InnerLoop.px4(inertia_kg_m2, max_torque_nm) if attitude_neural is None
                      else InnerLoop.paper(attitude_neural))
        self.rate_loop = RateControl(inertia_kg_m2, torque_limit_nm=max_torque_nm)
        self.pos_ctrl = PositionControl(1.0, HoverThrustParams(initial=float(params["MPC_THR_HOVER"])),
                                        self._position_gains())
        self._hold_sp: np.ndarray | None = None
        self._yaw_sp = 0.0
        self._mode_entry_nav = None
        self._takeoff_target_z = 0.0
        self._att_sp = ControlOutput(0.0, np.zeros(3), 0.0, np.array([1.0, 0, 0, 0]), np.zeros(3))
        self._prev_v = None
        self._pos_t = None
        self.last_thrust_norm = 0.0

    @property
    def hover_thrust_norm(self) -> float:
        """The hover-thrust estimate (mc_pos_control's hover_thrust_estimator)."""
        return self.pos_ctrl.hover_thrust

    def reset(self) -> None:
        """On arming: the controllers' integrators start from zero."""
        self.inner.reset()
        self.rate_loop.reset()
        self.pos_ctrl.reset()

    def _position_gains(self) -> PositionGains:
        p = self.params
        return PositionGains(vel_max_xy_m_s=float(p["MPC_XY_VEL_MAX"]), vel_max_up_m_s=float(p["MPC_Z_VEL_MAX_UP"]),
                             vel_max_down_m_s=float(p["MPC_Z_VEL_MAX_DN"]), thrust_min_frac=float(p["MPC_THR_MIN"]))

    def param_changed(self, name: str) -> None:
        """A PARAM_SET took effect: PX4 modules pick parameter updates up live."""
        if name in ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_THR_MIN"):
            self.pos_ctrl.gains = self._position_gains()
        elif name == "MPC_THR_HOVER":  # the hover-thrust estimator restarts from the new value
            self.pos_ctrl.hte.value = float(self.params["MPC_THR_HOVER"])

    # ----------------------------------------------------------------------- control
    def control(self, t_s: float, est: Ekf2Estimate, dt_s: float, run_position: bool, st: Commander) -> ControlOutput:
        """Inner loop step (and the position loop when ``run_position``): torques and thrust."""
        if not st.armed or st.terminated:
            self.last_thrust_norm = 0.0
            return ControlOutput(0.0, np.zeros(3), 0.0, est.q_enu_flu, np.zeros(3))
        if st.nav != self._mode_entry_nav:
            self._enter_mode(est, st)
        nav = st.nav
        sp = st.offboard
        if nav == Nav.OFFBOARD and sp.kind == "rates":
            rate_sp = sp.rates_flu_rad_s
            torque = self.rate_loop.update(est.omega_flu_rad_s, rate_sp, dt_s, st.landed)
            return self._out(sp.thrust_norm, torque, est.q_enu_flu, rate_sp)
        if nav == Nav.OFFBOARD and sp.kind == "attitude":
            q_d, thrust = sp.q_d_enu_flu, sp.thrust_norm
        else:
            if run_position or self._pos_t is None:
                self._att_sp = self._position_modes(t_s, est, st)
            q_d, thrust = self._att_sp.q_d_enu_flu, self._att_sp.thrust_norm
        yaw_ff = sp.yaw_rate_enu_rad_s if nav == Nav.OFFBOARD else 0.0
        out = self.inner.step(est.q_enu_flu, est.omega_flu_rad_s, q_d, dt_s, st.landed, yawspeed_ff_rad_s=yaw_ff)
        return self._out(thrust, out.torque_flu_nm, q_d, out.rate_sp_flu_rad_s)

    def _out(self, thrust_norm: float, torque, q_d, rate_sp) -> ControlOutput:
        thr = min(1.0, max(0.0, float(thrust_norm)))
        self.last_thrust_norm = thr
        return ControlOutput(self.thrust_n_from_norm(thr), np.asarray(torque, float), thr, q_d, np.asarray(rate_sp))

    def _enter_mode(self, est: Ekf2Estimate, st: Commander) -> None:
        prev = self._mode_entry_nav
        self._mode_entry_nav = st.nav
        self._hold_sp = est.p_enu_m.copy()
        self._yaw_sp = float(euler_from_quat(est.q_enu_flu)[2])
        if st.nav == Nav.AUTO_TAKEOFF:
            base = st.home_enu_m[2] if st.home_enu_m is not None else est.p_enu_m[2]
            alt = st.takeoff_alt_m if st.takeoff_alt_m is not None else float(self.params["MIS_TAKEOFF_ALT"])
            self._takeoff_target_z = base + alt
        if prev in (Nav.OFFBOARD, None) or st.nav in (Nav.AUTO_LAND, Nav.DESCEND):
            self.pos_ctrl.reset()
            self._hold_sp = est.p_enu_m.copy()

    def _position_modes(self, t_s: float, est: Ekf2Estimate, st: Commander) -> ControlOutput:
        p = self.params
        dt = 0.02 if self._pos_t is None else min(0.1, max(1e-3, t_s - self._pos_t))
        self._pos_t = t_s
        a_meas = np.zeros(3) if self._prev_v is None else (est.v_enu_m_s - self._prev_v) / dt
        self._prev_v = est.v_enu_m_s.copy()
        nan = float("nan")
        s = st.sticks if not st.manual_control_lost(t_s) else Sticks()
        nav = st.nav
        yaw = float(euler_from_quat(est.q_enu_flu)[2])
        p_sp = self._hold_sp.copy()
        v_ff = np.zeros(3)
        wants_up = False
        tilt = None  # (roll, pitch) for attitude-stick modes
        if nav in (Nav.POSCTL, Nav.ALTCTL, Nav.STAB, Nav.MANUAL):
            self._yaw_sp = float(wrap_pi(self._yaw_sp - _dz(s.yaw) * math.radians(float(p["MPC_MAN_Y_MAX"])) * dt))
            climb = _dz((s.throttle - 0.5) * 2.0)
            vz = climb * (float(p["MPC_Z_VEL_MAX_UP"]) if climb > 0 else float(p["MPC_Z_VEL_MAX_DN"]))
            wants_up = vz > 0.3
            if abs(vz) > 1e-3:
                p_sp[2], v_ff[2] = nan, vz
                self._hold_sp[2] = est.p_enu_m[2]
            if nav == Nav.POSCTL:
                fwd, right = _dz(s.pitch), _dz(s.roll)
                if abs(fwd) + abs(right) > 0:
                    vmax = float(p["MPC_VEL_MANUAL"])
                    c, sn = math.cos(yaw), math.sin(yaw)
                    # body forward/right -> ENU (right is -left)
                    v_ff[0], v_ff[1] = vmax * (fwd * c + right * sn), vmax * (fwd * sn - right * c)
                    p_sp[0] = p_sp[1] = nan
                    self._hold_sp[:2] = est.p_enu_m[:2]
            else:
                tilt_max = math.radians(35.0)
                tilt = (s.roll * tilt_max, s.pitch * tilt_max)
        elif nav == Nav.OFFBOARD and st.offboard.kind in ("position", "velocity"):
            sp = st.offboard
            p_sp = np.full(3, nan) if sp.p_enu_m is None else sp.p_enu_m.copy()
            v_ff = np.zeros(3) if sp.v_enu_m_s is None else np.nan_to_num(sp.v_enu_m_s)
            if math.isfinite(sp.yaw_enu_rad):
                self._yaw_sp = sp.yaw_enu_rad
            wants_up = (math.isfinite(p_sp[2]) and p_sp[2] > est.p_enu_m[2] + 0.2) or v_ff[2] > 0.3
        elif nav == Nav.AUTO_TAKEOFF:
            wants_up = True
            p_sp[2] = min(self._takeoff_target_z, max(p_sp[2], est.p_enu_m[2]) + float(p["MPC_TKO_SPEED"]) * dt)
            self._hold_sp[2] = p_sp[2]
            if abs(est.p_enu_m[2] - self._takeoff_target_z) < 0.15:
                st.takeoff_complete()  # navigator: takeoff -> loiter
        elif nav in (Nav.AUTO_LAND, Nav.DESCEND):
            p_sp[2], v_ff[2] = nan, -float(p["MPC_LAND_SPEED"])
            if nav == Nav.DESCEND:
                tilt = (0.0, 0.0)
        elif nav == Nav.AUTO_RTL and st.home_enu_m is not None:
            p_sp[:2] = st.home_enu_m[:2]
            if np.hypot(*(est.p_enu_m[:2] - st.home_enu_m[:2])) < 1.0:
                p_sp[2], v_ff[2] = nan, -float(p["MPC_LAND_SPEED"])
        landing = nav in (Nav.AUTO_LAND, Nav.DESCEND) or (nav == Nav.AUTO_RTL and not math.isfinite(p_sp[2]))
        if landing and st.ground_contact:
            # mc_pos_control: with ground contact while landing, cut the thrust to minimum
            return ControlOutput(0.0, np.zeros(3), float(p["MPC_THR_MIN"]), quat_from_euler(0.0, 0.0, yaw),
                                 np.zeros(3))
        if st.landed and not wants_up:
            self.pos_ctrl.reset()
            return ControlOutput(0.0, np.zeros(3), 0.0, quat_from_euler(0.0, 0.0, yaw), np.zeros(3))
        if tilt is not None:
            # xy from the sticks (attitude), z from the vertical loop only (no xy feedback).
            p_z = np.array([nan, nan, p_sp[2]])
            v_z = np.array([0.0, 0.0, est.v_enu_m_s[2]])
            tgt = self.pos_ctrl.update(np.array([0.0, 0.0, est.p_enu_m[2]]), v_z, a_meas * [0, 0, 1], yaw,
                                       p_z, v_ff * [0, 0, 1], None, self._yaw_sp, dt, st.landed)
            q_d = quat_from_euler(tilt[0], tilt[1], self._yaw_sp)
            cos_tilt = max(0.5, math.cos(tilt[0]) * math.cos(tilt[1]))
            thrust = tgt.thrust_vec_enu[2] / cos_tilt
            if nav in (Nav.STAB, Nav.MANUAL):  # manual thrust: hover at mid-stick
                h = self.pos_ctrl.hover_thrust
                thrust = s.throttle * 2 * h if s.throttle < 0.5 else h + (s.throttle - 0.5) * 2 * (1 - h)
            return ControlOutput(0.0, np.zeros(3), float(thrust), q_d, np.zeros(3))
        tgt = self.pos_ctrl.update(est.p_enu_m, est.v_enu_m_s, a_meas, yaw, p_sp, v_ff, None, self._yaw_sp, dt,
                                   st.landed)
        return ControlOutput(0.0, np.zeros(3), tgt.thrust, tgt.q_d_enu_flu, np.zeros(3))


def _dz(x: float, deadzone: float = 0.1) -> float:
    """Stick dead zone (PX4 MPC_HOLD_DZ = 0.1), rescaled to keep full deflection at 1."""
    if abs(x) <= deadzone:
        return 0.0
    return math.copysign((abs(x) - deadzone) / (1.0 - deadzone), x)

