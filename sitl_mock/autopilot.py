"""PX4-like commander, failsafe and flight modes: what the vehicle does with its inputs.

Pure logic, no I/O and no clocks: every method takes the time ``t_s`` (vehicle/simulation time)
and the estimate (:class:`sitl_mock.estimator.Estimate`). Frames inside: the estimator's local
frame with ENU axes, FLU body; MAVLink's NED/FRD is converted in ``sitl_mock.vehicle``.

PX4 sources followed (PX4-Autopilot main, files read at the commits named in docs/sitl_mock.md):

- Arming and mode changes: src/modules/commander/Commander.cpp (``arm``/``disarm``,
  VEHICLE_CMD_DO_SET_MODE -> UserModeIntention::change: any mode while disarmed, only a mode that
  can run while armed; a refused command is answered TEMPORARILY_REJECTED), arming allowed only
  if the current mode can run (HealthAndArmingChecks ``canArm``), modes flagged
  ``mode_req_prevent_arming`` never arm; forced (21196) skips the checks; disarming in the air
  is refused unless forced.
- Failsafe: src/modules/commander/failsafe/{failsafe,framework}.cpp: offboard loss
  (``offboard_control_signal_lost`` after COM_OF_LOSS_T, offboardCheck.cpp) maps COM_OBL_RC_ACT
  to an action (0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate,
  7 Disarm) through ``checkModeFallback``; every action falls through the chain
  PosCtrl -> AltCtrl -> Stab -> Hold -> RTL -> Land -> Descend -> Terminate until a mode can
  run; mode-fallback actions clear when the condition clears; stick movement (COM_RC_STICK_OV)
  takes over from Hold/RTL/Land/Descend into Position mode; manual-control loss uses
  NAV_RCL_ACT unless control was already absent at arming.
- Stick override outside failsafes: COM_RC_OVERRIDE (bit 0 auto modes, bit 1 offboard).
- Auto-disarm: COM_DISARM_LAND after landing, COM_DISARM_PRFLT if no take-off since arming.
- Land detector (src/modules/land_detector/MulticopterLandDetector.cpp, simplified): landed
  after LNDMC_TRIG_TIME on the ground with low collective thrust.
- Navigator: Takeoff climbs to MIS_TAKEOFF_ALT at MPC_TKO_SPEED then switches to Hold; Land
  descends at MPC_LAND_SPEED; Return flies home at the current altitude then lands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Callable

import numpy as np

from sitl_mock.world.inner_loop import InnerLoop
from sitl_mock.world.px4_like import RateControl
from sitl_mock.world.px4_position import HoverThrustParams, PositionControl, PositionGains
from companion.frames import euler_from_quat, quat_from_euler, wrap_pi
from sitl_mock.estimator import Estimate
from sitl_mock.modes import (
    ATT,
    GPOS,
    HOME,
    LALT,
    LPOS,
    LPOS_RELAXED,
    MANUAL_CTL,
    OFFB,
    PREVENT_ARM,
    REQUIREMENTS,
    Nav,
    missing_requirements,
    nav_name,
)
from sitl_mock.params import ParamStore

FORCE_MAGIC = 21196
MAV_RESULT_ACCEPTED, MAV_RESULT_TEMPORARILY_REJECTED, MAV_RESULT_DENIED = 0, 1, 2
MAV_RESULT_UNSUPPORTED, MAV_RESULT_FAILED = 3, 4


class Action(IntEnum):
    """FailsafeBase::Action, in PX4's severity order (framework.h)."""

    NONE = 0
    WARN = 1
    FALLBACK_POSCTL = 2
    FALLBACK_ALTCTL = 3
    FALLBACK_STAB = 4
    HOLD = 5
    RTL = 6
    LAND = 7
    DESCEND = 8
    DISARM = 9
    TERMINATE = 10


