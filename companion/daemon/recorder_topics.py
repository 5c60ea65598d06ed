"""The recorder's topics and how a message becomes bytes (companion.daemon.recorder re-exports them).

/loop, /vo and the MAVLink telemetry are binary ``ros1`` messages (companion.daemon.record_wire:
a fixed little-endian layout Foxglove reads, generated from the record types); the telemetry has
one channel per MAVLink type, ``/telemetry/NAME`` (a type the dialect does not know goes to the
JSON ``/telemetry``); /events and /controller/snapshot (rare, free-form) stay JSON with their
jsonschemas. `encode_message` is the one place a message becomes its channel, schema and bytes
(the recorder and anything that publishes the same bytes live use it).
"""

from __future__ import annotations

import json
import math
import pathlib
import struct
from typing import Any, NamedTuple

from companion.daemon import record_wire
from companion.daemon.mcap_read import MAX_CHUNK_BYTES, McapContents
from companion.daemon.mcap_read import read_mcap as _read_mcap
from companion.daemon.records import EventRecord, LoopRecord, SnapshotRecord, schema

_NUM = {"type": "number"}
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
_QUAT = {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4}

#: topic -> (schema name, jsonschema). Foxglove opens ``jsonschema`` JSON channels directly. The
#: /loop, /events and /controller/snapshot schemas are generated from their record types
#: (companion.daemon.records).
TOPICS: dict[str, tuple[str, dict]] = {
    "/loop": ("companion.LoopRecord", schema(LoopRecord, "One control loop. ENU/FLU unless a name says ned; "
                                                         "thrust_norm is 0..1.")),
    "/vo": (
        "companion.VoSample",
        {
            "type": "object",
            "description": "A VO sample after conversion to the vehicle frame (ENU/FLU), with its raw fields.",
            "properties": {
                "seq": {"type": "integer"},
                "capture_time_us": {"type": "integer"},
                "source": {"type": "string"},
                "reset_counter": {"type": "integer"},
                "quality": {"type": "integer"},
                "p_enu_m": _VEC3,
                "q_enu_flu": _QUAT,
                "v_enu_m_s": _VEC3,
                "accepted": {"type": "boolean"},
                "reason": {"type": "string"},
                "stamp_us": {"type": "integer", "description": "the sender's own stamp, before mapping"},
                "frame": {"type": "string"},
                "clock": {"type": "object", "description": "the source's clock mapping (companion.daemon.vo_clock)"},
            },
        },
    ),
    "/telemetry": ("companion.Telemetry", {"type": "object", "description": "Vehicle telemetry (MAVLink fields as received)."}),
    "/events": ("companion.Event", schema(EventRecord)),
    "/controller/snapshot": ("companion.ControllerSnapshot", schema(SnapshotRecord)),
}


#: MAVLink types recorded in binary, each on ``/telemetry/NAME`` (companion.daemon.inputs.TELEMETRY_TYPES)
TELEMETRY_TYPES = ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ESTIMATOR_STATUS", "STATUSTEXT",
                   "COMMAND_ACK", "SYS_STATUS", "EXTENDED_SYS_STATE", "POSITION_TARGET_LOCAL_NED", "ATTITUDE_TARGET",
                   "GPS_GLOBAL_ORIGIN")
_MAVLINK = {t: record_wire.MavlinkLayout(t) for t in TELEMETRY_TYPES}


class Encoded(NamedTuple):
    """One message as it goes into a file (or out to a live viewer)."""

    channel_topic: str
    schema_name: str
    schema_encoding: str  # "ros1msg" or "jsonschema"
    schema_data: bytes
    message_encoding: str  # "ros1" or "json"
    data: bytes


def _json_schema(topic: str) -> tuple[str, str, bytes, str]:
    name, js = TOPICS[topic]
    return name, "jsonschema", json.dumps(js).encode(), "json"


_SCHEMAS = {t: _json_schema(t) for t in TOPICS}
_SCHEMAS["/loop"] = (record_wire.LOOP.name, "ros1msg", record_wire.LOOP.schema_bytes, "ros1")
_SCHEMAS["/vo"] = (record_wire.VO.name, "ros1msg", record_wire.VO.schema_bytes, "ros1")
for _t, _m in _MAVLINK.items():
    _SCHEMAS[f"/telemetry/{_t}"] = (_m.layout.name, "ros1msg", _m.layout.schema_bytes, "ros1")

