"""`sitl-mock` / `python -m sitl_mock`: the command line of the vehicle process.

Flags (docs/sitl_mock.md "Running it") override the mock config (``--config``, YAML in
configs/mock/); the scenario (``--scenario``) or :data:`sitl_mock.vehicle.DEFAULT_SCENARIO` is the
world. Exit status: 0 after a run, 2 for a bad config, scenario, parameter or flag (the message
names it), 1 when a port cannot be opened.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from dataclasses import replace

from sitl_mock.config import ConfigError, MockConfig, load_config
from sitl_mock.params import ParamError
from sitl_mock.vehicle import DEFAULT_SCENARIO, Vehicle
from sitl_mock.world.scenario import Scenario, ScenarioError, load_scenario

DESCRIPTION = "The vehicle process: plant + estimator + autopilot + camera behind PX4's MAVLink endpoints."


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sitl-mock", description=DESCRIPTION)
    p.add_argument("--config", help="mock config YAML (or a name in configs/mock/, e.g. 'vision')")
    p.add_argument("--scenario", help="scenario YAML (configs/scenarios/): wind, payloads, camera faults")
    p.add_argument("--speed", type=float, default=1.0, help="simulation speed relative to real time (default 1)")
    p.add_argument("--vision", action="store_true", help="vision-only position source (GPS off, EKF2_EV_CTRL)")
    p.add_argument("--api-port", type=int, help="offboard-API link listen port (PX4: 14580)")
    p.add_argument("--api-remote-port", type=int, help="offboard-API link remote port (PX4: 14540)")
    p.add_argument("--gcs-port", type=int, help="GCS link listen port (PX4: 18570)")
    p.add_argument("--gcs-remote-port", type=int, help="GCS link remote port (PX4: 14550)")
    p.add_argument("--camera-port", type=int, help="UDP port of the companion for VIO datagrams (default 14660)")
    p.add_argument("--no-camera", action="store_true", help="no VIO camera")
    p.add_argument("--odometry-port", type=int, help="also send the camera as MAVLink ODOMETRY to this port")
    p.add_argument("--camera-clock", choices=("own", "monotonic"),
                   help="camera stamps: its own clock (default: since boot + offset, drifting) or CLOCK_MONOTONIC")
    p.add_argument("--control-port", type=int, help="JSON control endpoint UDP port (0: off; default 14670)")
    p.add_argument("--truth", metavar="MCAP", help="write ground truth to this MCAP file")
    p.add_argument("--signing-key-file", metavar="PATH",
                   help="PX4's SD-card MAVLink signing key file (created by SETUP_SIGNING; signing on while it holds a key)")
    p.add_argument("--attitude-controller", choices=("px4", "neural_fxsmc"))
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="PX4 parameter override")
    p.add_argument("--seed", type=int)
    p.add_argument("--duration", type=float, default=0.0, help="stop after this much simulation time (s)")
    p.add_argument("--json", action="store_true", help="print the run summary as JSON on stdout at exit")
    p.add_argument("-v", "--verbose", action="store_true", help="echo STATUSTEXT on stderr")
    return p


def config_from_args(args) -> MockConfig:
    cfg = load_config(args.config)
    kw = {}
    if args.vision:
        kw["position_source"] = "vision"
    for flag, link, field_ in (("api_port", "api", "listen_port"), ("api_remote_port", "api", "remote_port"),
                               ("gcs_port", "gcs", "listen_port"), ("gcs_remote_port", "gcs", "remote_port")):
        v = getattr(args, flag)
        if v is not None:
            if not 1 <= v <= 65535:
                raise ConfigError(f"--{flag.replace('_', '-')} {v}: allowed range [1, 65535]")
            kw[link] = replace(kw.get(link, getattr(cfg, link)), **{field_: v})
    cam = cfg.camera
    if args.camera_port is not None:
        cam = replace(cam, port=args.camera_port)
    if args.odometry_port is not None:
        cam = replace(cam, odometry_port=args.odometry_port)
    if args.no_camera:
        cam = replace(cam, enabled=False)
    if args.camera_clock is not None:
        cam = replace(cam, clock=args.camera_clock)
    kw["camera"] = cam
    if args.control_port is not None:
        kw["control_port"] = args.control_port
    if args.truth:
        kw["truth_path"] = args.truth
    if args.signing_key_file is not None:
        kw["signing_key_file"] = args.signing_key_file
    if args.attitude_controller:
        kw["attitude_controller"] = args.attitude_controller
    if args.seed is not None:
        kw["seed"] = args.seed
    params = dict(cfg.params)
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--param {item!r}: expected NAME=NUMBER") from None
        if not sep:
            raise ConfigError(f"--param {item!r}: expected NAME=NUMBER")
    kw["params"] = params
    return replace(cfg, **kw)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
        overrides = dict(cfg.airframe) or None  # the config's airframe replaces the scenario's plant keys
        scenario = (load_scenario(args.scenario, overrides) if args.scenario
                    else Scenario.from_dict(DEFAULT_SCENARIO, plant_overrides=overrides))
        vehicle = Vehicle(cfg, scenario, args.speed, args.duration, args.verbose)
    except (ConfigError, ScenarioError, ParamError, ValueError) as exc:
        print(f"sitl-mock: {exc}", file=sys.stderr)
        return 2
    try:
        summary = asyncio.run(vehicle.run())
    except OSError as exc:
        print(f"sitl-mock: cannot open a port: {exc}", file=sys.stderr)
        return 1
    finally:
        vehicle.close()
    print(f"sitl-mock: exit after {summary['sim_s']} s simulated in {summary['wall_s']} s: rtf {summary['rtf']}, "
          f"cpu {summary['cpu']}, lost {summary['lost_s']} s", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
