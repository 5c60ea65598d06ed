"""Controller configuration: YAML -> validated, frozen dataclasses.

Every rejection raises :class:`ConfigError` naming the key (dotted path), the value found and the
allowed range, e.g. ``position.r2 = 2.5: allowed 1 < r2 < r1 < 2``. The small ``require_*``
helpers are public so other configuration loaders (daemon, scenarios, missions) can reuse them.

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

``hover_thrust_range`` (position, output unit; default ``[0.1, 0.6] * output.thrust_max``) is also
the range of airframes the validation checks the linearised loop on in the ``output`` unit.

Validation follows the stability proof (Appendix B with eq (19) substituted, docs/paper.md
"Validation"): Lambda > 0, rho1, rho2 > 0, varsigma > 0, K1, K2 > 0, 1 < r2 < r1 < 2,
m > 1/tanh(1), alpha, beta > 1; plus Routh-Hurwitz of the linearised position loop
(companion.control.margins.routh_hurwitz) at its stated operating point.
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import yaml

TANH1_INV = 1.0 / math.tanh(1.0)
THRUST_UNITS = ("newton", "normalized")
GAIN_UNITS = ("output", "acceleration")
#: default hover_thrust_range as fractions of output.thrust_max
HOVER_RANGE_DEFAULT_FRAC = (0.1, 0.6)


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, or outside its allowed range."""

    def __init__(self, key: str, value: Any, allowed: str, source: str | None = None):
        self.key, self.value, self.allowed, self.source = key, value, allowed, source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{key} = {value!r}: allowed {allowed}")


# ----------------------------------------------------------------------------- helpers (reusable)


def require_number(key: str, value: Any) -> float:
    """A finite real number (bools rejected)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(key, value, "a finite number")
    return float(value)


def require_range(
    key: str,
    value: Any,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    allowed: str | None = None,
) -> float:
    """A finite number inside ``[lo, hi]`` (``(lo`` / ``hi)`` when open). ``None`` = unbounded."""
    x = require_number(key, value)
    bad = (lo is not None and (x <= lo if lo_open else x < lo)) or (
        hi is not None and (x >= hi if hi_open else x > hi)
    )
    if bad:
        if allowed is None:
            left = "-inf" if lo is None else f"{lo:g}"
            right = "inf" if hi is None else f"{hi:g}"
            allowed = f"{'(' if lo_open or lo is None else '['}{left}, {right}{')' if hi_open or hi is None else ']'}"
        raise ConfigError(key, value, allowed)
    return x


def require_positive(key: str, value: Any) -> float:
    """A finite number > 0."""
    return require_range(key, value, 0.0, None, lo_open=True, allowed="> 0")


def require_int(key: str, value: Any, lo: int = 0, hi: int | None = None) -> int:
    """An integer in ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < lo or (hi is not None and value > hi):
        raise ConfigError(key, value, f"an integer in [{lo}, {'inf' if hi is None else hi}]")
    return value


def require_choice(key: str, value: Any, choices: tuple[str, ...]) -> str:
    """One of ``choices``."""
    if value not in choices:
        raise ConfigError(key, value, "one of " + ", ".join(choices))
    return value


