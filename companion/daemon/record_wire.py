"""The recorder's binary messages: ``ros1`` layouts of /loop (with its VO samples,
companion.daemon.record_vo) and the MAVLink telemetry, generated from the record types
(companion.daemon.records, pymavlink's message definitions), and their way back to the
JSON-shaped dicts every reader has always seen.

Wire types: ``int`` fields int64, ``bool`` bool, ``str`` string, ``float``/``Vec3``/``Quat``
float32 unless the field's metadata says ``wire="float64"``. float32 loses nothing that matters
here: the control step rounds its inputs (estimate, reference) and its command (q_d) to float32
itself (companion.daemon.loop.control_step), so the logged values are exactly the ones it computed
with; ``u_p`` and ``thrust_norm`` (float64 in versions 1 and 2) are float32 since version 3 (the
thrust reaches PX4 as a float32 anyway) and `companion replay` compares them after the same
rounding: bit for bit at the recorded precision. A loop without a control part has
``has_control`` false and NaN control fields; the dicts read back are the JSON ones (control
fields only when computed, ``vo_hold`` only while true, non-finite as ``None``).

Wire version 2 (issue 14, bytes per loop): what a reader can derive is not written, and the fields
are ordered flags and constants first, noisy floats last (zstd matches the unchanged run against
the previous message). /loop: ``t_mono_ns`` is the message's log time plus ``t_mono_after_log_ns``
(0 as the daemon records), ``deadline_ns`` is ``t_mono_ns - late_ns``, ``e_p_enu_m`` is
``p_enu_m - ref_p_enu_m`` (float64 of the two float32 values: exactly the error the control step
computed with, companion.daemon.loop.control_step). /vo: ``capture_time_us`` is the log time (us)
minus ``capture_before_log_us``, ``stamp_us`` is ``capture_time_us - stamp_offset_us`` (the clock's
mapping offset: constant while it holds) or -1 when ``stamp_kept`` is false.

Wire version 3 (issue 14): one message per control loop. /loop ends with ``companion/VoSample[]
vo``, the VO samples received since the previous /loop record (companion.daemon.recorder_vo), each
with its receive time relative to the record's log time and the clock mapping's slow state only when
it changed (companion.daemon.record_vo); `loop_dict` returns them beside the /loop object
(`WithSamples`) and the reader files them under /vo with their receive times as log times, so
``messages["/vo"]`` is what it was. The readers give back the same dicts as for versions 1 and 2
(a ``uint8 WIRE_VERSION`` constant in the schema text names the version; older files are read by
their own schema).
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from typing import Any, Callable, NamedTuple

import numpy as np

from companion.daemon.record_vo import VO, REL_NS_MAX, VoReadState, VoWriteState, _pack, encode_vo, vo_dict  # noqa: F401
from companion.daemon.q_command import f32_angles, q_d_of_angles
from companion.daemon.records import LoopControl, LoopRecord
from companion.daemon.ros1_codec import Layout, SchemaError, decoder_from_schema

_NAN = math.nan
_ROS = {"int": "int64", "bool": "bool", "float": "float32", "vec3": "float32", "quat": "float32"}
_COUNT = {"vec3": 3, "quat": 4}


def _kind(annotation: str) -> str:
    if annotation in ("Vec3", "Quat"):
        return annotation.lower()
    for k in ("bool", "int", "float", "str"):
        if annotation.startswith(k):
            return k
    raise TypeError(f"record_wire: no wire type for {annotation!r}")


def _plan(cls) -> list[tuple[str, str, int, str]]:
    """(name, kind, count, ros type) of a record class's non-string fields, in declaration order."""
    out = []
    for f in dataclasses.fields(cls):
        if f.name == "control":
            continue
        kind = _kind(f.type)
        if kind == "str":
            continue
        ros = f.metadata.get("wire", _ROS[kind])
        out.append((f.name, kind, _COUNT.get(kind, 0), ros))
    return out


_LOOP_PLAN = _plan(LoopRecord)
_CONTROL_PLAN = _plan(LoopControl)
_LOOP_STRINGS = tuple(f.name for f in dataclasses.fields(LoopRecord) if f.type == "str")
#: fields not written (wire version 2): derived by `loop_dict` from what is
LOOP_DERIVED = {"t_mono_ns": "log time + t_mono_after_log_ns", "deadline_ns": "t_mono_ns - late_ns",
                "e_p_enu_m": "p_enu_m - ref_p_enu_m"}
