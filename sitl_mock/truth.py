"""Ground truth to the mock's own MCAP file (jsonschema-encoded JSON messages), for scoring.

Topics: ``/truth`` (state at ``truth.rate_hz``), ``/estimate`` (what PX4 would believe),
``/status`` (mode, arming, failsafe, once per change and every second) and ``/events``
(STATUSTEXT, control-endpoint actions, real-time reports). Log time is simulation time in ns;
``wall_time_ns`` in each message is the wall clock. Read back with ``mcap.reader``.
"""

from __future__ import annotations

import json
import pathlib
import time

from mcap.writer import CompressionType, Writer

_NUM = {"type": "number"}
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
_QUAT = {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4}
SCHEMAS = {
    "/truth": {
        "title": "sitl_mock.Truth", "type": "object",
        "properties": {"t_s": _NUM, "p_enu_m": _VEC3, "v_enu_m_s": _VEC3, "q_enu_flu": _QUAT,
                       "omega_flu_rad_s": _VEC3, "thrust_n": _NUM, "torque_flu_nm": _VEC3,
                       "on_ground": {"type": "boolean"}, "mass_kg": _NUM, "wind_force_enu_n": _VEC3,
                       "wall_time_ns": _NUM},
    },
    "/estimate": {
        "title": "sitl_mock.Estimate", "type": "object",
        "properties": {"t_s": _NUM, "p_enu_m": _VEC3, "v_enu_m_s": _VEC3, "q_enu_flu": _QUAT,
                       "xy_valid": {"type": "boolean"}, "z_valid": {"type": "boolean"},
                       "global_valid": {"type": "boolean"}, "ev_fusing": {"type": "boolean"},
                       "flags": {"type": "integer"}, "reset_counter": {"type": "integer"}, "wall_time_ns": _NUM},
    },
    "/status": {
        "title": "sitl_mock.Status", "type": "object",
        "properties": {"t_s": _NUM, "armed": {"type": "boolean"}, "nav_state": {"type": "string"},
                       "user_mode": {"type": "string"}, "failsafe": {"type": "string"},
                       "landed": {"type": "boolean"}, "wall_time_ns": _NUM},
    },
    "/events": {
        "title": "sitl_mock.Event", "type": "object",
        "properties": {"t_s": _NUM, "kind": {"type": "string"}, "text": {"type": "string"}, "wall_time_ns": _NUM},
    },
}


class TruthRecorder:
    """Owns the MCAP file; use as a context manager (``finish`` on exit, also after errors)."""

    def __init__(self, path: str | pathlib.Path):
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self._w = Writer(self._f, compression=CompressionType.NONE, chunk_size=256 * 1024)
        self._w.start(profile="", library="sitl_mock")
        self._ch = {}
        for topic, schema in SCHEMAS.items():
            sid = self._w.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
            self._ch[topic] = self._w.register_channel(topic, "json", sid)
        self.count = 0

    def write(self, topic: str, t_s: float, msg: dict) -> None:
        msg["t_s"] = t_s
        msg["wall_time_ns"] = time.time_ns()
        t_ns = int(t_s * 1e9)
        self._w.add_message(self._ch[topic], log_time=t_ns, data=json.dumps(msg).encode(), publish_time=t_ns)
        self.count += 1

    def finish(self) -> None:
        if self._f.closed:
            return
        self._w.finish()
        self._f.close()

    def __enter__(self) -> "TruthRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.finish()


def read_truth(path: str | pathlib.Path, topic: str = "/truth") -> list[dict]:
    """All messages of ``topic`` (decoded JSON, in log-time order) from a mock MCAP file."""
    from mcap.reader import make_reader

    out = []
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=[topic]):
            out.append(json.loads(message.data))
    return out
