"""The inner loops under the position loop, as transfer functions (numpy only, no I/O): what
`companion.control.margins` closes the linearised position loop around.

- :class:`LagModel`: a first-order lag (a measured inner loop, or the motors on z);
- :class:`PX4AttitudeModel`: PX4's attitude P + rate PID about one tilt axis, with its default
  gains (:data:`PX4_DEFAULTS`) on an airframe of given tilt authority.

Each has ``tf()`` -> ``(num, den)`` polynomial coefficients in s, highest power first, and
``describe()`` -> one line for reports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LagModel:
    """A first-order lag ``1 / (tau s + 1)`` (a measured inner loop, or the motors on z)."""

    tau_s: float

    def tf(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.array([1.0]), np.array([self.tau_s, 1.0])) if self.tau_s > 0 else (np.array([1.0]), np.array([1.0]))

    def describe(self) -> str:
        return f"first-order lag {self.tau_s * 1e3:.0f} ms"


#: PX4's defaults (src/modules/mc_att_control/mc_att_control_params.c, mc_rate_control_params.yaml,
#: PX4 v1.12-v1.15): MC_ROLL_P 6.5 (rad/s per rad); MC_ROLLRATE_P 0.15, _I 0.2, _D 0.003, _K 1
#: (normalized torque per rad/s); IMU_DGYRO_CUTOFF 30 Hz (the D term's filter).
PX4_DEFAULTS = {"MC_ROLL_P": 6.5, "MC_ROLLRATE_P": 0.15, "MC_ROLLRATE_I": 0.2, "MC_ROLLRATE_D": 0.003,
                "MC_ROLLRATE_K": 1.0, "IMU_DGYRO_CUTOFF": 30.0}


@dataclass(frozen=True)
class PX4AttitudeModel:
    """PX4's attitude P + rate PID about one tilt axis, ``theta / theta_d``:
    ``omega_sp = att_p (theta_d - theta)``, angular acceleration
    ``M(s) [(rate_p + rate_i / s)(omega_sp - omega) - rate_d F(s) s omega]`` with the D term on
    the measured rate through ``F = w_c / (s + w_c)`` and the motors ``M = 1 / (motor_tau s + 1)``.
    Gains in angular-acceleration units (1/s, 1/s^2, 1): PX4's normalized-torque gains times the
    airframe's authority (rad/s^2 per unit of normalized torque), see :meth:`px4_defaults`."""

    att_p: float = 6.5
    rate_p: float = 18.0
    rate_i: float = 12.0
    rate_d: float = 0.15
    dterm_cutoff_hz: float = 30.0
    motor_tau_s: float = 0.0

    @classmethod
    def px4_defaults(cls, authority_rad_s2: float, motor_tau_s: float = 0.0) -> "PX4AttitudeModel":
        """:data:`PX4_DEFAULTS` on an airframe with ``authority_rad_s2`` of angular acceleration per
        unit of normalized torque (max torque / inertia)."""
        k = PX4_DEFAULTS["MC_ROLLRATE_K"] * authority_rad_s2
        return cls(PX4_DEFAULTS["MC_ROLL_P"], k * PX4_DEFAULTS["MC_ROLLRATE_P"], k * PX4_DEFAULTS["MC_ROLLRATE_I"],
                   k * PX4_DEFAULTS["MC_ROLLRATE_D"], PX4_DEFAULTS["IMU_DGYRO_CUTOFF"], motor_tau_s)

    def tf(self) -> tuple[np.ndarray, np.ndarray]:
        wc = 2.0 * math.pi * self.dterm_cutoff_hz
        mn, md = np.array([1.0]), (np.array([self.motor_tau_s, 1.0]) if self.motor_tau_s > 0 else np.array([1.0]))
        pi = np.array([self.rate_p, self.rate_i])  # (Kp s + Ki) / s
        lp = np.array([1.0, wc])  # s + w_c
        # omega / omega_sp = M PI / (s + M PI + M Kd F s), times Md s (s + w_c) above and below
        num_r = np.polymul(mn, np.polymul(pi, lp))
        den_r = np.polyadd(np.polyadd(np.polymul([1.0, 0.0, 0.0], np.polymul(md, lp)), num_r),
                           np.polymul(mn, [self.rate_d * wc, 0.0, 0.0]))
        # theta / theta_d = att_p R / (s + att_p R)
        num = self.att_p * num_r
        return num, np.polyadd(np.polymul([1.0, 0.0], den_r), num)

    def describe(self) -> str:
        return (f"PX4 attitude P {self.att_p:g} + rate PID {self.rate_p:.3g}/{self.rate_i:.3g}/{self.rate_d:.3g} "
                f"(rad/s^2 units), D filter {self.dterm_cutoff_hz:g} Hz, motors {self.motor_tau_s * 1e3:.0f} ms")
