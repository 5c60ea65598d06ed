"""Controller configuration: YAML -> validated, frozen dataclasses.

Every rejection raises :class:`companion.validate.ConfigError` naming the file, the key (dotted
path), the value found and the allowed range, e.g. ``position.r2 = 2.5: allowed 1 < r2 < r1 < 2``.
The dataclasses are in :mod:`companion.control.params` (re-exported here); the ranges are declared
once below, the defaults once on the dataclasses.

Layout of a controller file (``configs/sim.yaml``, ``configs/vehicle.yaml``)::

    output:    thrust_unit (newton | normalized), thrust_min, thrust_max, tilt_max_deg,
               torque_max_nm [3]
    position:  a Neural-FxSMC subsystem (eq 15-19)
    attitude:  a Neural-FxSMC subsystem (eq 20-22)

A subsystem has ``k1 [3], k2 [3], r1, r2`` (NFTSS, eq 15/20), ``lambda [3]`` (Lambda, the k3 of
eq 12), ``m [3]`` (exponent gain of chi), ``alpha, beta`` (chi, eq 6 form), ``rho1 [3], rho2 [3],
varsigma`` (update laws, eq 19/22; per axis, a number is broadcast: the paper's scalar rho is the
special case), ``xi_floor`` (documented deviation: floor on Xi inside the
update law only, 0 = the paper's law) and ``rbf`` (``neurons, width, weight_init,
centre_half_range, seed, input_scale: {e, e_dot, ref}``).

Units of the gains (``gain_unit``, position subsystem only):

- ``output`` (default, the paper's): Lambda, 1/rho1, 1/rho2 and the network's weights are in the
  output unit (newtons or normalized thrust for position; N m for attitude). configs/sim.yaml.
- ``acceleration``: Lambda is (m/s^2) per metre of S and 1/rho1, 1/rho2 are stated in m/s^2, so
  the linearised loop is the same on every airframe; the controller converts them to the output
  unit with ``m_hat = hover_hat / g`` (companion/control/neural_fxsmc.py, docs/paper.md "Gains in
  physical units"). ``hover_thrust_range: [lo, hi]`` (output unit) clamps ``hover_hat``.

Deviations from eq (18), position only, each off by default: ``accel_feedforward`` (+ m_hat a_ref)
and ``accel_feedback: [3]`` in [0, 2] with ``accel_lpf_hz`` in [0.5, 50] (default 0 and 5 Hz):
``- m_hat K_a a_f``, a_f the low-passed derivative of the estimated velocity (both need
``gain_unit: acceleration``; docs/paper.md "Acceleration feedback").

``hover_thrust_range`` (position, output unit; default ``[0.1, 0.6] * output.thrust_max``) is also
the range of airframes the validation checks the linearised loop on in the ``output`` unit.

Validation follows the stability proof (Appendix B with eq (19) substituted, docs/paper.md
"Validation"): Lambda > 0, rho1, rho2 > 0, varsigma > 0, K1, K2 > 0, 1 < r2 < r1 < 2,
m > 1/tanh(1), alpha, beta > 1; plus Routh-Hurwitz of the linearised position loop
(companion.control.margins.routh_hurwitz) at its stated operating point.
"""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np

from companion.control.params import (  # noqa: F401 (re-exported: the CLI and tests import them from here)
    GAIN_UNITS,
    HOVER_RANGE_DEFAULT_FRAC,
    TANH1_INV,
    THRUST_UNITS,
    ControllerConfig,
    OutputParams,
    RbfParams,
    SubsystemParams,
)
from companion.validate import POSITIVE, Choice, ConfigError, Flag, Num, Reader, Vec, default_of, load_yaml  # noqa: F401

# ----------------------------------------------------------------------------- the rules, declared once
R2 = Num(1.0, 2.0, lo_open=True, hi_open=True, allowed="1 < r2 < r1 < 2", doc="NFTSS exponent, eq (15)")
GAIN = Vec(POSITIVE, broadcast=True)  # k1, k2, rho1, rho2: per axis, > 0
LAMBDA = Vec(Num(0.0, None, lo_open=True, allowed="> 0 (Lambda positive definite, Appendix B)"), broadcast=True)
M_EXP = Vec(Num(TANH1_INV, None, lo_open=True, allowed=f"> 1/tanh(1) = {TANH1_INV:.4f}"), broadcast=True)
ALPHA = Num(1.0, None, lo_open=True, allowed="> 1 (alpha >> 1, eq 6)")
BETA = Num(1.0, None, lo_open=True, allowed="> 1 (beta >> 1, eq 6)")
VARSIGMA = Num(0.0, None, lo_open=True, allowed="> 0 (the leak of eq 19 bounds W_hat, Appendix B)")
XI_FLOOR = Num(0.0, None, allowed=">= 0")
XI_FLOOR_DEFAULT = 0.0  # the paper's law (no floor)
NEURONS = Num(1, 10000, integer=True)
SEED = Num(0, None, integer=True)
ANY = Num()
THRUST_MIN = Num(0.0, None, allowed=">= 0")
TILT_MAX_DEG = Num(0.0, 89.0, lo_open=True, allowed="(0, 89] degrees", unit="deg")
TORQUE_MAX_NM = Vec(POSITIVE, broadcast=True)
#: acceleration feedback (deviation from eq 18, companion/control/accel_feedback.py): K_a per axis,
#: dimensionless (m/s^2 per m/s^2; PX4's MPC_XY_VEL_D_ACC range), and the low-pass of the measurement
ACCEL_FEEDBACK = Vec(Num(0.0, 2.0, unit="(m/s^2)/(m/s^2)",
                         doc="K_a: u_p -= m_hat K_a a_f (a_f: d/dt of the estimated velocity, low-passed)"),
                     broadcast=True)
