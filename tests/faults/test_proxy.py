"""The fault proxy (companion/benchmarks/faults/proxy.py) as a real process between two loopback
sockets: each fault does what its name says, so that the fault suite injects what it reports."""

from __future__ import annotations

import socket
import sys

import numpy as np
import pytest

from companion import vo
from companion.local_stack import mock_request
from companion.procs import free_udp_ports, start, wait_until


def _sock(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    s.bind(("127.0.0.1", port))
    s.settimeout(5.0)  # a hang guard: every datagram the tests expect arrives within milliseconds
    return s


@pytest.fixture
def proxy(tmp_path):
    link_in, link_daemon, vo_in, vo_daemon, ctl = free_udp_ports(5)
    daemon, camera_daemon = _sock(link_daemon), _sock(vo_daemon)
    p = start("proxy", [sys.executable, "-m", "companion.benchmarks.faults.proxy", "--control-port", str(ctl),
                        "--link", f"{link_in}:{link_daemon}", "--vo", f"{vo_in}:{vo_daemon}", "--seed", "3"],
              tmp_path / "proxy.log")

    def ask(req):
        r = mock_request(ctl, req, timeout_s=1.0)
        assert r["ok"], r
        return r

    def answers():
        try:
            return ask({"cmd": "stats"})
        except OSError:
            return None

    wait_until(answers, 30, "the proxy", watch=p)
    mock = _sock()
    yield {"ask": ask, "mock": mock, "daemon": daemon, "camera_daemon": camera_daemon, "link": ("127.0.0.1", link_in),
           "vo": ("127.0.0.1", vo_in)}
    p.stop()
    for s in (mock, daemon, camera_daemon):
        s.close()


def _drain(s: socket.socket, timeout_s: float = 0.3) -> list[bytes]:
    out = []
    s.settimeout(timeout_s)
    try:
        while True:
            out.append(s.recvfrom(1 << 16)[0])
    except socket.timeout:
        pass
    s.settimeout(5.0)
    return out


def test_link_forwards_both_ways_duplicates_reorders_silences_and_loses(proxy):
    mock, daemon, ask = proxy["mock"], proxy["daemon"], proxy["ask"]
    mock.sendto(b"hello", proxy["link"])
    data, addr = daemon.recvfrom(100)
    assert data == b"hello"
    daemon.sendto(b"answer", addr)  # the daemon answers whoever wrote: back to the mock
    assert mock.recvfrom(100)[0] == b"answer"

    ask({"cmd": "fault", "route": "link", "kind": "dup", "duration_s": None})
    mock.sendto(b"once", proxy["link"])
    assert [daemon.recvfrom(100)[0] for _ in range(2)] == [b"once", b"once"]
    ask({"cmd": "clear"})

    ask({"cmd": "fault", "route": "link", "kind": "reorder", "duration_s": None})
    mock.sendto(b"first", proxy["link"])
    mock.sendto(b"second", proxy["link"])
    assert [daemon.recvfrom(100)[0] for _ in range(2)] == [b"second", b"first"]
    ask({"cmd": "clear"})

    ask({"cmd": "fault", "route": "link", "kind": "silence", "duration_s": None})
    mock.sendto(b"lost", proxy["link"])
    daemon.sendto(b"lost too", addr)
    assert _drain(daemon) == [] and _drain(mock) == []
    ask({"cmd": "clear"})

    ask({"cmd": "fault", "route": "link", "kind": "loss", "p": 0.3, "duration_s": None})
    n = 2000
    before = ask({"cmd": "stats"})["routes"]["link"]["dropped"]
    for i in range(n):
        mock.sendto(i.to_bytes(4, "little"), proxy["link"])
    got = _drain(daemon, 1.0)
    stats = ask({"cmd": "stats"})["routes"]["link"]
    # binomial(2000, 0.7): 1400 +- 20.5 (1 sigma); the proxy's own count is exact
    assert 1300 < len(got) < 1500 and stats["dropped"] - before == n - len(got), (len(got), stats)
    ask({"cmd": "clear"})

    t_on = ask({"cmd": "fault", "route": "link", "kind": "silence", "duration_s": 0.2})["t_on_ns"]
    r = wait_until(lambda: (lambda a: a if not a["active"] else None)(ask({"cmd": "active"})), 30, "the fault's end")
    assert r["now_ns"] - t_on >= 0.2e9  # a timed fault ends by itself, not before its duration


def _sample(seq: int, t_us: int) -> vo.VoSample:
    return vo.VoSample(seq=seq, capture_time_us=t_us, p_vio_m=np.array([1.0, 2.0, 3.0]),
                       q_vio_cam=np.array([1.0, 0.0, 0.0, 0.0]), v_vio_m_s=np.zeros(3), omega_cam_rad_s=np.zeros(3),
                       reset_counter=4)


def test_vo_rewrites_nan_offset_reset_stamps_and_spoofs(proxy):
    mock, cam, ask = proxy["mock"], proxy["camera_daemon"], proxy["ask"]

    def through(seq: int, t_us: int) -> tuple[vo.VoSample, tuple]:
        mock.sendto(vo.encode(_sample(seq, t_us)), proxy["vo"])
        data, addr = cam.recvfrom(1 << 16)
        return vo.decode(data), addr  # the CRC is right: the proxy re-encodes what it changes

    s, real_addr = through(1, 1_000_000)
    assert s.capture_time_us == 1_000_000 and s.p_vio_m.tolist() == [1.0, 2.0, 3.0]

    ask({"cmd": "fault", "route": "vo", "kind": "nan", "duration_s": None})
    s, _ = through(2, 1_010_000)
    assert not s.is_finite() and np.isnan(s.p_vio_m).all() and np.isnan(s.q_vio_cam).all()
    ask({"cmd": "clear"})

    ask({"cmd": "fault", "route": "vo", "kind": "offset", "duration_s": 0.01, "offset_m": [0.5, 0, 0], "reset": True,
         "persist": True})
    wait_until(lambda: not ask({"cmd": "active"})["active"], 30, "the offset's onset to pass")
    s, _ = through(3, 1_020_000)
    assert s.p_vio_m.tolist() == [1.5, 2.0, 3.0] and s.reset_counter == 5, "a persistent offset stays after its onset"

    ask({"cmd": "fault", "route": "vo", "kind": "stamp_future", "ahead_s": 0.19, "duration_s": None})
    assert through(4, 1_030_000)[0].capture_time_us == 1_220_000
    ask({"cmd": "clear"})
    ask({"cmd": "fault", "route": "vo", "kind": "stamp_repeat", "duration_s": None})
    assert [through(k, 1_040_000 + 10_000 * k)[0].capture_time_us for k in (5, 6)] == [1_090_000, 1_090_000]
    ask({"cmd": "clear"})

    ask({"cmd": "fault", "route": "vo", "kind": "spoof", "duration_s": None, "rate_hz": 100, "ahead_s": 0.19,
         "step_m": [0.02, 0, 0]})
    fakes = []
    while len(fakes) < 5:
        data, addr = cam.recvfrom(1 << 16)
        fakes.append((vo.decode(data), addr))
    ask({"cmd": "clear"})
    assert all(a != real_addr for _, a in fakes), "the spoofer is a second sender (another source port)"
    xs = [f.p_vio_m[0] for f, _ in fakes]
    assert np.allclose(np.diff(xs), 0.02) and all(f.capture_time_us > 1_090_000 + 190_000 for f, _ in fakes)
    assert ask({"cmd": "stats"})["routes"]["vo"]["spoofed"] >= 5
