"""The records the daemon writes to MCAP, as frozen dataclasses; the recorder's jsonschemas are
generated from them (`schema`), replay and analysis read them back with `LoopRecord.from_dict`.

One `LoopRecord` per control period on ``/loop``; its `LoopControl` part (the controller's
inputs and outputs) only when the loop computed a command. Frames and units are in the names
(ENU/FLU unless a name says ned; ``thrust_norm`` is 0..1). In JSON (`to_dict`) the control part's
fields sit beside the loop's (one flat object, as Foxglove plots it), non-finite floats become
``null``, ``vo_hold`` is written only while true and the control fields only when computed.

`from_dict` reads any ``/loop`` object written since the first daemon: a missing field takes
its default (``NaN`` for numbers and vectors), a ``null`` reads as ``NaN``, and the control part
is present when any of its fields is (the daemon writes them all or none).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

Vec3 = np.ndarray  # (3,) float, frame and unit in the field's name
Quat = np.ndarray  # (4,) [w, x, y, z]

_NAN3 = np.full(3, np.nan)
_NAN4 = np.full(4, np.nan)
_NAN3.setflags(write=False)
_NAN4.setflags(write=False)


def _doc(text: str, wire: str | None = None, **kw) -> Any:
    """A field's description (the schemas') and, where not the default, its binary wire type
    (companion.daemon.record_wire)."""
    meta = {"description": text} if wire is None else {"description": text, "wire": wire}
    return field(metadata=meta, **kw)


@dataclass(frozen=True)
class LoopControl:
    """What the controller saw and produced in one loop (eq 15-19 and Sec III)."""

    adapt: bool
    ref_p_enu_m: Vec3
    ref_v_enu_m_s: Vec3
    ref_a_enu_m_s2: Vec3
    ref_yaw_enu_rad: float
    e_p_enu_m: Vec3
    S: Vec3 = _doc("sliding surface")
    chi: Vec3 = _doc("reaching exponent")
    max_phi: float = _doc("largest RBF activation, eq (11)")
    w_hat_norm: Vec3 = _doc("|W_hat| per axis (column norms)")
    eps_hat: Vec3 = _doc("adaptive bound; eps_hat[2] = -hover thrust")
    m_hat: float = _doc("gain scale, output unit per m/s^2 (hover_hat / g)")
    u_p: Vec3 = _doc("virtual control before limits, eq (18), output unit")
    thrust_norm: float = _doc("collective thrust after limits, 0..1")
    q_d_ned_frd: Quat = _doc("attitude target of FRD in NED, as sent")
    rpy_d_rad: Vec3 = _doc("Sec III roll_d, pitch_d, yaw_d in the mission frame (ENU/FLU)")
    saturated: bool = _doc("the controller's tilt or thrust limit acted")
    tilt_clamped: bool = _doc("the tilt limit acting is failsafe.tilt_max_deg (tighter than the controller's)")


@dataclass(frozen=True)
class LoopRecord:
    """One control loop on ``/loop``."""

    seq: int
    t_mono_ns: int
    deadline_ns: int
    period_s: float
    mode: str
    vehicle_mode: str
    failsafe: str
    vo_age_s: float | None
    p_enu_m: Vec3 = _doc("the estimate the controller saw (mission frame)")
    v_enu_m_s: Vec3 = _doc("the estimate the controller saw (zero while vo_hold)")
    yaw_enu_rad: float = _doc("estimated heading, mission frame")
    yaw_vo_from_mission_rad: float = _doc("heading of the VO frame PX4 fuses in the mission frame")
    sent: bool = _doc("a SET_ATTITUDE_TARGET went out this loop")
    compute_us: float = _doc("time from the loop's start to this record")
    overruns: int = 0
    record_drops: int = 0
    vo_hold: bool = _doc("VO stale within its grace: position held, velocity zeroed", default=False)
    vo_resets: int = _doc("VO frame resets re-based so far (EstimateState.resets; replay restarts the "
                          "acceleration filter where it changes, companion.daemon.loop.VelocityContinuity)", default=0)
    control: LoopControl | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON object written to MCAP (module docstring); values may still be numpy."""
        d = {name: getattr(self, name) for name in _LOOP_OUT}
        if self.vo_hold:
            d["vo_hold"] = True
        c = self.control
        if c is not None:
            for name in _CONTROL_NAMES:
                d[name] = getattr(c, name)
        return d

    @classmethod
    def from_dict(cls, m: Mapping[str, Any]) -> "LoopRecord":
        """Read one recorded ``/loop`` object (module docstring: tolerant of older records)."""
        control = None
        if any(name in m for name in _CONTROL_NAMES):
            control = LoopControl(**{name: _read(m, name, kind) for name, kind in _CONTROL_KINDS.items()})
        return cls(**{name: _read(m, name, kind) for name, kind in _LOOP_KINDS.items()}, control=control)


