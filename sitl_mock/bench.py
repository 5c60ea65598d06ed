"""Real-time factor and CPU of the mock while it flies: ``python -m sitl_mock.bench``.

Starts ``sitl-mock`` as a process on free loopback ports, flies it with a pymavlink client that
streams offboard attitude setpoints at 50 Hz with an altitude loop (hover at 1.5 m), forwards the
camera as ODOMETRY in vision mode, then asks the mock to stop and prints the mock's own summary
(simulated time / wall time, process CPU, time lost when the physics fell behind) as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import socket
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as m  # noqa: E402

from companion import procs  # noqa: E402
from companion.local_stack import MockPorts, mock_argv  # noqa: E402


def run(speed: float, duration_s: float, vision: bool, extra: list[str]) -> dict:
    ports = MockPorts.choose()
    cmd = mock_argv(ports, "--json", "--speed", str(speed), *(["--vision"] if vision else []), *extra)
    # the mock's summary on its stdout (read below), its stderr on ours
    proc = procs.start("mock", cmd, None, stdout=subprocess.PIPE, cwd=pathlib.Path.cwd())
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.api_remote}", source_system=255, dialect="common")
    cam_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cam_sock.bind(("127.0.0.1", ports.camera_port))
    cam_sock.setblocking(False)
    try:
        if conn.wait_heartbeat(timeout=15) is None:
            raise RuntimeError("no HEARTBEAT from sitl-mock")
        from companion import vo
        from companion.daemon.vo_clock import VoClock

        vo_clock = VoClock("sender")

        lpos, armed, next_try = None, False, 0.0
        t_end = time.monotonic() + duration_s / speed
        next_sp = 0.0
        while time.monotonic() < t_end:
            msg = conn.recv_match(blocking=True, timeout=0.005)
            while msg is not None:
                if msg.get_type() == "LOCAL_POSITION_NED":
                    lpos = msg
                elif msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1:
                    armed = bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
                msg = conn.recv_match(blocking=False)
            while True:  # vision mode: forward the camera (VIO frame -> LOCAL_NED, identity mount)
                try:
                    s = vo.decode(cam_sock.recv(2048))
                except BlockingIOError:
                    break
                if vision:
                    p, q = s.p_vio_m, s.q_vio_cam
                    t_cap_us, _ = vo_clock.map(s.capture_time_us, time.monotonic_ns() // 1000)  # camera's clock -> ours
                    conn.mav.odometry_send(t_cap_us, 1, 12, p[0], -p[1], -p[2], [q[0], q[1], -q[2], -q[3]],
                                           *[math.nan] * 6, [math.nan] + [0.0] * 20, [math.nan] + [0.0] * 20,
                                           s.reset_counter, m.MAV_ESTIMATOR_TYPE_VIO, s.quality)
            now = time.monotonic()
            if now >= next_sp:
                next_sp = now + 0.02
                thrust = 0.4 if lpos is None else 0.4 + 0.12 * (1.5 + lpos.z) + 0.15 * lpos.vz
                conn.mav.set_attitude_target_send(0, 1, 1, 0b111, [1, 0, 0, 0], 0, 0, 0, min(0.8, max(0.1, thrust)))
                if not armed and lpos is not None and now >= next_try:  # (re)try until armed
                    next_try = now + 1.0
                    if vision:
                        conn.mav.set_gps_global_origin_send(1, 473977420, 85455940, 488000)
                    conn.mav.command_long_send(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                    conn.mav.command_long_send(1, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as c:
            c.sendto(b'{"cmd": "shutdown"}', ("127.0.0.1", ports.control_port))
        out, _ = proc.popen.communicate(timeout=20)
        summary = json.loads(out.decode().strip().splitlines()[-1])
        summary["altitude_m_at_end"] = None if lpos is None else round(-lpos.z, 3)
        summary["load_avg_1min"] = os.getloadavg()[0]
        summary["vision"] = vision
        return summary
    finally:
        proc.stop()
        conn.close()
        cam_sock.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl_mock.bench", description=__doc__.split("\n")[0])
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--duration", type=float, default=30.0, help="simulated seconds of flight")
    p.add_argument("--vision", action="store_true")
    p.add_argument("extra", nargs="*", help="further sitl-mock arguments (after --)")
    args = p.parse_args(argv)
    print(json.dumps(run(args.speed, args.duration, args.vision, args.extra)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
