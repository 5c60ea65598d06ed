"""A daemon recording with a damaged chunk: `companion replay` and `companion analyze` name the
damage and what was skipped, and replay never steps the controller across the gap (before issue
12 the reader stopped at the damaged chunk without a word and the replay said EXACT)."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys

import numpy as np

from companion.daemon.app import Daemon
from companion.daemon.config import load_daemon_config
from companion.daemon.link import Link, VehicleState
from companion.daemon.vo_sources import VoPose
from companion.procs import REPO, free_udp_port
from companion.replay import replay
from tests.daemon.mcap_blob import chunk_spans
from tests.daemon.test_loop_config import SITL


def _shadow_recording(tmp_path, loops=600):
    """A real daemon stepped offline in shadow mode with adaptation on: every loop computes and
    adapts, so the controller's state changes from loop to loop."""
    async def run():
        t = [10_000_000_000]
        d = Daemon(load_daemon_config(SITL, {"mode.kind": "shadow", "mode.shadow_adapt": True,
                                             "recorder.dir": str(tmp_path / "rec"), "checkpoint.path": None}),
                   clock_ns=lambda: t[0])
        d.link = Link(f"udpin:127.0.0.1:{free_udp_port()}", clock_ns=lambda: t[0])
        d.recorder.start()
        try:
            d.link.vehicle = VehicleState(heartbeat_t_s=0.0, armed=True, custom_mode=3 << 16, mode="POSCTL")
            for seq in range(loops):
                t[0] += 10_000_000
                p = np.array([0.3 * np.sin(seq * 0.02), 0.0, 1.0])
                d.on_pose(VoPose(seq, t[0] // 1000, p, np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), 0, 100,
                                 "udp"))
                d.px4_setpoint = (t[0], np.array([0.2, -0.1, 1.2]))
                d._step(seq, t[0], 0.01)
        finally:
            d.link.conn.close()
            d.recorder.close()
        assert d.recorder.drops == 0
        return d.recorder.current_path

    return asyncio.run(run())


def _damage_middle_chunk(path) -> int:
    blob = bytearray(open(path, "rb").read())
    chunks = chunk_spans(blob)
    assert len(chunks) >= 5, len(chunks)
    off, length = chunks[len(chunks) // 2]
    blob[off + 9 + length - 40] ^= 0x10
    open(path, "wb").write(blob)
    return off


def test_replay_and_analyze_name_a_damaged_chunk(tmp_path):
    path = _shadow_recording(tmp_path)
    clean = replay(path)
    assert clean["steps"] > 550 and all(v == 0.0 for v in clean["max_abs_diff"].values()), clean
    assert clean["problems"] == [] and clean["unreplayed_after_gap"] == 0
    off = _damage_middle_chunk(path)
    r = replay(path)
    assert any(f"byte {off}: damaged" in p and "chunk skipped" in p for p in r["problems"]), r["problems"]
    assert r["unreplayed_after_gap"] > 100  # no snapshot after the gap: the rest is not replayed ...
    assert all(v == 0.0 for v in r["max_abs_diff"].values())  # ... and what was replayed is exact
    assert r["steps"] < clean["steps"] - 100
    out = subprocess.run([sys.executable, "-m", "companion", "replay", path], capture_output=True, text=True,
                         cwd=REPO, timeout=300)
    assert f"byte {off}: damaged" in out.stderr and "not replayed" in out.stdout, out
    out = subprocess.run([sys.executable, "-m", "companion", "analyze", path, "--json"], capture_output=True,
                         text=True, cwd=REPO, timeout=300)
    assert out.returncode == 0, out.stderr
    m = json.loads(out.stdout)
    assert any(f"byte {off}: damaged" in p for p in m["problems"]) and not m["seq_contiguous"]
    out = subprocess.run([sys.executable, "-m", "companion", "analyze", path], capture_output=True, text=True,
                         cwd=REPO, timeout=300)
    assert "file problems    1" in out.stdout and f"byte {off}" in out.stdout