ACCEL_LPF_HZ = Num(0.5, 50.0, unit="Hz", doc="first-order low-pass of the measured acceleration (PX4: 5 Hz)")
_POSITION_ONLY = ("gain_unit", "hover_thrust_range", "accel_feedforward", "accel_feedback", "accel_lpf_hz")


def _read_only(values) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a


def parse_rbf(r: Reader) -> RbfParams:
    """The ``rbf`` section of a subsystem (eq 11)."""
    r.raw("input_scale")  # required: a missing one is named
    scale = r.sub("input_scale")
    d = lambda name: default_of(RbfParams, name)  # noqa: E731
    out = RbfParams(
        neurons=r.get("neurons", NEURONS, d("neurons")),
        width=r.get("width", POSITIVE),
        weight_init=r.get("weight_init", ANY, d("weight_init")),
        centre_half_range=r.get("centre_half_range", POSITIVE, d("centre_half_range")),
        seed=r.get("seed", SEED, d("seed")),
        input_scale=tuple(scale.get(n, POSITIVE) for n in ("e", "e_dot", "ref")),
    )
    scale.done()
    r.done()
    return out


def parse_subsystem(r: Reader, thrust_max: float | None = None) -> SubsystemParams:
    """Validate one subsystem against the conditions of the stability proof (Appendix B, eq (19)
    substituted; docs/paper.md "Validation"): 1 < r2 < r1 < 2, K1, K2 > 0, Lambda > 0 (positive
    definite; the paper's k3 > 0.5 is not needed, the 1/2 belongs to the leak term),
    m > 1/tanh(1) (eq 6), alpha, beta > 1, rho1, rho2 > 0, varsigma > 0 (the leak bounds W_hat),
    xi_floor >= 0. ``thrust_max`` (output unit) given: a position subsystem (``gain_unit``,
    ``hover_thrust_range`` allowed). The loop's Routh-Hurwitz check is in parse_controller_config."""
    r2 = r.get("r2", R2)
    r1 = r.get("r1", R2.between(lo=r2, allowed=f"1 < r2 < r1 < 2 (r2 = {r2:g})"))
    unit, hover_range, ff = default_of(SubsystemParams, "gain_unit"), None, default_of(SubsystemParams, "accel_feedforward")
    ka, ka_lpf = default_of(SubsystemParams, "accel_feedback"), default_of(SubsystemParams, "accel_lpf_hz")
    if thrust_max is None:
        for name in _POSITION_ONLY:
            if name in r.data:
                raise r.fail(name, r.data[name], "allowed only in the position subsystem (the hover thrust scales it)")
    else:
        unit = r.get("gain_unit", Choice(GAIN_UNITS), unit)
        hr = r.raw("hover_thrust_range", [f * thrust_max for f in HOVER_RANGE_DEFAULT_FRAC])
        if not isinstance(hr, (list, tuple)) or len(hr) != 2:
            raise r.fail("hover_thrust_range", hr, "allowed a list [lo, hi] in the output unit")
        lo = r.check("hover_thrust_range[0]", Num(0.0, thrust_max, lo_open=True, hi_open=True,
                     allowed=f"0 < lo < hi < output.thrust_max = {thrust_max:g}"), hr[0])
        hi = r.check("hover_thrust_range[1]", Num(lo, thrust_max, lo_open=True,
                     allowed=f"lo = {lo:g} < hi <= output.thrust_max = {thrust_max:g}"), hr[1])
        hover_range = (lo, hi)
        ff = r.raw("accel_feedforward", ff)
        if not isinstance(ff, bool) or (ff and unit != "acceleration"):
            raise r.fail("accel_feedforward", ff, "allowed true or false; true needs gain_unit: acceleration "
                         "(the feed-forward m_hat a_ref is scaled by the learned hover thrust)")
        ka = r.get("accel_feedback", ACCEL_FEEDBACK, ka)
        if any(ka) and unit != "acceleration":
            raise r.fail("accel_feedback", list(ka), "allowed 0 with gain_unit: output; a gain in [0, 2] needs "
                         "gain_unit: acceleration (the term m_hat K_a a_f is scaled by the learned hover thrust)")
        ka_lpf = r.get("accel_lpf_hz", ACCEL_LPF_HZ, ka_lpf)
    r.raw("rbf")  # required: a missing one is named
    out = SubsystemParams(
        k1=r.get("k1", GAIN),
        k2=r.get("k2", GAIN),
        r1=r1,
        r2=r2,
        lam=r.get("lambda", LAMBDA),
        m=r.get("m", M_EXP),
        alpha=r.get("alpha", ALPHA),
        beta=r.get("beta", BETA),
        rho1=_read_only(r.get("rho1", GAIN)),
        rho2=_read_only(r.get("rho2", GAIN)),
        varsigma=r.get("varsigma", VARSIGMA),
        xi_floor=r.get("xi_floor", XI_FLOOR, XI_FLOOR_DEFAULT),
        rbf=parse_rbf(r.sub("rbf")),
        gain_unit=unit,
        hover_thrust_range=hover_range,
        accel_feedforward=ff,
        accel_feedback=ka,
        accel_lpf_hz=ka_lpf,
    )
    r.done()
    return out


