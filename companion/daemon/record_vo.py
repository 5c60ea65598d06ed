"""The /vo samples on the wire (companion.daemon.record_wire has /loop and the telemetry): the
``companion/VoSample`` ros1 layouts of wire versions 1-3 and their way back to the /vo dicts
every reader has always seen (`vo_dict`).

Wire version 3 (issue 14): the daemon's samples travel inside the /loop record written after
them (``companion/VoSample[] vo``; companion.daemon.recorder_vo decides which), each with its
receive time relative to the message's log time (``recv_after_log_ns``: the /vo log time it had
as a message of its own), its capture time relative to that (``capture_before_recv_us``) and the
sender's stamp relative to the capture time (``stamp_offset_us``, the clock's mapping offset,
constant while it holds). A sample that no /loop record takes in is a /vo message of the same
type (``recv_after_log_ns`` 0). The clock mapping's slow state (``companion/VoClock``: converged,
offset, drift, round trip, counts, the strings) is written only when it differs from the last one
written (``clock`` has one element, else none); the writer writes it again after each flush
(`VoWriteState.reset`: each chunk starts with it), and the reader (`VoReadState`, one per file)
fills it in, so the dicts read back are those of version 2. Its running mean latency
(``clock_latency_ms``) changes with every sample and stays on the sample.
"""

from __future__ import annotations

import math

from companion.daemon.ros1_codec import Layout

_NAN = math.nan
#: a sample's receive time is written relative to its message's log time in an int32 of ns
REL_NS_MAX = 2**31 - 1

# --------------------------------------------------------------------- versions 1 and 2 (read)
_VO_CLOCK = [("bool", 0, "clock_converged"), ("float64", 0, "clock_offset_s"), ("float32", 0, "clock_drift_ppm"),
             ("float32", 0, "clock_latency_ms"), ("float32", 0, "clock_timesync_rtt_ms"),
             ("int32", 0, "clock_reacquisitions"), ("int32", 0, "clock_timesync_samples"),
             ("int32", 0, "clock_timesync_resets")]
_VO_FIXED = [("int64", 0, "seq"), ("int64", 0, "capture_time_us"), ("int64", 0, "stamp_us"),
             ("int32", 0, "reset_counter"), ("int32", 0, "quality"), ("float32", 0, "pose_var_m2"),
             ("float32", 3, "p_enu_m"), ("float32", 4, "q_enu_flu"), ("float32", 3, "v_enu_m_s"),
             ("float32", 3, "omega_flu_rad_s"), ("bool", 0, "accepted"), ("bool", 0, "has_pose"),
             ("bool", 0, "has_clock")]
_VO_OUT = [k for _, _, k in _VO_FIXED if k not in ("has_pose", "has_clock")]

# --------------------------------------------------------------------- version 3 (written)
_CLOCK_FIELDS = [("bool", 0, "converged"), ("float64", 0, "offset_s"), ("float32", 0, "drift_ppm"),
                 ("float32", 0, "timesync_rtt_ms"), ("int32", 0, "reacquisitions"), ("int32", 0, "timesync_samples"),
                 ("int32", 0, "timesync_resets")]
_CLOCK_STRINGS = ("clock", "method")
CLOCK = Layout("companion/VoClock", _CLOCK_FIELDS, _CLOCK_STRINGS,
               comment="A VO source's clock mapping (companion.daemon.vo_clock): offset = local - remote, s.\n"
                       "Written only when it changed: a sample without one has the last one written before it.")
_VO_WIRE = [("int32", 0, "recv_after_log_ns"), ("bool", 0, "accepted"), ("bool", 0, "has_pose"),
            ("bool", 0, "has_clock"), ("bool", 0, "stamp_kept"), ("int32", 0, "reset_counter"), ("int32", 0, "quality"),
            ("float32", 0, "pose_var_m2"), ("int64", 0, "seq"), ("int64", 0, "stamp_offset_us"),
            ("int64", 0, "capture_before_recv_us"), ("float32", 0, "clock_latency_ms"),
            ("float32", 3, "p_enu_m"), ("float32", 3, "v_enu_m_s"), ("float32", 4, "q_enu_flu"),
            ("float32", 3, "omega_flu_rad_s")]
_VO_STRINGS = ("frame", "source", "reason")
VO = Layout("companion/VoSample", _VO_WIRE, _VO_STRINGS, arrays=[(CLOCK, "clock")],
            comment="A VO sample after conversion to the vehicle frame (ENU/FLU), with its raw fields and its\n"
                    "source's clock mapping; has_pose false: only the rejection (accepted, reason, source) is known.\n"
                    "Wire version 3: received at the message's log time + recv_after_log_ns; capture_time_us =\n"
                    "receive time (us) - capture_before_recv_us; stamp_us (the sender's stamp) = capture_time_us -\n"
                    "stamp_offset_us if stamp_kept, else -1; clock: the mapping when it changed (else the last one).",
            constants=("uint8 WIRE_VERSION=3",))
_NAN_V = {3: (_NAN,) * 3, 4: (_NAN,) * 4}
#: p and v in the order /loop has them (p_enu_m, v_enu_m_s: zstd matches /loop's copy in one run)
_VO_VECTORS = (("p_enu_m", 3), ("v_enu_m_s", 3), ("q_enu_flu", 4), ("omega_flu_rad_s", 3))