#: the wire's order (version 2): flags and counters, the reference, timing, the adaptive state,
#: the estimate and the controller's outputs; a record field not named here goes last
_LOOP_ORDER = ("has_control", "adapt", "sent", "saturated", "tilt_clamped", "vo_hold", "overruns", "record_drops",
               "vo_resets", "yaw_vo_from_mission_rad", "ref_yaw_enu_rad", "ref_p_enu_m", "ref_v_enu_m_s",
               "ref_a_enu_m_s2", "seq", "t_mono_after_log_ns", "late_ns", "period_s", "compute_us", "vo_age_s",
               "eps_hat", "m_hat", "w_hat_norm", "max_phi", "p_enu_m", "v_enu_m_s", "yaw_enu_rad", "S", "chi", "u_p",
               "thrust_norm", "q_d_ned_frd", "rpy_d_rad")


def _loop_wire() -> list[tuple[str, str, int, str, bool]]:
    """(name, kind, count, ros type, in the control part) of /loop's wire fields, in wire order."""
    fields = {n: (n, k, c, r, False) for n, k, c, r in _LOOP_PLAN if n not in LOOP_DERIVED}
    fields.update({n: (n, k, c, r, True) for n, k, c, r in _CONTROL_PLAN if n not in LOOP_DERIVED and n != "q_d_ned_frd"})
    fields["has_control"] = ("has_control", "bool", 0, "bool", None)
    fields["t_mono_after_log_ns"] = ("t_mono_after_log_ns", "int", 0, "int64", None)
    fields["late_ns"] = ("late_ns", "int", 0, "int64", None)
    order = [n for n in _LOOP_ORDER if n in fields] + [n for n in fields if n not in _LOOP_ORDER]
    return [fields[n] for n in order]


_LOOP_WIRE = _loop_wire()
#: q_d as written when it is not the function of the record's angles the daemon sends (q_command)
QUAT = Layout("companion/QuatWxyz", [("float32", 0, "w"), ("float32", 0, "x"), ("float32", 0, "y"), ("float32", 0, "z")],
              comment="A quaternion [w, x, y, z].")
LOOP = Layout("companion/LoopRecord", [(r, c, n) for n, _, c, r, _ in _LOOP_WIRE],
              _LOOP_STRINGS, arrays=[(VO, "vo"), (QUAT, "q_d_ned_frd")],
              comment="One control loop (companion.daemon.records.LoopRecord). ENU/FLU unless a name says ned;\n"
                      "thrust_norm 0..1; NaN: not known; the control fields only mean something when has_control.\n"
                      "Not written, derived (wire version 2): t_mono_ns = log time + t_mono_after_log_ns,\n"
                      "deadline_ns = t_mono_ns - late_ns, e_p_enu_m = p_enu_m - ref_p_enu_m.\n"
                      "vo (wire version 3): the VO samples received since the previous /loop record.\n"
                      "q_d_ned_frd (wire version 3): empty when it is what the daemon sends for rpy_d_rad and\n"
                      "yaw_vo_from_mission_rad (companion.daemon.q_command: f32(yawed(quat_zyx(rpy_d), yaw_vo)));\n"
                      "the sent attitude target otherwise. NaN when thrust_norm is NaN (nothing sendable).",
              constants=("uint8 WIRE_VERSION=3",))
_NO_CONTROL_VALUE = {"bool": False, "int": 0}


def encode_loop(rec: LoopRecord, log_time_ns: int | None = None, vo=(), state: VoWriteState | None = None) -> bytes:
    """One `LoopRecord` as a ``companion/LoopRecord`` ros1 message (module docstring: wire version 3);
    ``log_time_ns``: the message's log time (None: ``rec.t_mono_ns``, as the daemon offers it);
    ``vo``: the samples it carries, ``(receive time ns, /vo dict)`` each, within `REL_NS_MAX` of the
    log time (companion.daemon.record_vo; ``state``: the file's clock mapping as last written)."""
    t = rec.t_mono_ns
    log = t if log_time_ns is None else int(log_time_ns)
    state = VoWriteState() if state is None else state
    samples = [encode_vo(d, r, r - log, state) for r, d in vo]
    c = rec.control
    vals: list = []
    for name, kind, count, _, in_control in _LOOP_WIRE:
        if in_control is None:
            v = (c is not None if name == "has_control" else
                 t - (t if log_time_ns is None else int(log_time_ns)) if name == "t_mono_after_log_ns" else
                 t - rec.deadline_ns)
        elif in_control:
            if c is None:
                vals.extend((_NAN,) * count) if count else vals.append(_NO_CONTROL_VALUE.get(kind, _NAN))
                continue
            v = getattr(c, name)
        else:
            v = getattr(rec, name)
        if count:
            vals.extend(v.tolist() if hasattr(v, "tolist") else v)
        else:
            vals.append(_NAN if v is None else v)
    return _pack(LOOP, vals, [str(getattr(rec, s)) for s in _LOOP_STRINGS], (samples, _q_d_elements(c, rec)))