_ACTION_MODE = {
    Action.FALLBACK_POSCTL: Nav.POSCTL,
    Action.FALLBACK_ALTCTL: Nav.ALTCTL,
    Action.FALLBACK_STAB: Nav.STAB,
    Action.HOLD: Nav.AUTO_LOITER,
    Action.RTL: Nav.AUTO_RTL,
    Action.LAND: Nav.AUTO_LAND,
    Action.DESCEND: Nav.DESCEND,
}
_CHAIN = [Action.FALLBACK_POSCTL, Action.FALLBACK_ALTCTL, Action.FALLBACK_STAB, Action.HOLD, Action.RTL,
          Action.LAND, Action.DESCEND]
_OBL_ACTION = {0: Action.FALLBACK_POSCTL, 1: Action.FALLBACK_ALTCTL, 2: Action.FALLBACK_STAB, 3: Action.RTL,
               4: Action.LAND, 5: Action.HOLD, 6: Action.TERMINATE, 7: Action.DISARM}
_RCL_ACTION = {1: Action.HOLD, 2: Action.RTL, 3: Action.LAND, 5: Action.TERMINATE, 6: Action.DISARM}
WHEN_CLEARS, ON_MODE_CHANGE_OR_DISARM = "when_condition_clears", "on_mode_change_or_disarm"
_AUTO_MODES = {Nav.AUTO_LOITER, Nav.AUTO_RTL, Nav.AUTO_TAKEOFF, Nav.AUTO_LAND}
_STICK_MODES = {Nav.POSCTL, Nav.ALTCTL, Nav.STAB, Nav.MANUAL}
_REQ_TEXT = {  # (order, text)
    LPOS: (0, "no local position"), LPOS_RELAXED: (0, "no local position"), GPOS: (1, "no global position"),
    LALT: (2, "no altitude"), OFFB: (3, "no offboard signal"), HOME: (4, "no home"),
    MANUAL_CTL: (5, "no manual control"), ATT: (6, "no attitude"),
}


@dataclass(frozen=True)
class Sticks:
    """MANUAL_CONTROL normalised: ``pitch`` x (+1 forward), ``roll`` y (+1 right), ``throttle``
    z in [0, 1], ``yaw`` r (+1 clockwise), as PX4's manual_control_setpoint."""

    pitch: float = 0.0
    roll: float = 0.0
    throttle: float = 0.5
    yaw: float = 0.0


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


