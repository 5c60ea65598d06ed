"""MAVLink 2 signing (companion.signing): the key file, persisted timestamps, the signature check.

Real pymavlink codecs on both sides; a "restart" is a new receiver built from the same files."""

from __future__ import annotations

import os
import stat
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as m

from companion.procs import REPO

from companion import signing as sg

KEY = bytes(range(1, 33))


def _mav(sysid=1, compid=191, key=KEY, link_id=1, timestamp=None):
    mav = m.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = sg.now_timestamp() if timestamp is None else timestamp
    return mav


def _pack(mav, msg) -> bytes:
    raw = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return raw


def _receiver(tmp_path=None, allow=("HEARTBEAT", "RADIO_STATUS")):
    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    store = sg.TimestampStore(tmp_path / "ts.json") if tmp_path is not None else None
    s = sg.Signing(KEY, store, link_id=0, allow_unsigned=sg.message_ids(allow))
    s.attach(mav)
    return mav, s


def _accepted(mav, raw) -> list[str]:
    return [x.get_type() for x in (mav.parse_buffer(raw) or []) if x.get_type() != "BAD_DATA"]


def _third_party_frames(mav):
    cov = [float("nan")] * 21
    return [
        _pack(mav, mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.9)),
        _pack(mav, mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)),
        _pack(mav, mav.odometry_encode(1, 1, 8, 5.0, 5.0, -3.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, cov, cov, 0, 0, 100)),
    ]


# --- the key file -------------------------------------------------------------------------