#: every channel a file registers at its start: channel topic -> (schema name, schema encoding,
#: schema bytes, message encoding)
CHANNELS: dict[str, tuple[str, str, bytes, str]] = dict(_SCHEMAS)


def encode_message(topic: str, obj: Any, log_time_ns: int | None = None, vo=(),
                   vo_state: record_wire.VoWriteState | None = None) -> Encoded:
    """``obj`` offered on ``topic`` (a record or a dict) as its channel, schema and bytes. /loop
    takes a `LoopRecord` or a /loop dict (read as `LoopRecord.from_dict`: unknown keys dropped)
    and ``vo``, the VO samples it carries (``(receive time ns, /vo dict)``, wire version 3).
    ``log_time_ns``: the log time the message is written with (/loop and /vo write some times
    relative to it, companion.daemon.record_wire; required for /vo; for /loop None means
    ``t_mono_ns``, as the daemon offers it). ``vo_state``: the VO clock mapping as last written
    in this file (None: written in full)."""
    if topic == "/loop":
        rec = obj if isinstance(obj, LoopRecord) else LoopRecord.from_dict(obj)
        return Encoded("/loop", *_SCHEMAS["/loop"][:3], "ros1", record_wire.encode_loop(rec, log_time_ns, vo, vo_state))
    if topic == "/vo":
        if log_time_ns is None:
            raise ValueError("encode_message('/vo', ...): the log time is needed "
                             "(the capture time is written relative to it)")
        state = record_wire.VoWriteState() if vo_state is None else vo_state
        return Encoded("/vo", *_SCHEMAS["/vo"][:3], "ros1", record_wire.encode_vo(obj, int(log_time_ns), 0, state))
    if topic == "/telemetry" and isinstance(obj, dict):
        m = _MAVLINK.get(obj.get("mavpackettype", ""))
        if m is not None:
            try:
                data = m.encode(obj)
            except (KeyError, TypeError, ValueError, OverflowError, struct.error):  # not as the dialect says: kept, as JSON
                pass
            else:
                ch = f"/telemetry/{m.type}"
                return Encoded(ch, *_SCHEMAS[ch][:3], "ros1", data)
    return Encoded(topic, *_SCHEMAS[topic][:3], "json", encode_json(obj))


def to_jsonable(obj: Any) -> Any:
    """numpy arrays and scalars -> lists and floats; non-finite floats -> None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):
        return to_jsonable(obj.tolist())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


def _np_default(o: Any) -> Any:
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def encode_json(obj: Any) -> bytes:
    """Compact JSON of a dict or a record (``to_dict``, companion.daemon.records); numpy arrays as
    lists; NaN/inf as null (the slow path only when there are any)."""
    if hasattr(obj, "to_dict"):
        obj = obj.to_dict()
    text = json.dumps(obj, separators=(",", ":"), default=_np_default)
    if "NaN" in text or "Infinity" in text:
        text = json.dumps(to_jsonable(obj), separators=(",", ":"))
    return text.encode()


# --------------------------------------------------------------------- reading back (re-exported by companion.daemon.recorder)
def read_mcap(path: str | pathlib.Path, *, strict: bool = False, max_chunk_bytes: int = MAX_CHUNK_BYTES) -> McapContents:
    """Every message of one file, complete or cut short by a crash, checked (CRCs, bounded
    decompression; companion.daemon.mcap_read): ``problems`` names anything damaged or skipped.

    ``complete`` is True when the file ends with its footer (closed cleanly).
    """
    return _read_mcap(path, TOPICS, strict=strict, max_chunk_bytes=max_chunk_bytes)


def loop_records(contents: McapContents) -> list[tuple[int, LoopRecord]]:
    """The ``/loop`` messages of a file as `LoopRecord` (log time ns, record), older records included."""
    return [(t, LoopRecord.from_dict(m)) for t, m in contents.messages.get("/loop", [])]
