"""The control socket against untrusted local clients (issue 12).

A real daemon process (`companion run`, no vehicle needed: nothing here flies) on a Unix socket
with ``socket.group`` set; clients are this test process and, for peer credentials, child
processes that drop to another uid/gid before they connect. What is shown:

- SO_PEERCRED: a peer that is neither the daemon's user nor in ``socket.group`` is refused with
  an error line and a ``control_peer_refused`` event, even when the socket file's mode would let
  it in; the group, as primary or supplementary group, is let in; the socket file is 0660 in it;
- the first bad line (not JSON, not an object, longer than the line limit, nested too deep) gets
  one error line and the connection is closed: a cross-protocol HTTP POST whose body is a valid
  request does nothing;
- none of that puts a traceback in the daemon's journal (its stderr);

and, in this process (`Daemon` with its `ControlSocket` on a real Unix socket):

- pipelined requests are handled one per event-loop turn (the control loop runs between them);
- ``override_preflight`` only where ``preflight.client_override`` allows it;
- a TCP listener only with ``socket.tcp_allow: true`` (it has no peer credentials).
"""

from __future__ import annotations

import asyncio
import json
import os
import pathlib
import shutil
import socket
import stat
import subprocess
import sys
import tempfile

import pytest

from companion import procs
from companion.daemon.app import Daemon
from companion.daemon.config import load_daemon_config
from companion.daemon.control_socket import LINE_LIMIT_BYTES
from companion.daemon.link import Link
from companion.local_stack import daemon_argv
from companion.validate import ConfigError
from tests.daemon.harness import ROOT, free_udp_port
from tests.daemon.test_loop_config import SITL

GROUP = 4242  # a gid nobody on the machine uses: the "companion operators" group of the test
NOBODY = 65534

needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="switching a child process to another uid needs root")


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    """A daemon process whose control socket is in a directory every user may enter."""
    tmp = tmp_path_factory.mktemp("ctl")
    sock_dir = pathlib.Path(tempfile.mkdtemp(prefix="ctl-", dir="/tmp"))
    sock_dir.chmod(0o755)
    sock = sock_dir / "control.sock"
    overrides = {"link.url": f"udpin:127.0.0.1:{free_udp_port()}", "vo.udp.port": free_udp_port(),
                 "socket.unix": str(sock), "socket.group": str(GROUP), "recorder.dir": str(tmp / "rec"),
                 "checkpoint.path": None, "systemd.watchdog": False}
    proc = procs.start("daemon", daemon_argv(ROOT / "configs/daemon/sitl.yaml", overrides), tmp / "daemon.log")
    try:
        procs.wait_until(lambda: _answers(sock), 60, "the daemon's control socket", watch=proc, interval_s=0.1,
                         diag=lambda: proc.text()[-3000:])
        yield sock, proc
    finally:
        proc.stop()
        shutil.rmtree(sock_dir, ignore_errors=True)


def _answers(sock: pathlib.Path) -> bool:
    try:
        return bool(_exchange(sock, b'{"cmd": "status"}\n'))
    except OSError:
        return False


def _exchange(sock: pathlib.Path, data: bytes) -> list[dict]:
    """Send ``data`` on a new connection, then read reply lines until the daemon closes it
    (or, a well-formed request being answered, one line)."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        s.connect(str(sock))
        try:
            s.sendall(data)
            s.shutdown(socket.SHUT_WR)  # no more requests: the daemon closes after its replies
        except (BrokenPipeError, ConnectionResetError):
            pass  # the daemon closed the connection before reading it all: its reply is still there
        buf = b""
        try:
            while chunk := s.recv(65536):
                buf += chunk
        except ConnectionResetError:  # closed with input unread: the lines it wrote before come first
            pass
        return [json.loads(line) for line in buf.splitlines()]
    finally:
        s.close()


def _status(sock) -> dict:
    (reply,) = _exchange(sock, b'{"cmd": "status"}\n')
    assert reply["ok"], reply
    return reply["status"]


CLIENT = """
import json, os, socket, sys
gid, groups, uid, path = int(sys.argv[1]), [int(g) for g in sys.argv[2].split(",") if g], int(sys.argv[3]), sys.argv[4]
os.setgroups(groups); os.setgid(gid); os.setuid(uid)
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.connect(path)
try:
    s.sendall(b'{"cmd": "status", "id": 7}\\n')
    s.shutdown(socket.SHUT_WR)
except OSError:  # refused and closed before the request was read: the error line is still there
    pass
buf = b""
try:
    while chunk := s.recv(65536):
        buf += chunk
except ConnectionResetError:  # closed with our request unread: what it wrote before came first
    pass
