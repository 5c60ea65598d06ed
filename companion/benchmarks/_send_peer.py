"""`companion bench loop`'s send timing: a vehicle-like UDP peer in its own process and MAVSDK's
native ``Offboard.set_attitude`` against it (moved out of companion/benchmarks/loop.py, unchanged)."""

from __future__ import annotations

import os
import socket
import time

import numpy as np

from companion.procs import free_udp_port


def _stats_us(ns: list[int]) -> dict:
    a = np.asarray(ns, dtype=float) / 1e3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max()), "n": int(a.size)}


class _Peer:
    """A UDP socket on loopback that receives everything and sends a PX4-like HEARTBEAT at 2 Hz to
    whoever wrote to it (and to ``announce_to``), so MAVSDK finds an autopilot. It runs in its own
    process (forked; on another core than this one if there is one), as the vehicle side does: a
    thread here would wake on every send and take the GIL in the middle of the loop it measures."""

    def __init__(self, announce_to: tuple[str, int] | None = None) -> None:
        import multiprocessing as mp

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        ctx = mp.get_context("fork")
        self._count = ctx.Value("q", 0)
        self._stop = ctx.Event()
        self._proc = ctx.Process(target=self._run, args=(announce_to,), daemon=True)
        self._proc.start()
        self.sock.close()  # the child has it

    @property
    def received(self) -> int:
        return self._count.value

    def _run(self, announce_to) -> None:
        from pymavlink.dialects.v20 import common as m

        mine = os.sched_getaffinity(0)
        others = set(range(os.cpu_count() or 1)) - mine
        if others:
            os.sched_setaffinity(0, others)
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass
        mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
        peers = set([announce_to] if announce_to else [])
        last = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last > 0.5:
                last = now
                hb = m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4,
                                                 m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, m.MAV_STATE_STANDBY, 3)
                data = hb.pack(mav)
                for p in list(peers):
                    self.sock.sendto(data, p)
            try:
                _, addr = self.sock.recvfrom(4096)
                with self._count.get_lock():
                    self._count.value += 1
                peers.add(addr)
            except (socket.timeout, OSError):
                pass

    def close(self) -> None:
        self._stop.set()
        self._proc.join(2)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(2)


def _mavsdk_send_us(iterations: int) -> dict:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.offboard.offboard import Attitude, Offboard

    port = free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    try:
        result = sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        peer = _Peer(announce_to=("127.0.0.1", port))
        try:
            system = sdk.first_autopilot(5.0)
            if system is None:
                raise RuntimeError(f"MAVSDK found no autopilot on udpin://127.0.0.1:{port} ({result})")
            offboard = Offboard(system)
            att = Attitude(roll_deg=1.0, pitch_deg=-2.0, yaw_deg=30.0, thrust_value=0.5)
            for _ in range(200):
                offboard.set_attitude(att)
            time.sleep(0.3)
            before = peer.received
            ts = []
            for i in range(iterations):
                att = Attitude(roll_deg=1.0, pitch_deg=-2.0, yaw_deg=30.0 + (i % 10), thrust_value=0.5)
                t0 = time.perf_counter_ns()
                offboard.set_attitude(att)
                ts.append(time.perf_counter_ns() - t0)
                time.sleep(0.0005)  # paced, so the peer can count what arrives
            time.sleep(0.3)
            out = _stats_us(ts)
            out["datagrams_at_peer"] = peer.received - before  # includes MAVSDK's own heartbeats/re-sends
            return out
        finally:
            peer.close()
    finally:
        sdk.destroy()
