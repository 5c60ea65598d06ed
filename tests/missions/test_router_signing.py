"""The router with signing on (companion.signing.FrameVerifier): what passes, what is dropped and
counted, and replays across a router restart. Real pymavlink frames over UDP loopback."""

from __future__ import annotations

import os
import subprocess

from companion import signing as sg
from companion.router import Router

from ._util import PYTHON, REPO
from .test_router import Clock, Peer, _frame, _mav, _pump

KEY = bytes(range(7, 39))


def _signed(mav, key=KEY, link_id=2):
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.link_id, mav.signing.timestamp = link_id, sg.now_timestamp()
    return mav


def _router(tmp_path):
    verifier = sg.FrameVerifier(KEY, sg.TimestampStore(tmp_path / "router-ts"), sg.message_ids(sg.PX4_UNSIGNED))
    router = Router.from_urls({n: "udpin://127.0.0.1:0" for n in ("vehicle", "gcs")}, clock=Clock(), verifier=verifier)
    ports = {e.name: e.local_port for e in router.endpoints}
    return router, ports


def test_unsigned_forged_and_replayed_frames_from_the_gcs_port_never_reach_the_vehicle(tmp_path):
    router, ports = _router(tmp_path)
    vehicle = Peer(1, 1, ports["vehicle"])
    _signed(vehicle.mav, link_id=0)
    gcs = Peer(255, 190, ports["gcs"])
    try:
        for p in (vehicle, gcs):  # HEARTBEAT passes unsigned (PX4's rule): the endpoints learn their peers
            p.send(p.mav.heartbeat_encode(6, 8, 0, 0, 4))
        _pump(router)
        vehicle.drain().clear()
        unsigned = [gcs.send(gcs.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)),
                    gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.9))]
        forger = _signed(_mav(255, 190), key=bytes(32 * [3]), link_id=2)
        forged = _frame(forger, forger.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        gcs.sock.sendto(forged, gcs.router)
        owner = _signed(_mav(255, 190), link_id=2)
        good = _frame(owner, owner.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        gcs.sock.sendto(good, gcs.router)
        gcs.sock.sendto(good, gcs.router)  # the same frame again: a replay
        _pump(router)
        assert vehicle.drain() == [good]  # forwarded byte for byte, signature and all
        snap = router.snapshot()
        assert snap["endpoints"]["gcs"]["unsigned_drops"] == 2 and snap["endpoints"]["gcs"]["badsig_drops"] == 2
        assert snap["signing"]["replayed"] == 1 and snap["signing"]["bad_signature"] == 1
    finally:
        router.close()  # saves the timestamps
        vehicle.close()
        gcs.close()
    # Restarted, the router still knows the stream: the recorded frame is a replay.
    router, ports = _router(tmp_path)
    vehicle, gcs = Peer(1, 1, ports["vehicle"]), Peer(255, 190, ports["gcs"])
    try:
        vehicle.send(vehicle.mav.heartbeat_encode(6, 8, 0, 0, 4))
        gcs.send(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4))
        _pump(router)
        vehicle.drain().clear()
        gcs.sock.sendto(good, gcs.router)
        fresh = _frame(owner, owner.command_long_encode(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))
        gcs.sock.sendto(fresh, gcs.router)
        _pump(router)
        assert vehicle.drain() == [fresh]
        assert router.snapshot()["signing"]["replayed"] == 1
    finally:
        router.close()
        vehicle.close()
        gcs.close()


def test_router_refuses_a_key_file_others_can_read(tmp_path):
    key = tmp_path / "k"
    key.write_text(KEY.hex())
    os.chmod(key, 0o644)
    out = subprocess.run([PYTHON, "-m", "companion", "router", "--vehicle", "udpin://127.0.0.1:0",
                          "--signing-key", str(key)], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.returncode == 2 and str(key) in out.stderr and "0644" in out.stderr and "chmod 600" in out.stderr
    out = subprocess.run([PYTHON, "-m", "companion", "router", "--vehicle", "udpin://127.0.0.1:0",
                          "--allow-unsigned", "HEARTBEAT"], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.returncode == 2 and "need --signing-key" in out.stderr
