"""PX4's multicopter land detector, simplified (src/modules/land_detector/MulticopterLandDetector.cpp).

Landed after LNDMC_TRIG_TIME on the ground with a low collective thrust (below MPC_THR_MIN plus
30 % of the way to the hover thrust); in the air as soon as the vehicle leaves the ground. While
disarmed the vehicle on the ground is landed. ``ground_contact`` is what PX4 calls ground contact
(mc_pos_control cuts the thrust with it while landing); here it is the plant's contact.
Pure logic: times in seconds of vehicle time, thrust normalised [0, 1].
"""

from __future__ import annotations

from sitl_mock.params import ParamStore


class MulticopterLandDetector:
    """``landed`` / ``ground_contact`` from the commander's tick (see the module docstring)."""

    def __init__(self, params: ParamStore):
        self.params = params
        self.landed = True
        self.ground_contact = True
        self._low_since: float | None = None

    def update(self, t_s: float, armed: bool, on_ground: bool, thrust_norm: float, hover_thrust_norm: float) -> bool:
        """One detector step; returns ``landed``. ``thrust_norm``: the last collective thrust
        setpoint; ``hover_thrust_norm``: the hover-thrust estimate."""
        p = self.params
        self.ground_contact = on_ground
        thr_min = float(p["MPC_THR_MIN"])
        low = thrust_norm <= thr_min + (hover_thrust_norm - thr_min) * 0.3
        if not armed:
            self._low_since = None
            self.landed = on_ground or self.landed
        elif not on_ground:
            self.landed = False
            self._low_since = None
        elif low:
            self._low_since = t_s if self._low_since is None else self._low_since
            if t_s - self._low_since >= float(p["LNDMC_TRIG_TIME"]):
                self.landed = True
        else:
            self._low_since = None
        return self.landed
