"""`companion replay FILE.mcap [--json]`: re-run every recorded control step offline and compare.

The controller is rebuilt from the file's own ``config`` metadata (the controller YAML text),
restored from the file's first ``/controller/snapshot`` (W_hat, eps_hat after loop ``seq``), and
stepped through every later loop record that computed a command, with the recorded estimate,
reference, adaptation flag and period. The recorded ``u_p``, ``thrust_norm`` and ``q_d_ned_frd``
must come out again; the largest differences are printed (0 = an exact replay).
Exit code 1 if any difference exceeds ``--tol``.
"""

from __future__ import annotations

import json
import math
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser("replay", help="replay a daemon MCAP log through the controller and compare", description=__doc__)
    p.add_argument("mcap", help="a daemon recording (complete or cut short)")
    p.add_argument("--tol", type=float, default=1e-9, help="largest allowed difference (default 1e-9)")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.set_defaults(func=main)


def replay(path: str) -> dict:
    import numpy as np
    import yaml

    from companion.config import parse_controller_config
    from companion.control.cascade import PositionCascade, Reference
    from companion.control.neural_fxsmc import NeuralFxSMCState
    from companion.daemon.estimate import EstimateState
    from companion.daemon.loop import control_step
    from companion.daemon.recorder import read_mcap

    c = read_mcap(path)
    meta = c.metadata.get("config")
    if meta is None:
        raise ValueError(f"{path}: no 'config' metadata (not a daemon recording)")
    cfg = {k: json.loads(v) for k, v in meta.items()}
    controller = parse_controller_config(yaml.safe_load(cfg["controller_yaml"]), source=f"{path}:controller_yaml")
    fs = cfg["failsafe"]
    rate_hz = float(cfg["rate_hz"])
    snaps = c.messages["/controller/snapshot"]
    if not snaps:
        raise ValueError(f"{path}: no /controller/snapshot message to start from")
    # a snapshot after loop s is restored before loop s + 1 (the daemon also snapshots after it
    # changes the state outside the loop: eps_hat initialised, checkpoint restored)
    by_seq = {int(m["seq"]): m["state"] for _, m in snaps}
    first = min(by_seq)
    cascade = PositionCascade(controller)
    a = lambda v: np.array(v, dtype=float)  # noqa: E731
    n = 0
    worst = {"u_p": 0.0, "thrust_norm": 0.0, "q_d_ned_frd": 0.0}
    for _, m in c.messages["/loop"]:
        if m["seq"] - 1 in by_seq:
            cascade.restore(NeuralFxSMCState.from_dict(by_seq[m["seq"] - 1]))
        if m["seq"] <= first or "u_p" not in m:
            continue
        est = EstimateState(True, 0.0, a(m["p_enu_m"]), a(m["v_enu_m_s"]), a([1, 0, 0, 0]), float(m["yaw_enu_rad"]),
                            np.zeros(3), float(m.get("yaw_vo_from_mission_rad", 0.0)), 0)
        ref = Reference(a(m["ref_p_enu_m"]), a(m["ref_v_enu_m_s"]), a(m["ref_a_enu_m_s2"]), float(m["ref_yaw_enu_rad"]))
        cmd = control_step(cascade, est, ref, 1.0 / rate_hz, bool(m["adapt"]), float(fs["thrust_max_norm"]),
                           math.radians(float(fs["tilt_max_deg"])))
        n += 1
        if m["thrust_norm"] is None:  # a non-finite command was recorded (and not sent)
            worst["thrust_norm"] = max(worst["thrust_norm"], 0.0 if not cmd.finite else math.inf)
            continue
        worst["u_p"] = max(worst["u_p"], float(np.max(np.abs(cmd.target.u_p - a(m["u_p"])))))
        worst["thrust_norm"] = max(worst["thrust_norm"], abs(cmd.thrust_norm - float(m["thrust_norm"])))
        worst["q_d_ned_frd"] = max(worst["q_d_ned_frd"], float(np.max(np.abs(cmd.q_d_ned_frd - a(m["q_d_ned_frd"])))))
    return {"file": str(path), "from_seq": first, "snapshots": len(by_seq), "steps": n, "max_abs_diff": worst,
            "complete_file": c.complete}


def main(args) -> int:
    try:
        r = replay(args.mcap)
    except (OSError, ValueError, KeyError) as exc:
        print(f"companion replay: {exc}", file=sys.stderr)
        return 2
    ok = r["steps"] > 0 and all(v <= args.tol for v in r["max_abs_diff"].values())
    r["ok"] = ok
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        d = r["max_abs_diff"]
        print(f"{r['file']}: {r['steps']} steps replayed from after loop {r['from_seq']}: max |diff| u_p {d['u_p']:.3g}, "
              f"thrust {d['thrust_norm']:.3g}, q_d {d['q_d_ned_frd']:.3g} -> {'EXACT' if ok else 'MISMATCH'}")
    return 0 if ok else 1
