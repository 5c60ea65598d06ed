"""The controller's configuration as frozen dataclasses (what companion/control consumes).

Dataclasses only: no YAML, no I/O. ``companion.config`` reads and validates a controller file
(``configs/sim.yaml``, ``configs/vehicle.yaml``) into these, through ``companion.validate``;
the rules (ranges, the stability conditions of Appendix B) are declared there, the defaults here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TANH1_INV = 1.0 / math.tanh(1.0)
THRUST_UNITS = ("newton", "normalized")
GAIN_UNITS = ("output", "acceleration")
#: default hover_thrust_range as fractions of output.thrust_max
HOVER_RANGE_DEFAULT_FRAC = (0.1, 0.6)


@dataclass(frozen=True)
class RbfParams:
    """RBF network of eq (11): ``neurons`` Gaussian units of width ``width`` (dimensionless, in the
    normalised input space), weights initialised to ``weight_init``, centres uniform in
    ``[-centre_half_range, centre_half_range]^9`` from ``seed``. ``input_scale`` = (e, e_dot, ref)
    scales: the 9 inputs ``[e, e_dot, ref]`` enter as ``tanh(x / scale)`` (see rbfn.py)."""

    neurons: int = 70
    width: float = 1.0
    weight_init: float = 0.01
    centre_half_range: float = 0.5
    seed: int = 1
    input_scale: tuple[float, float, float] = (1.0, 1.0, 10.0)


@dataclass(frozen=True)
class SubsystemParams:
    """Gains of one 3-axis Neural-FxSMC subsystem (position eq 15-19 or attitude eq 20-22).

    Per-axis vectors are tuples of 3, except ``rho1`` / ``rho2``: read-only (3,) arrays, so that
    ``dt / rho`` works per axis (a scalar in YAML is broadcast; the paper's rho is a scalar).
    ``lam`` is the diagonal of Lambda (k3 of eq 12; > 0, what Appendix B needs),
    ``m`` the chi exponent gain (> 1/tanh(1)), ``xi_floor`` >= 0 a floor on Xi used inside the
    update laws only (0 reproduces eq 19/22 exactly; see docs/paper.md, "stall at rest").
    ``gain_unit``: ``"output"`` (Lambda, 1/rho in the output unit, the paper's) or
    ``"acceleration"`` (Lambda in (m/s^2)/m, 1/rho in m/s^2 units, converted inside the controller
    by m_hat = hover_hat / g). ``hover_thrust_range``: (lo, hi) of the hover thrust in the output
    unit (clamp of hover_hat; the airframes the validation covers), None for attitude.
    ``accel_feedforward``: + m_hat a_ref (deviation, cascade.py). ``accel_feedback``: per axis
    (ENU x, y, z) K_a, dimensionless ((m/s^2) of command per (m/s^2) of measured acceleration),
    ``accel_lpf_hz`` the low-pass of that measurement (Hz): ``u_p -= m_hat K_a a_f``, a deviation
    from eq (18) (companion/control/accel_feedback.py; (0, 0, 0) = the paper exactly).
    """

    k1: tuple[float, float, float]
    k2: tuple[float, float, float]
    r1: float
    r2: float
    lam: tuple[float, float, float]
    m: tuple[float, float, float]
    alpha: float
    beta: float
    rho1: np.ndarray
    rho2: np.ndarray
    varsigma: float
    xi_floor: float
    rbf: RbfParams
    gain_unit: str = "output"
    hover_thrust_range: tuple[float, float] | None = None
    accel_feedforward: bool = False
    accel_feedback: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_lpf_hz: float = 5.0


@dataclass(frozen=True)
class OutputParams:
    """Actuator limits. ``thrust_unit`` is ``"newton"`` or ``"normalized"`` (0..1, what PX4 takes);
    the position gains and ``thrust_min/max`` are in that unit. The controller never uses mass or
    gravity. ``tilt_max_deg`` limits the angle between the thrust vector and ENU z (up).
    ``torque_max_nm`` bounds |torque| per FLU body axis (attitude subsystem)."""

    thrust_unit: str
    thrust_min: float
    thrust_max: float
    tilt_max_deg: float
    torque_max_nm: tuple[float, float, float]


@dataclass(frozen=True)
class ControllerConfig:
    """The whole cascade: output limits, position and attitude subsystems; ``source`` = file path."""

    output: OutputParams
    position: SubsystemParams
    attitude: SubsystemParams
    source: str = ""
