"""PX4's failsafe state machine, for the conditions the mock simulates.

Follows src/modules/commander/failsafe/{failsafe,framework}.cpp (commits in docs/sitl_mock.md):
offboard loss (``offboard_control_signal_lost`` after COM_OF_LOSS_T, offboardCheck.cpp) maps
COM_OBL_RC_ACT to an action (0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold,
6 Terminate, 7 Disarm) through ``checkModeFallback``; every action falls through the chain
PosCtrl -> AltCtrl -> Stab -> Hold -> RTL -> Land -> Descend -> Terminate until a mode can run;
mode-fallback actions clear when the condition clears; stick movement (COM_RC_STICK_OV) takes
over from Hold/RTL/Land/Descend into Position mode; manual-control loss uses NAV_RCL_ACT unless
control was already absent at arming.

Pure logic, no clocks: :meth:`Failsafe.update` is FailsafeBase::update, called by the commander
on every tick with the vehicle's state; it returns the (possibly taken-over) user intended mode,
and :attr:`Failsafe.action` / :meth:`Failsafe.nav` say what the vehicle flies.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Callable

from sitl_mock.nav_states import LPOS, OFFB, REQUIREMENTS, Nav, missing_requirements, nav_name
from sitl_mock.params import ParamStore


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


#: the nav_state an action flies (actions without one keep the user's mode)
ACTION_MODE = {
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
_TAKEOVER_ACTIONS = (Action.HOLD, Action.RTL, Action.LAND, Action.DESCEND)
WHEN_CLEARS, ON_MODE_CHANGE_OR_DISARM = "when_condition_clears", "on_mode_change_or_disarm"


class Failsafe:
    """FailsafeBase + Failsafe (see the module docstring). ``notify(severity, text)`` gets the
    STATUSTEXT PX4 would send ("Failsafe activated: ...", "Pilot took over using sticks")."""

    def __init__(self, params: ParamStore, notify: Callable[[int, str], None]):
        self.params = params
        self.notify = notify
        self.action = Action.NONE  # the selected action (what the vehicle does now)
        self.manual_lost_at_arming = True  # set by the commander on arming
        self._actions: dict[str, tuple[Action, str, bool]] = {}
        self._takeover = False

    def nav(self, user_mode: Nav) -> Nav:
        """The nav_state flown: the action's mode, else the user's."""
        return ACTION_MODE.get(self.action, user_mode)

    def mode_fallback(self, mode: Nav, invalid: frozenset[str]) -> Action:
        """Failsafe::checkModeFallback (failsafe.cpp)."""
        action = Action.NONE
        if OFFB in invalid and OFFB in REQUIREMENTS[mode]:
            action = _OBL_ACTION[int(self.params["COM_OBL_RC_ACT"])]
            if action == Action.DISARM:
                return action
            mode = ACTION_MODE.get(action, mode)
        if int(self.params["COM_POSCTL_NAVL"]) == 0:
            if mode == Nav.POSCTL and missing_requirements(mode, invalid):
                action, mode = Action.FALLBACK_ALTCTL, Nav.ALTCTL
            if mode == Nav.ALTCTL and missing_requirements(mode, invalid):
                action, mode = Action.FALLBACK_STAB, Nav.STAB
        elif mode == Nav.POSCTL and missing_requirements(mode, invalid):
            action, mode = Action.LAND, Nav.AUTO_LAND
            if missing_requirements(mode, invalid):
                action, mode = Action.DESCEND, Nav.DESCEND
        if missing_requirements(mode, invalid) and action != Action.TERMINATE:
            action = Action.RTL
        return action

    def update(self, *, armed: bool, armed_changed: bool, user_mode: Nav, mode_updated: bool,
               invalid: frozenset[str], manual_lost: bool, sticks_ever: bool, sticks_moved: bool) -> Nav:
        """FailsafeBase::update (framework.cpp): selects :attr:`action`; returns the user intended
        mode, which a stick takeover changes to Position."""
        if armed_changed:
            self._actions = {k: v for k, v in self._actions.items() if v[1] == WHEN_CLEARS}
            self._takeover = False
        if mode_updated or self._takeover:
            self._actions = {k: v for k, v in self._actions.items() if v[1] != ON_MODE_CHANGE_OR_DISARM}

        checks: dict[str, tuple[Action, str]] = {}
        if not manual_lost:
            self.manual_lost_at_arming = False  # failsafe.cpp: RC becomes required once regained
        rcl = int(self.params["NAV_RCL_ACT"])
        except_bits = int(self.params["COM_RCL_EXCEPT"])
        excepted = ((user_mode == Nav.AUTO_LOITER and except_bits & 2)
                    or (user_mode == Nav.OFFBOARD and except_bits & 4))
        stick_input = int(self.params["COM_RC_IN_MODE"]) != 4  # failsafe.cpp: StickInputDisabled
        if (stick_input and manual_lost and sticks_ever and not self.manual_lost_at_arming
                and rcl in _RCL_ACTION and not excepted):
            a = _RCL_ACTION[rcl]
            checks["manual_control_loss"] = (a, WHEN_CLEARS if a == Action.HOLD else ON_MODE_CHANGE_OR_DISARM)
        fb = self.mode_fallback(user_mode, invalid)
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

        if not armed:
            self._set_action(Action.NONE, user_mode, invalid)
            return user_mode
        selected = max((a for a, _, _ in self._actions.values()), default=Action.NONE)
        want_switch = mode_updated and self.action == selected
        if selected in _TAKEOVER_ACTIONS and (self._takeover or want_switch or sticks_moved):
            if not self._takeover and sticks_moved:
                user_mode = Nav.POSCTL
                self.notify(6, "Pilot took over using sticks")
            selected = Action.WARN
            self._takeover = True
            fb = self.mode_fallback(user_mode, invalid)
            if fb > selected:
                selected = fb
        else:
            self._takeover = self._takeover and selected <= Action.WARN
        if selected in _CHAIN:
            for candidate in _CHAIN[_CHAIN.index(selected):]:
                # FailsafeBase::modeCanRun: manual control is not a requirement there
                if not missing_requirements(ACTION_MODE[candidate], invalid):
                    selected = candidate
                    break
            else:
                selected = Action.TERMINATE
        self._set_action(selected, user_mode, invalid)
        return user_mode

    def _set_action(self, action: Action, user_mode: Nav, invalid: frozenset[str]) -> None:
        if action > self.action and action > Action.WARN:
            target = ACTION_MODE.get(action)
            what = nav_name(target) if target is not None else action.name.title()
            cause = "offboard control lost" if OFFB in invalid and user_mode == Nav.OFFBOARD else (
                "no valid position" if LPOS in invalid else "manual control lost")
            self.notify(2, f"Failsafe activated: {cause}: switching to {what}")
        self.action = action