print(buf.decode().strip())
"""


def _as(sock, uid: int, gid: int, groups: tuple[int, ...] = ()) -> dict:
    out = subprocess.run([sys.executable, "-c", CLIENT, str(gid), ",".join(map(str, groups)), str(uid), str(sock)],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@needs_root
def test_socket_file_is_group_only_and_a_stranger_is_refused_by_peer_credentials(daemon):
    sock, proc = daemon
    st = os.stat(sock)
    assert stat.S_IMODE(st.st_mode) == 0o660 and st.st_gid == GROUP
    os.chmod(sock, 0o666)  # a file mode gone wrong (or a shared mount): peer credentials still decide
    try:
        reply = _as(sock, NOBODY, NOBODY)
    finally:
        os.chmod(sock, 0o660)
    assert reply["ok"] is False and f"uid {NOBODY}" in reply["error"] and "socket.group" in reply["error"], reply
    assert "status" not in reply
    procs.wait_until(lambda: "control_peer_refused" in proc.text(), 30, "the refusal's event", watch=proc)


@needs_root
@pytest.mark.parametrize("gid, groups", [(GROUP, ()), (NOBODY, (GROUP,))], ids=["primary", "supplementary"])
def test_a_member_of_socket_group_is_let_in(daemon, gid, groups):
    sock, _ = daemon
    reply = _as(sock, NOBODY, gid, groups)
    assert reply["ok"] is True and reply["id"] == 7 and reply["status"]["mode"] == "idle", reply


def test_cross_protocol_http_post_does_nothing(daemon):
    sock, _ = daemon
    body = b'{"cmd": "shadow", "on": true}\n'
    post = (b"POST /api HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\n"
            b"Content-Length: %d\r\n\r\n" % len(body)) + body
    replies = _exchange(sock, post)
    assert len(replies) == 1 and replies[0]["ok"] is False and "not JSON" in replies[0]["error"], replies
    assert _status(sock)["mode"] == "idle"  # the body's shadow request was never read


@pytest.mark.parametrize("first, fragment", [
    (b"[1, 2]\n", "a JSON object"),
    (b"[" * 60000 + b"\n", "nested"),
    (b'{"cmd": "status", "pad": "' + b"x" * (2 * 2**20) + b'"}\n', f"longer than {LINE_LIMIT_BYTES}"),
], ids=["not-an-object", "deep-nesting", "2-MiB-line"])
def test_first_bad_line_gets_an_error_and_closes_the_connection(daemon, first, fragment):
    sock, _ = daemon
    replies = _exchange(sock, first + b'{"cmd": "shadow", "on": true}\n')
    assert len(replies) == 1 and replies[0]["ok"] is False and fragment in replies[0]["error"], replies
    assert _status(sock)["mode"] == "idle"


def test_no_traceback_in_the_journal(daemon):
    """Last in this module: every bad input above was answered without a traceback."""
    sock, proc = daemon
    _exchange(sock, b"[" * 60000 + b"\n")
    _exchange(sock, b"x" * (LINE_LIMIT_BYTES + 10) + b"\n")
    assert _status(sock)["mode"] == "idle"  # the daemon is still there
    text = proc.text()
    assert "control_bad_request" in text
    assert "Traceback" not in text and "exception" not in text.lower(), text[-3000:]


# --------------------------------------------------------------------- in this process
def _cfg(tmp_path, **over):
    base = {"link.url": f"udpin:127.0.0.1:{free_udp_port()}", "vo.udp.port": free_udp_port(),
            "socket.unix": str(tmp_path / "c.sock"), "recorder.dir": str(tmp_path / "rec"), "checkpoint.path": None}
    return load_daemon_config(SITL, {**base, **over})


def test_pipelined_requests_are_handled_one_per_loop_turn(tmp_path):
    """A batch of requests in one write: between two replies the event loop has turned (here a
    task counting turns in ``loops`` stands for the control loop), so no batch starves it."""
    async def run() -> list[int]:
        d = Daemon(_cfg(tmp_path))
        d.link = Link(f"udpin:127.0.0.1:{free_udp_port()}")

        async def turns() -> None:
            while True:
                d.scheduler.stats.loops += 1
                await asyncio.sleep(0)

        await d.socket.open(d.cfg.socket_unix, None)
        counter = asyncio.create_task(turns())
        try:
            reader, writer = await asyncio.open_unix_connection(d.cfg.socket_unix)
            writer.write(b'{"cmd": "status"}\n' * 300)
            await writer.drain()
            loops = [json.loads(await reader.readline())["status"]["loops"] for _ in range(300)]
            writer.close()
            return loops
        finally:
            counter.cancel()
            d.socket.close(d.cfg.socket_unix)
            d.link.conn.close()

    loops = asyncio.run(run())
    assert all(b > a for a, b in zip(loops, loops[1:])), loops


@pytest.mark.parametrize("allowed", [False, True])
def test_override_preflight_only_when_the_config_allows_it(tmp_path, allowed):
    async def run() -> dict:
        d = Daemon(_cfg(tmp_path, **{"preflight.client_override": allowed}))
        d.link = Link(f"udpin:127.0.0.1:{free_udp_port()}")
        try:
            return await d.handle_request({"cmd": "engage", "override_preflight": True})
        finally:
            d.link.conn.close()

    reply = asyncio.run(run())
    assert reply["ok"] is False
    if allowed:  # let through to the next check: there is no vehicle here
        assert "HEARTBEAT" in reply["error"], reply
    else:
        assert "preflight.client_override" in reply["error"], reply


def test_tcp_listener_needs_an_explicit_opt_in(tmp_path):
    with pytest.raises(ConfigError) as e:
        _cfg(tmp_path, **{"socket.tcp_port": 0})
    assert "socket.tcp_allow" in str(e.value) and "peer credentials" in str(e.value)
    assert _cfg(tmp_path, **{"socket.tcp_port": 0, "socket.tcp_allow": True}).socket_tcp_port == 0


def test_socket_group_must_exist(tmp_path):
    with pytest.raises(ConfigError) as e:
        _cfg(tmp_path, **{"socket.group": "no-such-group-here"})
    assert "socket.group" in str(e.value) and "no-such-group-here" in str(e.value)
