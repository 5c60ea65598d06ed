"""`companion camera realsense`: a T265-class camera's pose stream -> the project's VIO datagrams.

Reads the pose stream with pyrealsense2 (optional extra ``camera``: ``pip install
'neural-fxsmc-companion[camera]'``; the T265 needs librealsense <= 2.53.1, see docs/daemon.md),
converts each pose frame (``companion.realsense``: T265 axes -> VIO world / camera FLU, device
timestamp mapped onto CLOCK_MONOTONIC) and sends one datagram per frame to the daemon's VO port
(``vo.udp``, default 127.0.0.1:14660). Every 10 s a line on stderr gives the rate, the clock
mapping (offset, drift, latency) and the tracker confidence.
"""

from __future__ import annotations

import socket
import sys
import time


def register(subparsers) -> None:
    p = subparsers.add_parser("camera", help="camera drivers that send VIO datagrams to the daemon",
                              description=__doc__)
    sub = p.add_subparsers(dest="driver", metavar="DRIVER")
    r = sub.add_parser("realsense", help="T265-class pose stream (pyrealsense2) -> VIO datagrams", description=__doc__)
    r.add_argument("--host", default="127.0.0.1", help="daemon host (default 127.0.0.1)")
    r.add_argument("--port", type=int, default=14660, help="daemon VO port, vo.udp.port (default 14660)")
    r.add_argument("--serial", help="device serial number (default: the first pose device)")
    r.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: run until killed)")
    r.set_defaults(func=main)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def main(args) -> int:
    from companion import vo
    from companion.realsense import T265Converter

    if not 1 <= args.port <= 65535:
        print(f"companion camera realsense: --port {args.port}: allowed range [1, 65535]", file=sys.stderr)
        return 2
    try:
        import pyrealsense2 as rs
    except ImportError:
        print("companion camera realsense: pyrealsense2 is not installed: pip install "
              "'neural-fxsmc-companion[camera]' (a T265 needs librealsense <= 2.53.1; on aarch64 build "
              "librealsense from source with -DBUILD_PYTHON_BINDINGS=ON, see docs/daemon.md)", file=sys.stderr)
        return 2
    pipe, cfg = rs.pipeline(), rs.config()
    if args.serial:
        cfg.enable_device(args.serial)
    cfg.enable_stream(rs.stream.pose)
    try:
        pipe.start(cfg)
    except RuntimeError as exc:
        print(f"companion camera realsense: no pose device: {exc}", file=sys.stderr)
        return 1
    conv = T265Converter()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t_end = time.monotonic() + args.duration if args.duration > 0 else float("inf")
    sent, t_report, last_conf = 0, time.monotonic() + 10.0, -1
    try:
        while time.monotonic() < t_end:
            frames = pipe.wait_for_frames()
            arrival_ns = time.monotonic_ns()
            pf = frames.get_pose_frame()
            if not pf:
                continue
            data = pf.get_pose_data()
            sample, event = conv.convert(data, pf.get_timestamp(), arrival_ns)
            last_conf = int(data.tracker_confidence)
            if event:
                print(f"companion camera realsense: clock: {event}", file=sys.stderr, flush=True)
            try:
                sock.sendto(vo.encode(sample), (args.host, args.port))
                sent += 1
            except OSError as exc:
                print(f"companion camera realsense: send: {exc}", file=sys.stderr)
            if time.monotonic() >= t_report:
                t_report += 10.0
                c = conv.clock.stats(arrival_ns // 1000)
                print(f"companion camera realsense: {sent} sent, clock {c['method']} offset {c['offset_s']} s "
                      f"drift {c['drift_ppm']} ppm latency {c['latency_ms']} ms, confidence {last_conf}",
                      file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        pipe.stop()
        sock.close()
    return 0