def derived_q_d(rpy_d, yaw_vo: float, thrust: float) -> tuple:
    """q_d ``(w, x, y, z)`` as the daemon sends it for the record's float32 ``rpy_d`` and
    ``yaw_vo`` (companion.daemon.q_command), NaN when the thrust is (the control step's
    non-finite command)."""
    if thrust is None or not math.isfinite(thrust) or rpy_d is None or yaw_vo is None:
        return (_NAN,) * 4
    try:
        return q_d_of_angles(f32_angles(*rpy_d), f32_angles(yaw_vo, 0.0, 0.0)[0])
    except (OverflowError, TypeError, ValueError):  # beyond float32, cos(inf), a null: nothing sendable
        return (_NAN,) * 4


def _q_d_elements(c: LoopControl | None, rec: LoopRecord) -> list:
    """``q_d_ned_frd``'s array: empty when a reader derives it bit for bit (`derived_q_d`), else
    the record's own q_d (float32)."""
    if c is None:
        return []
    q = c.q_d_ned_frd.tolist() if hasattr(c.q_d_ned_frd, "tolist") else list(c.q_d_ned_frd)
    rpy = c.rpy_d_rad.tolist() if hasattr(c.rpy_d_rad, "tolist") else list(c.rpy_d_rad)
    # what a reader will see: the float32 values of the thrust, the angles and q
    thrust = _pack_f32(c.thrust_norm)
    written = _pack_f32(*q)
    derived = _pack_f32(*derived_q_d(rpy, rec.yaw_vo_from_mission_rad, struct.unpack("<f", thrust)[0]))
    return [] if derived == written else [written]


def _pack_f32(*x: float) -> bytes:
    """float32 bytes of ``x``, a finite value beyond float32's range as +-inf (as `_pack` writes it)."""
    try:
        return struct.pack(f"<{len(x)}f", *x)
    except OverflowError:
        return struct.pack(f"<{len(x)}f", *(math.copysign(math.inf, v) if math.isfinite(v) else v for v in x))


def _jsonable(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, list):
        return [x if math.isfinite(x) else None for x in v] if v and isinstance(v[0], float) else v
    return v


def _sub(a, b):
    if a is None or b is None:
        return None
    return [None if x is None or y is None else x - y for x, y in zip(a, b)]


class WithSamples(NamedTuple):
    """A decoded /loop message of wire version 3: the /loop object and the /vo samples it carried
    (``(receive time ns, /vo dict)``; the reader files them under ``/vo``)."""

    value: dict
    samples: list


def loop_dict(m: dict, log_time_ns: int | None = None, state: VoReadState | None = None):
    """A decoded ``companion/LoopRecord`` (wire version 1, 2 or 3) as the JSON /loop object
    (`LoopRecord.to_dict` shape), the derived fields of version 2 computed (module docstring);
    version 3: a `WithSamples` (the embedded /vo samples as dicts, ``state``: the file's clock)."""
    if "vo" in m:
        t = int(log_time_ns or 0)
        state = VoReadState() if state is None else state
        samples = [(t + v["recv_after_log_ns"], vo_dict(v, t + v["recv_after_log_ns"], state)) for v in m["vo"]]
        return WithSamples(loop_dict({k: x for k, x in m.items() if k != "vo"}, log_time_ns), samples)
    if "t_mono_ns" not in m and "t_mono_after_log_ns" in m:  # version 2
        m = dict(m)
        m["t_mono_ns"] = int(log_time_ns or 0) + m["t_mono_after_log_ns"]
        m["deadline_ns"] = m["t_mono_ns"] - m["late_ns"]
        if m.get("has_control"):
            m["e_p_enu_m"] = _sub(_jsonable(m.get("p_enu_m")), _jsonable(m.get("ref_p_enu_m")))
    out = {}
    for name, _, _, _ in _LOOP_PLAN:
        if name == "vo_hold":
            continue
        out[name] = _jsonable(m.get(name))
    for s in _LOOP_STRINGS:
        out[s] = m.get(s, "")
    if m.get("vo_hold"):
        out["vo_hold"] = True
    if m.get("has_control"):
        q = m.get("q_d_ned_frd")
        if isinstance(q, list) and (not q or isinstance(q[0], dict)):  # version 3: derived unless written
            m = dict(m)
            m["q_d_ned_frd"] = ([q[0][k] for k in "wxyz"] if q else
                                list(derived_q_d(m.get("rpy_d_rad"), m.get("yaw_vo_from_mission_rad"), m.get("thrust_norm"))))
        for name, _, _, _ in _CONTROL_PLAN:
            out[name] = _jsonable(m.get(name))
    return out


