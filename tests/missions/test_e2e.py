"""End to end: sitl_mock, router, daemon and a mission as separate processes over UDP loopback.

The router reaches the mock through a serial pseudo-terminal at 921600 baud (the mock's UDP
link bridged to a pty, as the flight controller's UART would be). MAVSDK (inside `companion
fly`) is the router's second client, a pymavlink ground station the third. One flight checks:
arm, take-off, setpoint jumps and a circle tracked within stated bounds judged by the mock's
ground truth, landing and disarm; the daemon's MCAP has one loop record per period with
contiguous sequence numbers; the router's counters show no loss. A second, short flight kills
the daemon (SIGKILL) in the air, during its take-off: the ground station stays connected and sees PX4's
offboard-loss action (COM_OBL_RC_ACT = Land) bring the vehicle down and disarm it.
"""

from __future__ import annotations

import json
import pathlib
import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest
import yaml

from companion import analysis
from companion.local_stack import CAMERA_FRAME_YAW_DEG, Ports, daemon_answers, daemon_argv, start_stack
from companion.procs import REPO, Stack, tail, wait_until

from ._util import PYTHON, PtyUdpBridge

pytestmark = pytest.mark.e2e
pytest.importorskip("sitl_mock.vehicle", reason="sitl_mock.vehicle (H3) is not in this tree")
from sitl_mock.truth import read_truth  # noqa: E402

#: Bounds the flight is judged by: the mock's ground truth against the daemon's reference.
HOLD_RMSE_M = 0.10  # each setpoint of the jumps, from 2.5 s after the jump until the next one
CIRCLE_RMSE_M = 0.20  # the circle after its first 2 s
FRAME_AGREEMENT_M = 0.05  # median distance of the daemon's VO estimate to the mapped truth

MISSION = {
    "name": "e2e",
    "description": "take-off, x/y/z setpoint jumps, a circle r = 0.9 m at 1 m, land",
    "takeoff": {"ramp_s": 4.0, "settle_s": 2.0},
    "legs": [
        {"name": "jumps", "trajectory": {"type": "jumps", "hold_s": 5,
                                         "points_enu_m": [[0, 0, 1], [0.5, 0, 1], [0.5, 0.5, 1], [0.5, 0.5, 1.4], [0.9, 0, 1]]}},
        {"name": "circle", "duration_s": 12,
         "trajectory": {"type": "circle", "center_enu_m": [0, 0, 1], "radius_m": 0.9, "period_s": 12}},
    ],
    "limits": {"max_error_m": 1.5},
}