def require_vector(key: str, value: Any, n: int = 3, check=None) -> tuple[float, ...]:
    """A list of ``n`` numbers (a single number is broadcast); ``check(key_i, x)`` validates each."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value] * n
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ConfigError(key, value, f"a number or a list of {n} numbers")
    check = check or require_number
    return tuple(check(f"{key}[{i}]", x) for i, x in enumerate(value))


def require_mapping(key: str, value: Any, allowed_keys: tuple[str, ...]) -> Mapping[str, Any]:
    """A mapping whose keys are all in ``allowed_keys`` (typos are errors, not silently ignored)."""
    if not isinstance(value, Mapping):
        raise ConfigError(key or "<top>", value, f"a mapping with keys {', '.join(allowed_keys)}")
    for k in value:
        if k not in allowed_keys:
            name = f"{key}.{k}" if key else str(k)
            raise ConfigError(name, value[k], f"a known key ({', '.join(allowed_keys)})")
    return value


def require_key(key: str, mapping: Mapping[str, Any], name: str, default: Any = ...) -> Any:
    """``mapping[name]``; missing without a default is an error naming ``key.name``."""
    if name in mapping:
        return mapping[name]
    if default is ...:
        raise ConfigError(f"{key}.{name}" if key else name, None, "a value (the key is required)")
    return default


# ----------------------------------------------------------------------------- dataclasses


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


# ----------------------------------------------------------------------------- parsing

_RBF_KEYS = ("neurons", "width", "weight_init", "centre_half_range", "seed", "input_scale")
_SUB_KEYS = ("k1", "k2", "r1", "r2", "lambda", "m", "alpha", "beta", "rho1", "rho2", "varsigma", "xi_floor", "rbf",
             "gain_unit", "hover_thrust_range", "accel_feedforward")
_OUT_KEYS = ("thrust_unit", "thrust_min", "thrust_max", "tilt_max_deg", "torque_max_nm")


def _read_only(values) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a


def parse_rbf(key: str, raw: Any) -> RbfParams:
    d = require_mapping(key, raw, _RBF_KEYS)
    scale_key = f"{key}.input_scale"
    scale = require_mapping(scale_key, require_key(key, d, "input_scale"), ("e", "e_dot", "ref"))
    return RbfParams(
        neurons=require_int(f"{key}.neurons", d.get("neurons", 70), 1, 10000),
        width=require_positive(f"{key}.width", require_key(key, d, "width")),
        weight_init=require_number(f"{key}.weight_init", d.get("weight_init", 0.01)),
        centre_half_range=require_positive(f"{key}.centre_half_range", d.get("centre_half_range", 0.5)),
        seed=require_int(f"{key}.seed", d.get("seed", 1)),
        input_scale=tuple(require_positive(f"{scale_key}.{n}", require_key(scale_key, scale, n)) for n in ("e", "e_dot", "ref")),
    )


def parse_subsystem(key: str, raw: Any, thrust_max: float | None = None) -> SubsystemParams:
    """Validate one subsystem against the conditions of the stability proof (Appendix B, eq (19)
    substituted; docs/paper.md "Validation"): 1 < r2 < r1 < 2, K1, K2 > 0, Lambda > 0 (positive
    definite; the paper's k3 > 0.5 is not needed, the 1/2 belongs to the leak term),
    m > 1/tanh(1) (eq 6), alpha, beta > 1, rho1, rho2 > 0, varsigma > 0 (the leak bounds W_hat),
    xi_floor >= 0. ``thrust_max`` (output unit) given: a position subsystem (``gain_unit``,
    ``hover_thrust_range`` allowed). The loop's Routh-Hurwitz check is in parse_controller_config."""
    d = require_mapping(key, raw, _SUB_KEYS)
    g = lambda name: require_key(key, d, name)  # noqa: E731
    r2 = require_range(f"{key}.r2", g("r2"), 1.0, 2.0, lo_open=True, hi_open=True, allowed="1 < r2 < r1 < 2")
    r1 = require_range(f"{key}.r1", g("r1"), r2, 2.0, lo_open=True, hi_open=True, allowed=f"1 < r2 < r1 < 2 (r2 = {r2:g})")
    pos = lambda k, x: require_positive(k, x)  # noqa: E731
    unit, hover_range, ff = "output", None, False
    if thrust_max is None:
        for name in ("gain_unit", "hover_thrust_range", "accel_feedforward"):
            if name in d:
                raise ConfigError(f"{key}.{name}", d[name], "only in the position subsystem (the hover thrust scales it)")
    else:
        unit = require_choice(f"{key}.gain_unit", d.get("gain_unit", "output"), GAIN_UNITS)
        default = [f * thrust_max for f in HOVER_RANGE_DEFAULT_FRAC]
        hr = d.get("hover_thrust_range", default)
        if not isinstance(hr, (list, tuple)) or len(hr) != 2:
            raise ConfigError(f"{key}.hover_thrust_range", hr, "a list [lo, hi] in the output unit")
        lo = require_range(f"{key}.hover_thrust_range[0]", hr[0], 0.0, thrust_max, lo_open=True, hi_open=True,
                           allowed=f"0 < lo < hi < output.thrust_max = {thrust_max:g}")
        hi = require_range(f"{key}.hover_thrust_range[1]", hr[1], lo, thrust_max, lo_open=True,
                           allowed=f"lo = {lo:g} < hi <= output.thrust_max = {thrust_max:g}")
        hover_range = (lo, hi)
        ff = d.get("accel_feedforward", False)
        if not isinstance(ff, bool) or (ff and unit != "acceleration"):
            raise ConfigError(f"{key}.accel_feedforward", ff, "true or false; true needs gain_unit: acceleration "
                              "(the feed-forward m_hat a_ref is scaled by the learned hover thrust)")
    return SubsystemParams(
        k1=require_vector(f"{key}.k1", g("k1"), check=pos),
        k2=require_vector(f"{key}.k2", g("k2"), check=pos),
        r1=r1,
        r2=r2,
        lam=require_vector(f"{key}.lambda", g("lambda"), check=lambda k, x: require_range(k, x, 0.0, None, lo_open=True, allowed="> 0 (Lambda positive definite, Appendix B)")),
        m=require_vector(f"{key}.m", g("m"), check=lambda k, x: require_range(k, x, TANH1_INV, None, lo_open=True, allowed=f"> 1/tanh(1) = {TANH1_INV:.4f}")),
        alpha=require_range(f"{key}.alpha", g("alpha"), 1.0, None, lo_open=True, allowed="> 1 (alpha >> 1, eq 6)"),
        beta=require_range(f"{key}.beta", g("beta"), 1.0, None, lo_open=True, allowed="> 1 (beta >> 1, eq 6)"),
        rho1=_read_only(require_vector(f"{key}.rho1", g("rho1"), check=pos)),
        rho2=_read_only(require_vector(f"{key}.rho2", g("rho2"), check=pos)),
        varsigma=require_range(f"{key}.varsigma", g("varsigma"), 0.0, None, lo_open=True, allowed="> 0 (the leak of eq 19 bounds W_hat, Appendix B)"),
        xi_floor=require_range(f"{key}.xi_floor", d.get("xi_floor", 0.0), 0.0, None, allowed=">= 0"),
        rbf=parse_rbf(f"{key}.rbf", g("rbf")),
        gain_unit=unit,
        hover_thrust_range=hover_range,
        accel_feedforward=ff,
    )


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


def parse_output(key: str, raw: Any) -> OutputParams:
    d = require_mapping(key, raw, _OUT_KEYS)
    unit = require_choice(f"{key}.thrust_unit", require_key(key, d, "thrust_unit"), THRUST_UNITS)
    tmin = require_range(f"{key}.thrust_min", d.get("thrust_min", 0.0), 0.0, None, allowed=">= 0")
    hi = 1.0 if unit == "normalized" else None
    tmax = require_range(
        f"{key}.thrust_max", require_key(key, d, "thrust_max"), tmin, hi, lo_open=True,
        allowed=f"thrust_min < thrust_max{' <= 1 (normalized)' if hi else ''}",
    )
    return OutputParams(
        thrust_unit=unit,
        thrust_min=tmin,
        thrust_max=tmax,
        tilt_max_deg=require_range(f"{key}.tilt_max_deg", require_key(key, d, "tilt_max_deg"), 0.0, 89.0, lo_open=True, allowed="(0, 89] degrees"),
        torque_max_nm=require_vector(f"{key}.torque_max_nm", require_key(key, d, "torque_max_nm"), check=lambda k, x: require_positive(k, x)),
    )


def parse_controller_config(raw: Any, source: str = "") -> ControllerConfig:
    """Validate a parsed YAML document (a mapping). Errors carry ``source`` in their message."""
    try:
        d = require_mapping("", raw, ("output", "position", "attitude"))
        output = parse_output("output", require_key("", d, "output"))
        position = parse_subsystem("position", require_key("", d, "position"), thrust_max=output.thrust_max)
        check_position_loop(position)
        return ControllerConfig(
            output=output,
            position=position,
            attitude=parse_subsystem("attitude", require_key("", d, "attitude")),
            source=source,
        )
    except ConfigError as exc:
        if source and exc.source is None:
            raise ConfigError(exc.key, exc.value, exc.allowed, source) from None
        raise


def load_yaml(path: str | pathlib.Path) -> Any:
    """Parse a YAML file; a syntax error becomes a ConfigError naming the file and line."""
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError("<file>", str(path), f"a readable file ({exc.strerror})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else "somewhere"
        raise ConfigError("<yaml>", where, "valid YAML", str(path)) from None


def load_controller_config(path: str | pathlib.Path) -> ControllerConfig:
    """Load and validate a controller YAML file (see module docstring for the layout)."""
    return parse_controller_config(load_yaml(path), source=str(path))