# --------------------------------------------------------------------- MAVLink telemetry
_MAV_TYPES = {"uint8_t": "uint8", "int8_t": "int8", "uint16_t": "uint16", "int16_t": "int16", "uint32_t": "uint32",
              "int32_t": "int32", "uint64_t": "uint64", "int64_t": "int64", "float": "float32", "double": "float64",
              "uint8_t_mavlink_version": "uint8"}


class MavlinkLayout:
    """A MAVLink message type as a ros1 message ``mavlink/NAME``: its fields in the XML's order
    (char arrays as strings), then ``uint8[2] src`` (system, component id of the sender)."""

    def __init__(self, msg_type: str) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        cls = getattr(mavlink, f"MAVLink_{msg_type.lower()}_message")
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        fixed, strings = [], []
        for name, t in zip(cls.fieldnames, cls.fieldtypes):
            if t == "char":
                strings.append(name)
            else:
                fixed.append((_MAV_TYPES[t], lengths.get(name, 0), name))
        self.type = msg_type
        self.layout = Layout(f"mavlink/{msg_type}", fixed + [("uint8", 2, "src")], strings,
                             comment=f"MAVLink {msg_type} as received (common dialect), src: sender's system, component")
        self._fixed = [(n, c) for _, c, n in fixed]

    def encode(self, d: dict) -> bytes:
        vals: list = []
        for name, count in self._fixed:
            v = d[name]
            if count:
                vals.extend(v)
            else:
                vals.append(v)
        vals.extend(d.get("src", (0, 0)))
        return self.layout.encode(vals, (str(d[s]) for s in self.layout.strings))


def mavlink_dict(msg_type: str) -> Callable[..., dict]:
    def to_dict(m: dict, _log_time_ns: int | None = None, _state=None) -> dict:
        return {"mavpackettype": msg_type, **{k: _jsonable(v) for k, v in m.items()}}
    return to_dict


def dict_for_schema(name: str) -> Callable[[dict], dict] | None:
    """The JSON-shaping of a decoded message of our schema ``name`` (None: not one of ours)."""
    if name == LOOP.name:
        return loop_dict
    if name == VO.name:  # a /vo message (version 3: one no /loop record took in)
        return lambda m, t=None, state=None: vo_dict(m, int(t or 0) + m.get("recv_after_log_ns", 0), state)
    if name.startswith("mavlink/"):
        return mavlink_dict(name[len("mavlink/"):])
    return None


def decode_json(data: bytes, _log_time_ns: int | None = None) -> Any:
    return json.loads(data)


def out_topic(topic: str) -> str:
    """The topic a reader files a channel's messages under (the telemetry's per-type channels: /telemetry)."""
    return "/telemetry" if topic.startswith("/telemetry/") else topic


def decoder_for(encoding: str, schema: tuple[str, str, bytes] | None, state: VoReadState | None = None):
    """decode(bytes, log_time_ns) -> value for a channel's message encoding and schema (raises on
    what it cannot read; the log time: wire versions 2 and 3 write some times relative to it;
    ``state``: the file's VO clock mapping, shared by its channels, wire version 3)."""
    if encoding == "json":
        return decode_json
    state = VoReadState() if state is None else state
    if encoding == "ros1" and schema is not None and schema[1] == "ros1msg":
        try:
            raw = decoder_from_schema(schema[2].decode("utf-8"), schema[0])
        except (SchemaError, UnicodeDecodeError, ValueError) as exc:
            text = f"schema {schema[0]!r}: {exc}"

            def fail(_data: bytes, _t=None, text=text):
                raise SchemaError(text)
            return fail
        shape = dict_for_schema(schema[0])
        return (lambda data, _t=None: raw(data)) if shape is None else (lambda data, t=None: shape(raw(data), t, state))

    def unknown(_data: bytes, _t=None):
        raise SchemaError(f"message encoding {encoding[:20]!r} with schema "
                          f"{(schema[0], schema[1]) if schema else None}: not one this reader decodes")
    return unknown


def as_float32(a: np.ndarray) -> np.ndarray:
    """``a`` rounded to float32 and back (what the log keeps), float64 dtype."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)