def _num(v, default=_NAN):
    return default if v is None else v


def _pack(layout: Layout, vals: list, strings, arrays=()) -> bytes:
    try:
        return layout.encode(vals, strings, arrays)
    except OverflowError:  # a finite value beyond float32's range: written as +-inf, as numpy rounds it
        vals = [math.copysign(math.inf, v) if isinstance(v, float) and math.isfinite(v) and abs(v) > 3.4e38 else v
                for v in vals]
        return layout.encode(vals, strings, arrays)


class VoWriteState:
    """What the writer of one file last wrote of the clock mapping (`reset`: write it again next)."""

    __slots__ = ("clock",)

    def __init__(self) -> None:
        self.clock: tuple | None = None

    def reset(self) -> None:
        self.clock = None


class VoReadState:
    """What the reader of one file last read of the clock mapping (`reset` after damage: unknown)."""

    __slots__ = ("clock",)

    def __init__(self) -> None:
        self.clock: dict | None = None

    def reset(self) -> None:
        self.clock = None


def encode_vo(d: dict, recv_ns: int, recv_after_log_ns: int, state: VoWriteState) -> bytes:
    """A /vo dict (`VoPose.record`, or a bare rejection) received at ``recv_ns`` as a
    ``companion/VoSample`` (wire version 3) in a message logged ``recv_after_log_ns`` before it;
    its clock written when it differs from ``state``'s."""
    has_pose = "seq" in d
    capture = int(d.get("capture_time_us", 0))
    stamp = int(d.get("stamp_us", -1))
    clock = d.get("clock")
    c = clock or {}
    elements: list[bytes] = []
    if clock is not None:
        cv = [bool(c.get("converged", False)), float(_num(c.get("offset_s"))), float(_num(c.get("drift_ppm"))),
              float(_num(c.get("timesync_rtt_ms"))), int(c.get("reacquisitions", 0)), int(c.get("timesync_samples", 0)),
              int(c.get("timesync_resets", 0))]
        cs = (str(c.get("clock", "")), str(c.get("method", "")))
        key = (*cv, *cs)
        if key != state.clock:
            elements.append(_pack(CLOCK, cv, cs))
            state.clock = key
    vals = [int(recv_after_log_ns), bool(d.get("accepted", False)), has_pose, clock is not None, stamp != -1,
            int(d.get("reset_counter", 0)), int(d.get("quality", 0)), float(_num(d.get("pose_var_m2"))),
            int(d.get("seq", 0)), capture - stamp if stamp != -1 else 0,
            int(recv_ns) // 1000 - capture if has_pose else 0, float(_num(c.get("latency_ms")))]
    for name, n in _VO_VECTORS:
        v = d.get(name)
        vals.extend(_NAN_V[n] if v is None else (v.tolist() if hasattr(v, "tolist") else [_num(x) for x in v]))
    strings = (str(d.get("frame", "")), str(d.get("source", "")), str(d.get("reason", "")))
    return _pack(VO, vals, strings, (elements,))


def _jsonable(v):
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, list):
        return [x if math.isfinite(x) else None for x in v] if v and isinstance(v[0], float) else v
    return v


def vo_dict(m: dict, log_time_ns: int | None = None, state: VoReadState | None = None) -> dict:
    """A decoded ``companion/VoSample`` (wire version 1, 2 or 3) as the JSON /vo object; version 3:
    ``log_time_ns`` is the receive time (the message's log time + ``recv_after_log_ns``) and
    ``state`` the file's clock mapping so far (updated)."""
    clock3 = None
    if "recv_after_log_ns" in m:  # version 3
        if m.get("clock") and state is not None:
            state.clock = m["clock"][0]
        clock3 = m["clock"][0] if m.get("clock") else (state.clock if state is not None else None)
    if not m.get("has_pose"):
        return {"accepted": bool(m.get("accepted")), "reason": m.get("reason", ""), "source": m.get("source", "")}
    before = m.get("capture_before_recv_us", m.get("capture_before_log_us"))  # version 3, 2
    if before is not None:
        m = dict(m)
        m["capture_time_us"] = int(log_time_ns or 0) // 1000 - before
        m["stamp_us"] = m["capture_time_us"] - m["stamp_offset_us"] if m.get("stamp_kept") else -1
    out = {k: _jsonable(m.get(k)) for k in _VO_OUT}
    out["accepted"] = bool(out["accepted"])
    for k in ("frame", "source", "reason"):
        out[k] = m.get(k, "")
    if m.get("has_clock"):
        if "recv_after_log_ns" in m:
            if clock3 is None:  # after a damaged chunk, before the next clock written: not known
                return out
            clock = {"clock": clock3.get("clock", ""), "method": clock3.get("method", "")}
            for _, _, k in _CLOCK_FIELDS:
                clock[k] = _jsonable(clock3.get(k))
            clock["latency_ms"] = _jsonable(m.get("clock_latency_ms"))
        else:
            clock = {"clock": m.get("clock_clock", ""), "method": m.get("clock_method", "")}
            for _, _, k in _VO_CLOCK:
                clock[k[6:]] = _jsonable(m.get(k))
        clock["converged"] = bool(clock["converged"])
        out["clock"] = clock
    return out