@dataclass(frozen=True)
class EventRecord:
    """Something that happened, on ``/events``: ``kind`` (``failsafe_*``, ``mode``, ...), what and
    why in ``detail``, the loop ``seq`` and ``mode`` when it was recorded."""

    kind: str
    detail: str = ""
    seq: int = 0
    mode: str = ""


@dataclass(frozen=True)
class SnapshotRecord:
    """The controller's state (W_hat, eps_hat, ...) after loop ``seq``, on ``/controller/snapshot``:
    a replay starts from here."""

    seq: int
    state: dict


# --------------------------------------------------------------------- reading
def _kind(annotation: str) -> str:
    """The JSON kind of a field's annotation (a string: ``from __future__ import annotations``)."""
    if annotation in ("Vec3", "Quat"):
        return annotation.lower()
    for k in ("bool", "int", "float", "str", "dict"):
        if annotation.startswith(k):
            return k
    raise TypeError(f"records: no JSON kind for {annotation!r}")


def _kinds(cls, skip=("control",)) -> dict[str, str]:
    return {f.name: _kind(f.type) for f in dataclasses.fields(cls) if f.name not in skip}


def _read(m: Mapping[str, Any], name: str, kind: str) -> Any:
    v = m.get(name)
    if kind == "vec3" or kind == "quat":
        n = 3 if kind == "vec3" else 4
        if isinstance(v, (list, tuple)) and len(v) == n:
            return np.array([math.nan if x is None else x for x in v], dtype=float)
        return _NAN3 if n == 3 else _NAN4
    if kind == "float":
        return math.nan if v is None else float(v)
    if kind == "int":
        return 0 if v is None else int(v)
    if kind == "bool":
        return bool(v) if v is not None else False
    if kind == "str":
        return "" if v is None else str(v)
    return v


_LOOP_KINDS = _kinds(LoopRecord)
_CONTROL_KINDS = _kinds(LoopControl)
_CONTROL_NAMES = tuple(_CONTROL_KINDS)
_LOOP_OUT = tuple(n for n in _LOOP_KINDS if n != "vo_hold")


# --------------------------------------------------------------------- jsonschema
_NUM = {"type": ["number", "null"]}  # a non-finite float is written as null
_JSON = {"bool": {"type": "boolean"}, "int": {"type": "integer"}, "float": _NUM, "str": {"type": "string"},
         "dict": {"type": "object"},
         "vec3": {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3},
         "quat": {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4}}


def _properties(cls) -> tuple[dict, list[str]]:
    props, required = {}, []
    for f in dataclasses.fields(cls):
        if f.name == "control":
            continue
        p = dict(_JSON[_kind(f.type)])
        if "description" in f.metadata:
            p["description"] = f.metadata["description"]
        props[f.name] = p
        if f.default is dataclasses.MISSING and cls is not LoopControl:
            required.append(f.name)
    return props, required


def schema(cls, description: str | None = None) -> dict:
    """The jsonschema of a record class (for a LoopRecord: the flat object of `to_dict`)."""
    props, required = _properties(cls)
    if cls is LoopRecord:
        props.update(_properties(LoopControl)[0])
    out = {"type": "object", "description": description or " ".join((cls.__doc__ or "").split()), "properties": props}
    if required:
        out["required"] = required
    return out

