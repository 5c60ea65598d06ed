"""PX4's commander, as the mock runs it: arming, mode changes, home, auto-disarm, stick override.

Pure logic, no I/O and no clocks: every method takes the time ``t_s`` (vehicle/simulation time)
and the estimate (:class:`sitl_mock.estimator.Ekf2Estimate`). Frames inside: the estimator's
local frame with ENU axes, FLU body; MAVLink's NED/FRD is converted in ``sitl_mock.mavlink_rx``.

PX4 sources followed (PX4-Autopilot main, files read at the commits named in docs/sitl_mock.md):

- Arming and mode changes: src/modules/commander/Commander.cpp (``arm``/``disarm``,
  VEHICLE_CMD_DO_SET_MODE -> UserModeIntention::change: any mode while disarmed, only a mode that
  can run while armed; a refused command is answered TEMPORARILY_REJECTED), arming allowed only
  if the current mode can run (HealthAndArmingChecks ``canArm``), modes flagged
  ``mode_req_prevent_arming`` never arm; a MAVLink arm command runs the checks even when forced
  (21196 forces only a disarm); disarming in the air is refused unless forced.
- Failsafe: :mod:`sitl_mock.failsafe` (run from :meth:`Commander.update`); land detection:
  :mod:`sitl_mock.land_detector`; mode requirements: :mod:`sitl_mock.nav_states`.
- Stick override outside failsafes: COM_RC_OVERRIDE (bit 0 auto modes, bit 1 offboard).
- Auto-disarm: COM_DISARM_LAND after landing, COM_DISARM_PRFLT if no take-off since arming.

What the vehicle then flies in each nav_state is :mod:`sitl_mock.flight_modes`.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from sitl_mock.estimator import Ekf2Estimate
from sitl_mock.failsafe import Action, Failsafe
from sitl_mock.flight_modes import OffboardTarget, Sticks
from sitl_mock.land_detector import MulticopterLandDetector
from sitl_mock.nav_states import (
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

_AUTO_MODES = {Nav.AUTO_LOITER, Nav.AUTO_RTL, Nav.AUTO_TAKEOFF, Nav.AUTO_LAND}
_REQ_TEXT = {  # (order, text)
    LPOS: (0, "no local position"), LPOS_RELAXED: (0, "no local position"), GPOS: (1, "no global position"),
    LALT: (2, "no altitude"), OFFB: (3, "no offboard signal"), HOME: (4, "no home"),
    MANUAL_CTL: (5, "no manual control"), ATT: (6, "no attitude"),
}
_DISARM_TEXT = {"command": "Disarmed by external command", "land": "Disarmed by auto disarm on land",
                "preflight": "Disarmed by auto preflight disarming", "failsafe": "Disarmed by failsafe"}


class Commander:
    """The vehicle's status and what changes it (see the module docstring).

    ``notify(severity, text)`` receives every STATUSTEXT the vehicle would send (severity is the
    MAV_SEVERITY value). ``on_arm()`` runs on every arming (the controllers reset their state).
    State read by the flight modes and telemetry: ``armed``, ``terminated``, ``user_mode``,
    ``nav`` (the nav_state flown), ``landed``, ``ground_contact``, ``home_enu_m``,
    ``offboard`` (the latest offboard setpoint), ``sticks``, ``takeoff_alt_m``.
    """

    def __init__(self, params: ParamStore, notify: Callable[[int, str], None],
                 on_arm: Callable[[], None] = lambda: None):
        self.params = params
        self.notify = notify
        self.on_arm = on_arm
        self.failsafe = Failsafe(params, notify)
        self.land_detector = MulticopterLandDetector(params)
        self.armed = False
        self.terminated = False
        self.user_mode = Nav.AUTO_LOITER
        self.nav = Nav.AUTO_LOITER
        self._taken_off = False
        self._auto_disarm_since: float | None = None
        self.offboard = OffboardTarget()
        self.sticks = Sticks()
        self._sticks_t = -math.inf
        self.sticks_ever = False
        self._last_user_mode = self.user_mode
        self._mode_updated = False
        self._last_armed = False
        self.home_enu_m: np.ndarray | None = None
        self.takeoff_alt_m: float | None = None  # NAV_TAKEOFF's altitude above home, None: MIS_TAKEOFF_ALT
        self.invalid: frozenset[str] = frozenset()

    @property
    def landed(self) -> bool:
        return self.land_detector.landed

    @property
    def ground_contact(self) -> bool:
        return self.land_detector.ground_contact

    @property
    def failsafe_action(self) -> Action:
        return self.failsafe.action

    # ----------------------------------------------------------------------- inputs
    def set_offboard(self, t_s: float, **fields) -> None:
        """A fresh offboard setpoint (SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED)."""
        self.offboard = OffboardTarget(t_s=t_s, **fields)

    def set_sticks(self, t_s: float, sticks: Sticks) -> None:
        self.sticks = sticks
        self._sticks_t = t_s
        self.sticks_ever = True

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
    def _invalid(self, t_s: float, est: Ekf2Estimate) -> frozenset[str]:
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

    def can_arm_now(self, t_s: float) -> bool:
        """SYS_STATUS's PREARM_CHECK: the current mode could arm."""
        return PREVENT_ARM not in REQUIREMENTS[self.nav] and self.can_run(self.nav, t_s)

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
        self.failsafe.manual_lost_at_arming = self.manual_control_lost(t_s)
        self.on_arm()
        self.notify(6, "Armed by external command")
        return MAV_RESULT_ACCEPTED

    def disarm(self, t_s: float, why: str, force: bool = False) -> int:
        if not self.armed:
            return MAV_RESULT_ACCEPTED
        if not force and not self.landed and why == "command":
            self.notify(4, "Disarming denied: not landed")
            return MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = False
        self.notify(6, _DISARM_TEXT.get(why, f"Disarmed ({why})"))
        return MAV_RESULT_ACCEPTED

    def request_mode(self, t_s: float, nav: Nav) -> int:
        """UserModeIntention::change: always while disarmed; armed only if the mode can run."""
        allowed = not self.armed or self.can_run(nav, t_s)
        if not allowed and nav == Nav.POSCTL and int(self.params["COM_POSCTL_NAVL"]) == 0:
            allowed = self.can_run(Nav.ALTCTL, t_s)
        if not allowed:
            self.notify(4, f"Switching to {nav_name(nav)} is currently not possible: {self._why_not(nav, t_s)}")
            return MAV_RESULT_TEMPORARILY_REJECTED
        if nav == Nav.AUTO_TAKEOFF:
            self.takeoff_alt_m = None
        self.user_mode = nav
        self._mode_updated = True
        return MAV_RESULT_ACCEPTED

    def request_takeoff(self, t_s: float, altitude_m: float | None) -> int:
        res = self.request_mode(t_s, Nav.AUTO_TAKEOFF)
        if res == MAV_RESULT_ACCEPTED:
            self.takeoff_alt_m = altitude_m
        return res

    def takeoff_complete(self) -> None:
        """Navigator: take-off altitude reached, switch to Hold."""
        self.user_mode = Nav.AUTO_LOITER
        self._mode_updated = True
        self.notify(6, "Takeoff complete, holding")

    # ----------------------------------------------------------------------- commander tick
    def update(self, t_s: float, est: Ekf2Estimate, on_ground: bool, thrust_norm: float,
               hover_thrust_norm: float) -> None:
        """Commander step (PX4 runs it at ~100 Hz): land detector, failsafe, auto-disarm.

        ``thrust_norm``: the last collective thrust setpoint and ``hover_thrust_norm`` the hover
        thrust estimate (the land detector's inputs, from :mod:`sitl_mock.flight_modes`)."""
        self.invalid = self._invalid(t_s, est)
        was_landed = self.landed
        self.land_detector.update(t_s, self.armed, on_ground, thrust_norm, hover_thrust_norm)
        if self.armed and not on_ground:
            self._taken_off = True
        if self.armed and self.landed and not was_landed:
            self.notify(6, "Landing detected")
        if self.home_enu_m is None and est.global_valid:
            self.home_enu_m = est.p_enu_m.copy()
        if self.armed and not self._last_armed and est.global_valid:
            self.home_enu_m = est.p_enu_m.copy()  # home is set on arming
        self._stick_override(t_s)
        self._failsafe(t_s)
        self._auto_disarm(t_s)
        self._last_armed = self.armed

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
            if self.request_mode(t_s, Nav.POSCTL) == MAV_RESULT_ACCEPTED:
                self.notify(4, "Pilot took over using sticks")

    def _failsafe(self, t_s: float) -> None:
        """Runs :class:`sitl_mock.failsafe.Failsafe` and applies its action."""
        mode_updated = self._mode_updated or self.user_mode != self._last_user_mode
        self._mode_updated = False
        self.user_mode = self.failsafe.update(
            armed=self.armed, armed_changed=self.armed != self._last_armed, user_mode=self.user_mode,
            mode_updated=mode_updated, invalid=self.invalid, manual_lost=self.manual_control_lost(t_s),
            sticks_ever=self.sticks_ever, sticks_moved=self._sticks_moved(t_s))
        if self.failsafe_action == Action.DISARM:
            self.disarm(t_s, "failsafe", force=True)
        elif self.failsafe_action == Action.TERMINATE:
            self.terminated = True
        self.nav = self.failsafe.nav(self.user_mode)
        self._last_user_mode = self.user_mode