def test_keygen_writes_a_0600_key_and_refuses_to_overwrite_it(tmp_path):
    path = tmp_path / "mavlink.key"
    out = subprocess.run([sys.executable, "-m", "companion", "signing", "keygen", str(path)],
                         capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.returncode == 0, out.stderr
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    key = sg.read_key(path)
    assert len(key) == 32 and path.read_text().strip() == key.hex()
    again = subprocess.run([sys.executable, "-m", "companion", "signing", "keygen", str(path)],
                           capture_output=True, text=True, cwd=REPO, timeout=60)
    assert again.returncode == 2 and "refusing to overwrite" in again.stderr
    assert sg.read_key(path) == key


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660])
def test_a_key_file_readable_by_group_or_others_is_refused(tmp_path, mode):
    path = tmp_path / "k"
    path.write_text(KEY.hex())
    os.chmod(path, mode)
    with pytest.raises(sg.SigningError) as err:
        sg.read_key(path)
    msg = str(err.value)
    assert str(path) in msg and f"{mode:04o}" in msg and "0600" in msg and f"chmod 600 {path}" in msg
    out = subprocess.run([sys.executable, "-m", "companion", "signing", "check", str(path)],
                         capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.returncode == 2 and f"{mode:04o}" in out.stderr


@pytest.mark.parametrize("content, words", [(b"abc", ["3 bytes", "64 hex digits"]),
                                            (b"00" * 32, ["all zeros"]),
                                            (b"zz" * 32, ["64 bytes", "64 hex digits"])])
def test_a_malformed_key_file_is_refused_naming_what_is_wrong(tmp_path, content, words):
    path = tmp_path / "k"
    path.write_bytes(content)
    os.chmod(path, 0o600)
    with pytest.raises(sg.SigningError) as err:
        sg.read_key(path)
    for w in words:
        assert w in str(err.value)


def test_a_raw_32_byte_key_file_is_read(tmp_path):
    path = tmp_path / "k"
    path.write_bytes(KEY)
    os.chmod(path, 0o400)
    assert sg.read_key(path) == KEY


# --- what is accepted ------------------------------------------------------------------------


def test_unsigned_and_forged_setpoints_commands_and_odometry_are_rejected_and_counted():
    rx, s = _receiver()
    unsigned = _third_party_frames(_mav(key=None))
    forged = _third_party_frames(_mav(key=bytes(32 * [7])))
    genuine = _third_party_frames(_mav())
    for raw in unsigned + forged:
        assert _accepted(rx, raw) == []
    assert [_accepted(rx, raw) for raw in genuine] == [["SET_ATTITUDE_TARGET"], ["COMMAND_LONG"], ["ODOMETRY"]]
    c = s.counters
    assert (c.unsigned_rejected, c.bad_signature, c.signed_ok) == (6, 3, 3)  # a forged frame is also "not signed ok"
    # HEARTBEAT (and RADIO_STATUS) pass unsigned, as on PX4
    stranger = _mav(key=None)
    assert _accepted(rx, _pack(stranger, stranger.heartbeat_encode(2, 12, 0, 0, 4))) == ["HEARTBEAT"]
    assert c.unsigned_accepted == 1


def test_the_same_signed_frame_twice_is_a_replay():
    rx, s = _receiver()
    raw = _pack(_mav(), m.MAVLink(None).command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert _accepted(rx, raw) == ["COMMAND_LONG"]
    assert _accepted(rx, raw) == []
    assert s.counters.replayed == 1


def test_a_forged_frame_with_a_future_timestamp_does_not_lock_the_real_sender_out():
    sender = _mav()
    forger = _mav(key=bytes(32 * [9]), timestamp=2**48 - 10)  # same link id, sysid, compid; wrong key
    first = _pack(sender, sender.heartbeat_encode(18, 8, 0, 0, 4))
    forged = _pack(forger, forger.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    later = _pack(sender, sender.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.4))
    # pymavlink's own check stores the forged frame's timestamp before it compares the signature:
    plain = m.MAVLink(None)
    plain.robust_parsing = True
    plain.signing.secret_key, plain.signing.timestamp = KEY, sg.now_timestamp()
    assert [_accepted(plain, r) for r in (first, forged, later)] == [["HEARTBEAT"], [], []]  # locked out
    rx, s = _receiver()
    assert [_accepted(rx, r) for r in (first, forged, later)] == [["HEARTBEAT"], [], ["SET_ATTITUDE_TARGET"]]
    assert s.counters.bad_signature == 1


# --- timestamps across a restart ------------------------------------------------------------


def test_a_signed_frame_recorded_before_a_restart_is_rejected_after_it(tmp_path):
    sender = _mav()
    recorded = _pack(sender, sender.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))  # arm, captured
    rx, s = _receiver(tmp_path)
    assert _accepted(rx, recorded) == ["COMMAND_LONG"]
    s.save()  # what Link.close / the periodic tick do
    assert stat.S_IMODE((tmp_path / "ts.json").stat().st_mode) == 0o600
    # pymavlink alone, restarted, takes the recording as a new stream (it is less than a minute old):
    plain = m.MAVLink(None)
    plain.robust_parsing = True
    plain.signing.secret_key, plain.signing.timestamp = KEY, sg.now_timestamp()
    assert _accepted(plain, recorded) == ["COMMAND_LONG"]
    # restarted from the stored streams, the replay is refused; the sender's next frame is fine
    rx2, s2 = _receiver(tmp_path)
    assert _accepted(rx2, recorded) == []
    assert s2.counters.replayed == 1
    assert _accepted(rx2, _pack(sender, sender.heartbeat_encode(18, 8, 0, 0, 4))) == ["HEARTBEAT"]


def test_our_timestamp_after_a_restart_is_past_everything_sent_before(tmp_path):
    tx, s = _receiver(tmp_path)
    tx.signing.timestamp = sg.now_timestamp() + 10**9  # far ahead of the clock (a burst, or a fast peer)
    last = tx.signing.timestamp
    s.save()
    tx2, s2 = _receiver(tmp_path)
    assert tx2.signing.timestamp > last  # a peer that saw our last frame accepts our next one


def test_a_damaged_timestamp_file_is_an_error_naming_it(tmp_path):
    path = tmp_path / "ts.json"
    path.write_text("{not json")
    os.chmod(path, 0o600)
    with pytest.raises(sg.SigningError) as err:
        _receiver(tmp_path)
    assert str(path) in str(err.value) and "delete the file" in str(err.value)


# --- the daemon's configuration (link.signing) ------------------------------------------------

SITL = REPO / "configs" / "daemon" / "sitl.yaml"


def test_daemon_signing_is_off_by_default_and_its_keys_are_validated(tmp_path):
    from companion.daemon.config import load_daemon_config
    from companion.validate import ConfigError

    assert load_daemon_config(SITL).link.signing_key_file is None
    key = tmp_path / "mavlink.key"
    sg.write_new_key(key)
    cfg = load_daemon_config(SITL, {"link.signing.key_file": str(key)})
    assert cfg.link.signing_key_file == str(key) and cfg.link.signing_timestamp_file == f"{key}.daemon-ts"
    assert cfg.link.signing_allow_unsigned == ("RADIO_STATUS",)
    os.chmod(key, 0o644)
    with pytest.raises(ConfigError) as err:
        load_daemon_config(SITL, {"link.signing.key_file": str(key)})
    msg = str(err.value)
    assert str(SITL) in msg and "link.signing.key_file" in msg and "0644" in msg and "chmod 600" in msg
    os.chmod(key, 0o600)
    bad_ts = tmp_path / "ts.json"
    bad_ts.write_text("[1, 2")
    os.chmod(bad_ts, 0o600)
    for overrides, words in (({"link.signing.allow_unsigned": ["HEARTBEET"]}, ["link.signing.allow_unsigned", "HEARTBEET"]),
                             ({"link.signing.allow_unsigned": "HEARTBEAT"}, ["link.signing.allow_unsigned", "a list"]),
                             ({"link.signing.link_id": 300}, ["link.signing.link_id", "300"]),
                             ({"link.signing.timestamp_file": "x"}, ["link.signing.timestamp_file", "key_file"]),
                             ({"link.signing.key_file": str(tmp_path / "nope")}, ["no such file", "keygen"]),
                             ({"link.signing.kee_file": "x"}, ["link.signing.kee_file"]),
                             ({"link.signing.key_file": str(key), "link.signing.timestamp_file": str(bad_ts)},
                              ["link.signing.timestamp_file", str(bad_ts), "delete the file"])):
        with pytest.raises(ConfigError) as err:
            load_daemon_config(SITL, overrides)
        for w in words:
            assert w in str(err.value), (overrides, str(err.value))


def test_the_periodic_saves_write_the_timestamps_off_the_loop(tmp_path):
    """The daemon's link (asyncio: the write on an executor thread) and the router's verifier (a
    thread), each with a clock that makes a save due at once."""
    import asyncio

    from companion.daemon.link import Link
    from companion.procs import free_udp_port

    later = iter(range(0, 10**6, 100)).__next__  # every reading 100 s after the last
    s = sg.Signing(KEY, sg.TimestampStore(tmp_path / "daemon-ts"), clock_s=later)

    async def run() -> bool:
        link = Link(f"udpin:127.0.0.1:{free_udp_port()}", signing=s)
        await link.start()
        try:
            for _ in range(3000):  # the first periodic turn writes; bounded only against a hang
                if (tmp_path / "daemon-ts").exists():
                    return True
                await asyncio.sleep(0.01)
            return False
        finally:
            await link.close()

    assert asyncio.run(run()), "no periodic save while the link ran"
    assert sg.TimestampStore(tmp_path / "daemon-ts").load()[0] >= s.state.timestamp - 1
    v = sg.FrameVerifier(KEY, sg.TimestampStore(tmp_path / "router-ts"), clock_s=later)
    sender = _mav()
    assert v.check(_pack(sender, sender.heartbeat_encode(18, 8, 0, 0, 4)), 0, 1, 191) == "ok"
    v._saver.join()
    ts, streams = sg.TimestampStore(tmp_path / "router-ts").load()
    assert (1, 1, 191) in streams and v.snapshot()["save_errors"] == 0