class Gcs(threading.Thread):
    """A pymavlink ground station on the router's gcs endpoint; records the vehicle's heartbeats."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        from pymavlink import mavutil

        self.armed_flag = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190, dialect="common")
        self.heartbeats: list[tuple[float, bool]] = []  # (monotonic s, armed)
        self.stop = False

    def run(self):
        next_hb = 0.0
        while not self.stop:
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            now = time.monotonic()
            if msg is not None and msg.get_type() == "HEARTBEAT" and (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1):
                self.heartbeats.append((now, bool(msg.base_mode & self.armed_flag)))
            if now >= next_hb:  # pymavlink's udpin sends once it has heard the router
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                next_hb = now + 1.0

    def max_gap_s(self, t_from: float, t_to: float) -> float:
        ts = [t for t, _ in self.heartbeats if t_from <= t <= t_to]
        edges = [t_from, *ts, t_to]
        return max(b - a for a, b in zip(edges, edges[1:]))

    def disarmed_since(self, t: float) -> bool:
        return bool(self.heartbeats) and self.heartbeats[-1][0] > t and not self.heartbeats[-1][1]

    def close(self):
        self.stop = True
        self.join(2)
        self.conn.close()


def _altitude_m(log_path) -> float:
    """The last altitude (m, the daemon's estimate) in a `companion fly` progress log."""
    heights = [float(line.split("p_enu [", 1)[1].split("]")[0].split()[2])
               for line in log_path.read_text().splitlines() if "p_enu [" in line]
    return heights[-1] if heights else float("nan")


def fly(stack: Stack, ports: Ports, mission_path, name: str, watch: bool):
    return stack.start(name, [PYTHON, "-m", "companion", "fly", str(mission_path), "--json",
                              "--mavlink", f"udpin://127.0.0.1:{ports.mavsdk}",
                              "--daemon", f"tcp://127.0.0.1:{ports.daemon_socket}"], watch=watch).popen


@dataclass
class Flights:
    """What the two flights left behind, for the tests below to judge."""

    run_dir: pathlib.Path
    result: dict  # `companion fly --json` of flight 1
    loops: analysis.Run  # the daemon's MCAP of flight 1
    router: dict  # the router's counters at the end
    gcs: Gcs
    t_kill: float
    t_end: float
    mission2_code: int | None
    exit_codes: dict
    wall_minus_mono_s: float


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> Flights:
    """Flight 1: the mission. Flight 2: take off and SIGKILL the daemon above 0.6 m."""
    tmp_path = tmp_path_factory.mktemp("e2e")
    ports = Ports.choose()
    (tmp_path / "mission.yaml").write_text(yaml.safe_dump(MISSION, sort_keys=False))
    hover = dict(MISSION, name="hover", legs=[{"name": "hover", "duration_s": 60,
                                                "trajectory": {"type": "setpoint", "p_enu_m": [0, 0, 1]}}])
    (tmp_path / "hover.yaml").write_text(yaml.safe_dump(hover, sort_keys=False))
    wall_minus_mono_s = (time.time_ns() - time.monotonic_ns()) * 1e-9
    daemon_cfg = REPO / "configs" / "daemon" / "sitl.yaml"
    bridge = PtyUdpBridge(ports.mock.api_remote)
    bridge.start()
    gcs = Gcs(ports.gcs)
    gcs.start()
    stack = Stack(tmp_path)
    try:
        start_stack(stack, ports, daemon_cfg, vehicle_url=f"serial:{bridge.slave_path}:921600")
        # --- flight 1: the mission; MAVSDK flies it from inside `companion fly`
        t_flight1 = time.monotonic()
        mission = fly(stack, ports, tmp_path / "mission.yaml", "mission", watch=False)
        # the mission ends by itself; the bound only guards against a hang
        wait_until(lambda: mission.poll() is not None, 600, "flight 1's mission to end", watch=stack, interval_s=0.5)
        log = (tmp_path / "mission.log").read_text()
        result = json.loads(log[log.find("{\n"):log.rfind("}") + 1]) if "{\n" in log else {"ok": False, "phases": []}
        # landed and disarmed (normally, or by the daemon's landing after an abort)
        wait_until(lambda: gcs.disarmed_since(t_flight1 + 10), 60, "the vehicle disarmed after flight 1", watch=stack)
        stack.stop(stack.get("daemon"), forget=True)  # SIGTERM: the daemon finishes its MCAP
        flight1 = sorted((tmp_path / "daemon").glob("*.mcap"))
        loops = analysis.load_run(flight1)
        (tmp_path / "flight1").mkdir()
        for f in flight1:
            f.rename(tmp_path / "flight1" / f.name)

        # --- flight 2: take off, SIGKILL the daemon in the air
        daemon2 = stack.start("daemon2", daemon_argv(daemon_cfg, ports.daemon_overrides(tmp_path)))
        wait_until(lambda: daemon_answers(ports.daemon_socket), 30, "the restarted daemon", watch=stack)
        mission2 = fly(stack, ports, tmp_path / "hover.yaml", "mission2", watch=True)
        wait_until(lambda: _altitude_m(tmp_path / "mission2.log") > 0.6, 60, "flight 2 above 0.6 m", watch=stack)
        t_kill = time.monotonic()
        stack.kill9(daemon2)
        wait_until(lambda: mission2.poll() is not None, 600, "flight 2's mission to end without its daemon", interval_s=0.5)
        wait_until(lambda: gcs.disarmed_since(t_kill), 60, "the GCS to see the vehicle land and disarm")
        t_end = time.monotonic()
        router = json.loads((tmp_path / "router.json").read_text())
    finally:
        codes = stack.stop_all()
        gcs.close()
        bridge.close()
    return Flights(tmp_path, result, loops, router, gcs, t_kill, t_end, mission2.returncode, codes, wall_minus_mono_s)


def test_router_over_the_serial_pty_loses_nothing(flights):
    """Nothing lost or corrupted in transit, nothing dropped toward the vehicle or the daemon."""
    endpoints = flights.router["endpoints"]
    for name, e in endpoints.items():
        assert e["seq_lost"] == 0 and e["crc_errors"] == 0 and e["seq_repeats"] == 0, (name, e)
    assert endpoints["vehicle"]["url"].startswith("serial:/dev/")
    assert endpoints["vehicle"]["tx_drops"] == 0 and endpoints["daemon"]["tx_drops"] == 0
    assert endpoints["vehicle"]["rx_msgs"] > 1000 and endpoints["vehicle"]["tx_msgs"] > 1000
    assert {"1/1"} == set(endpoints["vehicle"]["known"]) and {"1/191"} == set(endpoints["daemon"]["known"])


def test_killing_the_daemon_leaves_the_ground_station_connected(flights):
    """A heartbeat at least every 1.5 s through the daemon's death; PX4's offboard-loss action
    landed and disarmed the vehicle (seen by the GCS); the mission client said what happened."""
    assert flights.gcs.max_gap_s(flights.t_kill - 2.0, flights.t_end) < 1.5
    assert flights.gcs.disarmed_since(flights.t_kill)
    assert flights.mission2_code != 0 and "daemon" in (flights.run_dir / "mission2.log").read_text()


def test_daemon_records_one_loop_per_period(flights):
    """Contiguous sequence numbers; every period in the span has its record or was skipped after
    an overrun (the scheduler skips missed deadlines instead of bunching them), and skips are rare;
    preflight passed (nothing overridden)."""
    loops = flights.loops
    m = analysis.metrics(loops)
    assert m["seq_contiguous"], m["seq_gaps"]
    periods = round((loops.deadline_s[-1] - loops.deadline_s[0]) / m["nominal_period_s"]) + 1
    assert m["loops"] + m["skipped_periods"] == periods, m
    assert abs(m["nominal_period_s"] - 0.01) < 1e-6 and m["skipped_periods"] < 0.1 * periods, m
    assert not [e for e in loops.events if e.get("kind") == "preflight_overridden"]


def test_mission_flies_every_phase_lands_and_disarms(flights):
    result = flights.result
    assert result["ok"], (result.get("error"), tail(flights.run_dir / "mission.log", 12))
    assert [p["name"] for p in result["phases"]] == ["takeoff", "jumps", "circle"]
    assert analysis.metrics(flights.loops)["failsafe_events"] == []
    assert flights.exit_codes["mock"] == 0, tail(flights.run_dir / "mock.log")
    truth = read_truth(flights.run_dir / "truth.mcap")
    p_true = analysis.truth_positions(flights.loops, truth, flights.wall_minus_mono_s, CAMERA_FRAME_YAW_DEG)
    assert p_true[:, 2].max() > 1.3  # it flew: the truth reached the jumps' 1.4 m
    status = [s for s in read_truth(flights.run_dir / "truth.mcap", "/status")
              if s["wall_time_ns"] * 1e-9 - flights.wall_minus_mono_s <= flights.loops.t_mono_s[-1] + 1.0]
    assert any(s["armed"] for s in status) and not status[-1]["armed"] and status[-1]["landed"]


def test_tracking_within_bounds_judged_by_ground_truth(flights):
    loops = flights.loops
    truth = read_truth(flights.run_dir / "truth.mcap")
    # The frame mapping is right: the daemon's VO estimate sits on the truth.
    agreement = analysis.truth_metrics(loops, truth, flights.wall_minus_mono_s, CAMERA_FRAME_YAW_DEG)["frame_agreement_m"]
    assert agreement < FRAME_AGREEMENT_M, agreement
    assert flights.result["ok"], flights.result.get("error")
    err = np.linalg.norm(analysis.truth_positions(loops, truth, flights.wall_minus_mono_s, CAMERA_FRAME_YAW_DEG) - loops.ref_p_enu_m, axis=1)
    starts = [e["t_mono_s"] for e in loops.events if e.get("kind") == "mission_start"]
    t_jumps, t_circle = starts[-2], starts[-1]
    t = loops.t_mono_s
    hold = MISSION["legs"][0]["trajectory"]["hold_s"]
    holds = []
    for k in range(len(MISSION["legs"][0]["trajectory"]["points_enu_m"])):
        w = (t >= t_jumps + k * hold + 2.5) & (t < t_jumps + (k + 1) * hold)
        holds.append(float(np.sqrt(np.mean(err[w] ** 2))))
    w = (t >= t_circle + 2.0) & (t < t_circle + MISSION["legs"][1]["duration_s"])
    circle = float(np.sqrt(np.mean(err[w] ** 2)))
    print(f"e2e: hold RMSE {np.round(holds, 3).tolist()} m, circle RMSE {circle:.3f} m, frame agreement {agreement:.3f} m")
    assert max(holds) < HOLD_RMSE_M, holds
    assert circle < CIRCLE_RMSE_M, circle