class Autopilot:
    """Commander + navigator + controllers of the mock (see module docstring).

    ``notify(severity, text)`` receives every STATUSTEXT the vehicle would send (severity is the
    MAV_SEVERITY value). ``thrust_n_from_norm`` maps the normalised collective to newtons (the
    plant's motor model). ``attitude_ctrl`` is ``"px4"`` (attitude P + rate PID) or an object
    with PX4's interface given by ``attitude_factory``.
    """

    def __init__(self, params: ParamStore, inertia_kg_m2, max_torque_nm: float,
                 thrust_n_from_norm: Callable[[float], float], notify: Callable[[int, str], None],
                 attitude_neural=None):
        self.params = params
        self.notify = notify
        self.thrust_n_from_norm = thrust_n_from_norm
        # attitude target -> torques: PX4's attitude P + rate PID, or the paper's AttitudeNeuralFxSMC if given
        self.inner = (InnerLoop.px4(inertia_kg_m2, max_torque_nm) if attitude_neural is None
                      else InnerLoop.paper(attitude_neural))
        self.rate_loop = RateControl(inertia_kg_m2, torque_limit_nm=max_torque_nm)
        self.pos_ctrl = self._new_pos_ctrl()
        self.armed = False
        self.terminated = False
        self.user_mode = Nav.AUTO_LOITER
        self.nav = Nav.AUTO_LOITER
        self.landed = True
        self._low_since: float | None = None
        self._taken_off = False
        self._auto_disarm_since: float | None = None
        self.offboard = OffboardTarget()
        self.sticks = Sticks()
        self._sticks_t = -math.inf
        self._sticks_ever = False
        self._manual_lost_at_arming = True
        self._actions: dict[str, tuple[Action, str, bool]] = {}
        self.failsafe_action = Action.NONE
        self._takeover = False
        self._last_user_mode = self.user_mode
        self._mode_updated = False
        self._last_armed = False
        self.home_enu_m: np.ndarray | None = None
        self._hold_sp: np.ndarray | None = None
        self._yaw_sp = 0.0
        self._mode_entry_nav = None
        self._takeoff_target_z = 0.0
        self._takeoff_alt_m: float | None = None
        self._att_sp = ControlOutput(0.0, np.zeros(3), 0.0, np.array([1.0, 0, 0, 0]), np.zeros(3))
        self._prev_v = None
        self._pos_t = None
        self.last_thrust_norm = 0.0
        self.ground_contact = True
        self.invalid: frozenset[str] = frozenset()

    def _position_gains(self) -> PositionGains:
        p = self.params
        return PositionGains(vel_max_xy_m_s=float(p["MPC_XY_VEL_MAX"]), vel_max_up_m_s=float(p["MPC_Z_VEL_MAX_UP"]),
                             vel_max_down_m_s=float(p["MPC_Z_VEL_MAX_DN"]), thrust_min_frac=float(p["MPC_THR_MIN"]))

    def _new_pos_ctrl(self) -> PositionControl:
        return PositionControl(1.0, HoverThrustParams(initial=float(self.params["MPC_THR_HOVER"])),
                               self._position_gains())

    def param_changed(self, name: str) -> None:
        """A PARAM_SET took effect: PX4 modules pick parameter updates up live."""
        if name in ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_THR_MIN"):
            self.pos_ctrl.gains = self._position_gains()
        elif name == "MPC_THR_HOVER":  # the hover-thrust estimator restarts from the new value
            self.pos_ctrl.hte.value = float(self.params["MPC_THR_HOVER"])

    # ----------------------------------------------------------------------- inputs
    def set_offboard(self, t_s: float, **fields) -> None:
        """A fresh offboard setpoint (SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED)."""
        self.offboard = OffboardTarget(t_s=t_s, **fields)

    def set_sticks(self, t_s: float, sticks: Sticks) -> None:
        self.sticks = sticks
        self._sticks_t = t_s
        self._sticks_ever = True

    def manual_control_lost(self, t_s: float) -> bool:
        return t_s - self._sticks_t > float(self.params["COM_RC_LOSS_T"])

    def offboard_lost(self, t_s: float) -> bool:
        # offboardCheck.cpp: fresh within COM_OF_LOSS_T; position/velocity need a valid estimate
        fresh = t_s < self.offboard.t_s + float(self.params["COM_OF_LOSS_T"])
        if self.offboard.kind == "position" and LPOS in self.invalid:
            return True
        if self.offboard.kind == "velocity" and LPOS in self.invalid:
            return True
        return not (self.offboard.kind and fresh)

    def _sticks_moved(self, t_s: float) -> bool:
        if self.manual_control_lost(t_s):
            return False
        th = float(self.params["COM_RC_STICK_OV"]) / 100.0
        s = self.sticks
        return max(abs(s.pitch), abs(s.roll), abs(s.yaw)) > th

    # ----------------------------------------------------------------------- checks
    def _invalid(self, t_s: float, est: Estimate) -> frozenset[str]:
        bad = set()
        if not est.xy_valid:
            bad |= {LPOS, LPOS_RELAXED}
        if not est.global_valid:
            bad.add(GPOS)
        if not est.z_valid:
            bad.add(LALT)
        if self.home_enu_m is None:
            bad.add(HOME)
        if self.offboard_lost(t_s):
            bad.add(OFFB)
        return frozenset(bad)

    def can_run(self, nav: Nav, t_s: float) -> bool:
        """Mode requirements including manual control (HealthAndArmingChecks::canRun)."""
        # offboard freshness is re-checked now (a setpoint may have arrived since the last tick)
        self.invalid = (self.invalid - {OFFB}) | ({OFFB} if self.offboard_lost(t_s) else set())
        if missing_requirements(nav, self.invalid):
            return False
        return not (MANUAL_CTL in REQUIREMENTS[nav] and self.manual_control_lost(t_s))

    def _why_not(self, nav: Nav, t_s: float) -> str:
        miss = set(missing_requirements(nav, self.invalid))
        if MANUAL_CTL in REQUIREMENTS[nav] and self.manual_control_lost(t_s):
            miss.add(MANUAL_CTL)
        return ", ".join(text for _, text in sorted({_REQ_TEXT[m] for m in miss}))

    # ----------------------------------------------------------------------- commands
    def request_arm(self, t_s: float, arm: bool, force: bool) -> int:
        """COMPONENT_ARM_DISARM. Commander.cpp calls ``arm(reason, cmd.from_external || !forced)``:
        a MAVLink (external) command runs the preflight checks even when forced; 21196 only
        forces a disarm."""
        if not arm:
            return self.disarm(t_s, "command", force)
        if self.armed:
            return MAV_RESULT_ACCEPTED
        nav = self.user_mode  # while disarmed nav_state is the user's intended mode
        sticks = not self.manual_control_lost(t_s)
        refusal = None
        if nav in (Nav.POSCTL, Nav.ALTCTL) and sticks and self.sticks.throttle > 0.6:
            refusal = "Arming denied: throttle above center"
        elif nav in (Nav.STAB, Nav.MANUAL) and sticks and self.sticks.throttle > 0.1:
            refusal = "Arming denied: high throttle"
        elif PREVENT_ARM in REQUIREMENTS[nav]:
            refusal = f"Arming denied: not possible in {nav_name(nav)} mode"
        elif not self.can_run(nav, t_s):
            refusal = f"Arming denied: {self._why_not(nav, t_s)} ({nav_name(nav)})"
        elif not self.landed:
            refusal = "Arming denied: vehicle not landed"
        if refusal:
            self.notify(4, refusal)
            return MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = True
        self.terminated = False
        self._taken_off = False
        self._auto_disarm_since = None
        self._manual_lost_at_arming = self.manual_control_lost(t_s)
        self.inner.reset()
        self.rate_loop.reset()
        self.pos_ctrl.reset()
        self.notify(6, "Armed by external command")
        return MAV_RESULT_ACCEPTED

    def disarm(self, t_s: float, why: str, force: bool = False) -> int:
        if not self.armed:
            return MAV_RESULT_ACCEPTED
        if not force and not self.landed and why == "command":
            self.notify(4, "Disarming denied: not landed")
            return MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = False
        self.notify(6, {"command": "Disarmed by external command", "land": "Disarmed by auto disarm on land",
                        "preflight": "Disarmed by auto preflight disarming",
                        "failsafe": "Disarmed by failsafe"}.get(why, f"Disarmed ({why})"))
        return MAV_RESULT_ACCEPTED

    def request_mode(self, t_s: float, nav: Nav, source: str = "command") -> int:
        """UserModeIntention::change: always while disarmed; armed only if the mode can run."""
        allowed = not self.armed or self.can_run(nav, t_s)
        if not allowed and nav == Nav.POSCTL and int(self.params["COM_POSCTL_NAVL"]) == 0:
            allowed = self.can_run(Nav.ALTCTL, t_s)
        if not allowed:
            self.notify(4, f"Switching to {nav_name(nav)} is currently not possible: {self._why_not(nav, t_s)}")
            return MAV_RESULT_TEMPORARILY_REJECTED
        if nav == Nav.AUTO_TAKEOFF:
            self._takeoff_alt_m = None
        self.user_mode = nav
        self._mode_updated = True
        return MAV_RESULT_ACCEPTED

    def request_takeoff(self, t_s: float, altitude_m: float | None) -> int:
        res = self.request_mode(t_s, Nav.AUTO_TAKEOFF)
        if res == MAV_RESULT_ACCEPTED:
            self._takeoff_alt_m = altitude_m
        return res

    # ----------------------------------------------------------------------- commander tick
    def update(self, t_s: float, est: Estimate, on_ground: bool) -> None:
        """Commander step (PX4 runs it at ~100 Hz): land detector, failsafe, auto-disarm."""
        self.invalid = self._invalid(t_s, est)
        self.ground_contact = on_ground
        self._land_detector(t_s, on_ground)
        if self.home_enu_m is None and est.global_valid:
            self.home_enu_m = est.p_enu_m.copy()
        if self.armed and not self._last_armed and est.global_valid:
            self.home_enu_m = est.p_enu_m.copy()  # home is set on arming
        self._stick_override(t_s)
        self._failsafe(t_s, est)
        self._auto_disarm(t_s)
        self._last_armed = self.armed

    def _land_detector(self, t_s: float, on_ground: bool) -> None:
        p = self.params
        hover = self.pos_ctrl.hover_thrust
        low = self.last_thrust_norm <= float(p["MPC_THR_MIN"]) + (hover - float(p["MPC_THR_MIN"])) * 0.3
        if not self.armed:
            self._low_since = None
            self.landed = on_ground or self.landed
            return
        if not on_ground:
            self.landed = False
            self._low_since = None
            self._taken_off = True
            return
        if low:
            self._low_since = t_s if self._low_since is None else self._low_since
            if t_s - self._low_since >= float(p["LNDMC_TRIG_TIME"]):
                if not self.landed:
                    self.notify(6, "Landing detected")
                self.landed = True
        else:
            self._low_since = None

    def _auto_disarm(self, t_s: float) -> None:
        if not self.armed:
            self._auto_disarm_since = None
            return
        p = self.params
        if self._taken_off and float(p["COM_DISARM_LAND"]) > 0:
            delay, cond, why = float(p["COM_DISARM_LAND"]), self.landed, "land"
        elif not self._taken_off and float(p["COM_DISARM_PRFLT"]) > 0:
            delay, cond, why = float(p["COM_DISARM_PRFLT"]), True, "preflight"
        else:
            self._auto_disarm_since = None
            return
        if not cond:
            self._auto_disarm_since = None
            return
        if self._auto_disarm_since is None:
            self._auto_disarm_since = t_s
        if t_s - self._auto_disarm_since >= delay:
            self.disarm(t_s, why)

    def _stick_override(self, t_s: float) -> None:
        """Commander: COM_RC_OVERRIDE lets stick movement switch auto/offboard to Position mode."""
        if not self.armed or self.failsafe_action > Action.WARN or not self._sticks_moved(t_s):
            return
        bits = int(self.params["COM_RC_OVERRIDE"])
        if (self.nav in _AUTO_MODES and bits & 1) or (self.nav == Nav.OFFBOARD and bits & 2):
            if self.request_mode(t_s, Nav.POSCTL, "sticks") == MAV_RESULT_ACCEPTED:
                self.notify(4, "Pilot took over using sticks")

    def _mode_fallback(self, mode: Nav) -> Action:
        """Failsafe::checkModeFallback (failsafe.cpp)."""
        action = Action.NONE
        if OFFB in self.invalid and OFFB in REQUIREMENTS[mode]:
            action = _OBL_ACTION[int(self.params["COM_OBL_RC_ACT"])]
            if action == Action.DISARM:
                return action
            mode = _ACTION_MODE.get(action, mode)
        if int(self.params["COM_POSCTL_NAVL"]) == 0:
            if mode == Nav.POSCTL and missing_requirements(mode, self.invalid):
                action, mode = Action.FALLBACK_ALTCTL, Nav.ALTCTL
            if mode == Nav.ALTCTL and missing_requirements(mode, self.invalid):
                action, mode = Action.FALLBACK_STAB, Nav.STAB
        elif mode == Nav.POSCTL and missing_requirements(mode, self.invalid):
            action, mode = Action.LAND, Nav.AUTO_LAND
            if missing_requirements(mode, self.invalid):
                action, mode = Action.DESCEND, Nav.DESCEND
        if missing_requirements(mode, self.invalid) and action != Action.TERMINATE:
            action = Action.RTL
        return action

    def _failsafe(self, t_s: float, est: Estimate) -> None:
        """FailsafeBase::update (framework.cpp), for the conditions the mock simulates."""
        if self.armed != self._last_armed:
            self._actions = {k: v for k, v in self._actions.items() if v[1] == WHEN_CLEARS}
            self._takeover = False
        mode_updated = self._mode_updated or self.user_mode != self._last_user_mode
        self._mode_updated = False
        if mode_updated or self._takeover:
            self._actions = {k: v for k, v in self._actions.items() if v[1] != ON_MODE_CHANGE_OR_DISARM}

        checks: dict[str, tuple[Action, str]] = {}
        if not self.manual_control_lost(t_s):
            self._manual_lost_at_arming = False  # failsafe.cpp: RC becomes required once regained
        rcl = int(self.params["NAV_RCL_ACT"])
        except_bits = int(self.params["COM_RCL_EXCEPT"])
        excepted = ((self.user_mode == Nav.AUTO_LOITER and except_bits & 2)
                    or (self.user_mode == Nav.OFFBOARD and except_bits & 4))
        stick_input = int(self.params["COM_RC_IN_MODE"]) != 4  # failsafe.cpp: StickInputDisabled
        if (stick_input and self.manual_control_lost(t_s) and self._sticks_ever and not self._manual_lost_at_arming
                and rcl in _RCL_ACTION and not excepted):
            a = _RCL_ACTION[rcl]
            checks["manual_control_loss"] = (a, WHEN_CLEARS if a == Action.HOLD else ON_MODE_CHANGE_OR_DISARM)
        fb = self._mode_fallback(self.user_mode)
        if fb != Action.NONE:
            checks["mode_fallback"] = (fb, WHEN_CLEARS)
        # add / update failing checks; cleared checks go if their clear condition says so
        for key, (action, clear) in checks.items():
            self._actions[key] = (action, clear, True)
        for key in list(self._actions):
            if key not in checks:
                action, clear, _ = self._actions[key]
                if clear == WHEN_CLEARS:
                    del self._actions[key]
                else:
                    self._actions[key] = (action, clear, False)

        if not self.armed:
            self._set_action(t_s, Action.NONE)
            self.nav = self.user_mode
            self._last_user_mode = self.user_mode
            return
        selected = max((a for a, _, _ in self._actions.values()), default=Action.NONE)
        want_switch = mode_updated and self.failsafe_action == selected
        if selected in (Action.HOLD, Action.RTL, Action.LAND, Action.DESCEND) and (
                self._takeover or want_switch or self._sticks_moved(t_s)):
            if not self._takeover and self._sticks_moved(t_s):
                self.user_mode = Nav.POSCTL
                self.notify(6, "Pilot took over using sticks")
            selected = Action.WARN
            self._takeover = True
            fb = self._mode_fallback(self.user_mode)
            if fb > selected:
                selected = fb
        else:
            self._takeover = self._takeover and selected <= Action.WARN
        if selected in _CHAIN:
            for candidate in _CHAIN[_CHAIN.index(selected):]:
                if self.can_run_no_manual(_ACTION_MODE[candidate]):
                    selected = candidate
                    break
            else:
                selected = Action.TERMINATE
        self._set_action(t_s, selected)
        if selected == Action.DISARM:
            self.disarm(t_s, "failsafe", force=True)
        elif selected == Action.TERMINATE:
            self.terminated = True
        self.nav = _ACTION_MODE.get(selected, self.user_mode)
        self._last_user_mode = self.user_mode

    def can_run_no_manual(self, nav: Nav) -> bool:
        """FailsafeBase::modeCanRun: manual control is not a requirement there."""
        return not missing_requirements(nav, self.invalid)

    def _set_action(self, t_s: float, action: Action) -> None:
        if action > self.failsafe_action and action > Action.WARN:
            target = _ACTION_MODE.get(action)
            what = nav_name(target) if target is not None else action.name.title()
            cause = "offboard control lost" if OFFB in self.invalid and self.user_mode == Nav.OFFBOARD else (
                "no valid position" if LPOS in self.invalid else "manual control lost")
            self.notify(2, f"Failsafe activated: {cause}: switching to {what}")
        self.failsafe_action = action

    # ----------------------------------------------------------------------- control
    def control(self, t_s: float, est: Estimate, dt_s: float, run_position: bool) -> ControlOutput:
        """Inner loop step (and the position loop when ``run_position``): torques and thrust."""
        if not self.armed or self.terminated:
            self.last_thrust_norm = 0.0
            return ControlOutput(0.0, np.zeros(3), 0.0, est.q_enu_flu, np.zeros(3))
        if self.nav != self._mode_entry_nav:
            self._enter_mode(est)
        nav = self.nav
        sp = self.offboard
        if nav == Nav.OFFBOARD and sp.kind == "rates":
            rate_sp = sp.rates_flu_rad_s
            torque = self.rate_loop.update(est.omega_flu_rad_s, rate_sp, dt_s, self.landed)
            return self._out(sp.thrust_norm, torque, est.q_enu_flu, rate_sp)
        if nav == Nav.OFFBOARD and sp.kind == "attitude":
            q_d, thrust = sp.q_d_enu_flu, sp.thrust_norm
        else:
            if run_position or self._pos_t is None:
                self._att_sp = self._position_modes(t_s, est)
            q_d, thrust = self._att_sp.q_d_enu_flu, self._att_sp.thrust_norm
        yaw_ff = sp.yaw_rate_enu_rad_s if nav == Nav.OFFBOARD else 0.0
        out = self.inner.step(est.q_enu_flu, est.omega_flu_rad_s, q_d, dt_s, self.landed, yawspeed_ff_rad_s=yaw_ff)
        return self._out(thrust, out.torque_flu_nm, q_d, out.rate_sp_flu_rad_s)

    def _out(self, thrust_norm: float, torque, q_d, rate_sp) -> ControlOutput:
        thr = min(1.0, max(0.0, float(thrust_norm)))
        self.last_thrust_norm = thr
        return ControlOutput(self.thrust_n_from_norm(thr), np.asarray(torque, float), thr, q_d, np.asarray(rate_sp))

    def _enter_mode(self, est: Estimate) -> None:
        prev = self._mode_entry_nav
        self._mode_entry_nav = self.nav
        self._hold_sp = est.p_enu_m.copy()
        self._yaw_sp = float(euler_from_quat(est.q_enu_flu)[2])
        if self.nav == Nav.AUTO_TAKEOFF:
            base = self.home_enu_m[2] if self.home_enu_m is not None else est.p_enu_m[2]
            alt = self._takeoff_alt_m if self._takeoff_alt_m is not None else float(self.params["MIS_TAKEOFF_ALT"])
            self._takeoff_target_z = base + alt
        if prev in (Nav.OFFBOARD, None) or self.nav in (Nav.AUTO_LAND, Nav.DESCEND):
            self.pos_ctrl.reset()
            self._hold_sp = est.p_enu_m.copy()

    def _position_modes(self, t_s: float, est: Estimate) -> ControlOutput:
        p = self.params
        dt = 0.02 if self._pos_t is None else min(0.1, max(1e-3, t_s - self._pos_t))
        self._pos_t = t_s
        a_meas = np.zeros(3) if self._prev_v is None else (est.v_enu_m_s - self._prev_v) / dt
        self._prev_v = est.v_enu_m_s.copy()
        nan = float("nan")
        s = self.sticks if not self.manual_control_lost(t_s) else Sticks()
        nav = self.nav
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
        elif nav == Nav.OFFBOARD and self.offboard.kind in ("position", "velocity"):
            sp = self.offboard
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
                self.user_mode = Nav.AUTO_LOITER  # navigator: takeoff -> loiter
                self._mode_updated = True
                self.notify(6, "Takeoff complete, holding")
        elif nav in (Nav.AUTO_LAND, Nav.DESCEND):
            p_sp[2], v_ff[2] = nan, -float(p["MPC_LAND_SPEED"])
            if nav == Nav.DESCEND:
                tilt = (0.0, 0.0)
        elif nav == Nav.AUTO_RTL and self.home_enu_m is not None:
            p_sp[:2] = self.home_enu_m[:2]
            if np.hypot(*(est.p_enu_m[:2] - self.home_enu_m[:2])) < 1.0:
                p_sp[2], v_ff[2] = nan, -float(p["MPC_LAND_SPEED"])
        landing = nav in (Nav.AUTO_LAND, Nav.DESCEND) or (nav == Nav.AUTO_RTL and not math.isfinite(p_sp[2]))
        if landing and self.ground_contact:
            # mc_pos_control: with ground contact while landing, cut the thrust to minimum
            return ControlOutput(0.0, np.zeros(3), float(p["MPC_THR_MIN"]), quat_from_euler(0.0, 0.0, yaw),
                                 np.zeros(3))
        if self.landed and not wants_up:
            self.pos_ctrl.reset()
            return ControlOutput(0.0, np.zeros(3), 0.0, quat_from_euler(0.0, 0.0, yaw), np.zeros(3))
        if tilt is not None:
            # xy from the sticks (attitude), z from the vertical loop only (no xy feedback).
            p_z = np.array([nan, nan, p_sp[2]])
            v_z = np.array([0.0, 0.0, est.v_enu_m_s[2]])
            tgt = self.pos_ctrl.update(np.array([0.0, 0.0, est.p_enu_m[2]]), v_z, a_meas * [0, 0, 1], yaw,
                                       p_z, v_ff * [0, 0, 1], None, self._yaw_sp, dt, self.landed)
            q_d = quat_from_euler(tilt[0], tilt[1], self._yaw_sp)
            cos_tilt = max(0.5, math.cos(tilt[0]) * math.cos(tilt[1]))
            thrust = tgt.thrust_vec_enu[2] / cos_tilt
            if nav in (Nav.STAB, Nav.MANUAL):  # manual thrust: hover at mid-stick
                h = self.pos_ctrl.hover_thrust
                thrust = s.throttle * 2 * h if s.throttle < 0.5 else h + (s.throttle - 0.5) * 2 * (1 - h)
            return ControlOutput(0.0, np.zeros(3), float(thrust), q_d, np.zeros(3))
        tgt = self.pos_ctrl.update(est.p_enu_m, est.v_enu_m_s, a_meas, yaw, p_sp, v_ff, None, self._yaw_sp, dt,
                                   self.landed)
        return ControlOutput(0.0, np.zeros(3), tgt.thrust, tgt.q_d_enu_flu, np.zeros(3))


def _dz(x: float, deadzone: float = 0.1) -> float:
    """Stick dead zone (PX4 MPC_HOLD_DZ = 0.1), rescaled to keep full deflection at 1."""
    if abs(x) <= deadzone:
        return 0.0
    return math.copysign((abs(x) - deadzone) / (1.0 - deadzone), x)