def check_position_loop(p: SubsystemParams, key: str = "position") -> None:
    """Routh-Hurwitz of the linearised position loop (companion.control.margins.routh_hurwitz) on
    every axis, at the operating point of ``margins.OPERATING_POINT``, for the heaviest airframe
    the config covers: m = hover_thrust_range[1] / g in the ``output`` unit, m = 1 in
    ``acceleration`` (the controller scales by m_hat). Raises ConfigError naming the key."""
    from companion.control import margins  # noqa: PLC0415 (numpy only; avoids a cycle at import)

    m = 1.0 if p.gain_unit == "acceleration" else p.hover_thrust_range[1] / margins.G_M_S2
    where = ("in (m/s^2)/m: m = 1" if p.gain_unit == "acceleration"
             else f"m = hover_thrust_range[1] / g = {m:.4g} output unit per m/s^2")
    for i in range(3):
        lin = margins.linearise(p.k1[i], p.k2[i], p.r1, p.r2, p.lam[i], float(p.rho2[i]), p.xi_floor)
        ok, why = margins.routh_hurwitz(m, lin)
        if not ok:
            raise ConfigError(f"{key}.lambda[{i}]", p.lam[i],
                              f"a linearised loop m s^3 + Lambda K2' s^2 + (Lambda c1 + Ki K2') s + Ki c1 that is "
                              f"Routh-Hurwitz stable ({why}; {where}; {margins.OPERATING_POINT_TEXT}); "
                              f"raise Lambda or K2, or rho2")


def parse_output(r: Reader) -> OutputParams:
    """The ``output`` section: thrust unit and limits, tilt and torque limits."""
    unit = r.get("thrust_unit", Choice(THRUST_UNITS))
    tmin = r.get("thrust_min", THRUST_MIN, 0.0)
    normalized = unit == "normalized"
    tmax = r.get("thrust_max", Num(tmin, 1.0 if normalized else None, lo_open=True,
                                   allowed=f"thrust_min < thrust_max{' <= 1 (normalized)' if normalized else ''}"))
    out = OutputParams(thrust_unit=unit, thrust_min=tmin, thrust_max=tmax,
                       tilt_max_deg=r.get("tilt_max_deg", TILT_MAX_DEG),
                       torque_max_nm=r.get("torque_max_nm", TORQUE_MAX_NM))
    r.done()
    return out


def parse_controller_config(raw: Any, source: str = "") -> ControllerConfig:
    """Validate a parsed YAML document (a mapping). Errors carry ``source`` in their message."""
    r = Reader(raw, source or None)
    for name in ("output", "position", "attitude"):
        r.raw(name)  # required sections, named when missing
    output = parse_output(r.sub("output"))
    position = parse_subsystem(r.sub("position"), thrust_max=output.thrust_max)
    try:
        check_position_loop(position)
    except ConfigError as exc:
        raise exc.at(source or None) from None
    cfg = ControllerConfig(output=output, position=position, attitude=parse_subsystem(r.sub("attitude")),
                           source=source)
    r.done()
    return cfg


def load_controller_config(path: str | pathlib.Path) -> ControllerConfig:
    """Load and validate a controller YAML file (see module docstring for the layout)."""
    return parse_controller_config(load_yaml(path), source=str(path))
