"""The live view (companion/daemon/live_view.py): off by default with no port and no SDK loaded,
its config errors, the recorder's own bytes on a real Foxglove WebSocket client, and a client that
never reads costing neither the writer thread nor unbounded memory. The loop's rate and jitter with
a viewer: test_live_view_e2e.py."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
import pathlib
import subprocess
import sys
import threading

import numpy as np
import pytest
import websockets  # noqa: F401 - the suite's client: a missing dependency fails here, loudly

from companion.benchmarks import _live_client as client
from companion.config import ConfigError
from companion.daemon import live_view
from companion.daemon.config import LiveViewConfig, load_daemon_config
from companion.daemon.live_view import LiveView
from companion.daemon.modes import Failsafe, Mode
from companion.daemon.recorder import Recorder, read_mcap
from companion.daemon.recorder_topics import CHANNELS, encode_message
from companion.daemon.records import LoopControl, LoopRecord
from companion import procs
from companion.procs import free_udp_ports

ROOT = pathlib.Path(__file__).resolve().parents[2]
SITL = ROOT / "configs/daemon/sitl.yaml"
LAYOUT = ROOT / "configs/foxglove/live_layout.json"


def _listening_tcp_ports() -> set[int]:
    """TCP ports this process listens on (its socket inodes in /proc/net/tcp{,6} in state LISTEN)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            link = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    ports = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for row in f.readlines()[1:]:
                cols = row.split()
                if cols[3] == "0A" and cols[9] in inodes:
                    ports.add(int(cols[1].rsplit(":", 1)[1], 16))
    return ports


def _daemon_overrides(tmp: pathlib.Path, **extra) -> dict:
    link_port, vo_port = free_udp_ports(2)
    return {"link.url": f"udpin:127.0.0.1:{link_port}", "vo.udp.port": vo_port, "recorder.dir": str(tmp / "rec"),
            "socket.unix": str(tmp / "control.sock"), "checkpoint.path": None, **extra}


def _start_and_stop(cfg) -> tuple[set[int], LiveView | None, list[str]]:
    """Start a real daemon (no vehicle: link, VO socket, control socket, recorder), read what it
    listens on, stop it; returns (the TCP ports it opened, its live view, its /events kinds)."""
    from companion.daemon.app import Daemon

    d = Daemon(cfg)

    async def go():
        before = _listening_tcp_ports()  # other tests' listeners in this process are not the daemon's
        await d.start()
        ports = _listening_tcp_ports() - before
        view = d.live_view
        await d.shutdown()
        return ports, view

    ports, view = asyncio.run(go())
    events = [m["kind"] for _, m in read_mcap(d.recorder.current_path).messages["/events"]]
    return ports, view, events


# --------------------------------------------------------------------- off by default, on when asked
def test_off_by_default_no_port_opened(tmp_path):
    cfg = load_daemon_config(SITL, _daemon_overrides(tmp_path))
    assert cfg.live_view == LiveViewConfig() and not cfg.live_view.enabled
    assert cfg.live_view.host == "127.0.0.1"
    ports, view, events = _start_and_stop(cfg)
    assert view is None
    assert ports == set(), f"the daemon listens on TCP {ports} with the live view off (sitl.yaml has no tcp_port)"
    assert "live_view" not in events


def test_on_listens_on_loopback_and_says_where(tmp_path):
    cfg = load_daemon_config(SITL, _daemon_overrides(tmp_path, **{"live_view.enabled": True, "live_view.port": 0}))
    ports, view, events = _start_and_stop(cfg)
    assert view is not None and ports == {view.port}
    assert view.url == f"ws://127.0.0.1:{view.port}" and not view.exposed
    assert "live_view" in events and "live_view_exposed" not in events
    # the SDK's server stops its listener on its own thread: closed soon after the daemon's shutdown
    procs.wait_until(lambda: view.port not in _listening_tcp_ports(), 30.0, "the live view's port closed",
                     interval_s=0.05)


def test_flight_path_loads_no_sdk_when_off():
    code = ("import sys, json; from companion.daemon.app import Daemon; from companion.daemon.config import "
            f"load_daemon_config; Daemon(load_daemon_config({str(SITL)!r}, {{'checkpoint.path': None}})); "
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    loaded = set(json.loads(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                                           cwd=ROOT).stdout))
    assert "companion" in loaded and "foxglove" not in loaded and "websockets" not in loaded


def test_non_loopback_host_is_a_warning():
    view = LiveView(host="0.0.0.0", port=8765)  # not started: nothing is bound here
    assert view.exposed
    kinds = dict(live_view.notices(view))
    assert "not loopback" in kinds["live_view_exposed"] and "8765" in kinds["live_view_exposed"]
    for host in ("127.0.0.1", "127.0.0.2", "::1", "localhost"):
        assert not LiveView(host=host).exposed, host


# --------------------------------------------------------------------- config errors
@pytest.mark.parametrize("key, value, match", [
    ("live_view.enabled", "yes", r"live_view\.enabled = 'yes': allowed true or false"),
    ("live_view.host", "example.com", r"live_view\.host = 'example\.com': allowed an IP address"),
    ("live_view.host", "", r"live_view\.host = '': allowed a non-empty string"),
    ("live_view.port", 70000, r"live_view\.port = 70000: allowed an integer in \[0, 65535\]"),
    ("live_view.backlog", 4, r"live_view\.backlog = 4: allowed an integer in \[16, 65536\]"),
    ("live_view.prot", 8765, r"unknown key 'live_view\.prot'"),
])
def test_config_errors_name_file_key_value_and_range(key, value, match):
    with pytest.raises(ConfigError, match=match) as e:
        load_daemon_config(SITL, {key: value, "checkpoint.path": None})
    assert str(SITL) in str(e.value)


def test_explicit_host_is_accepted():
    cfg = load_daemon_config(SITL, {"live_view.host": "0.0.0.0", "live_view.port": 9000})
    assert (cfg.live_view.host, cfg.live_view.port, cfg.live_view.enabled) == ("0.0.0.0", 9000, False)


def test_enabled_without_the_sdk_refuses_to_start(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "foxglove", None)  # `import foxglove` raises ImportError, as when absent
    with pytest.raises(ConfigError) as e:
        load_daemon_config(SITL, {"live_view.enabled": True})
    text = str(e.value)
    assert "live_view.enabled = True" in text and "foxglove-sdk" in text and "pip install" in text
    assert "neural-fxsmc-companion[live]" in text and str(SITL) in text
    from companion.commands import run

    args = type("Args", (), {"config": str(SITL), "set": ["live_view.enabled=true"], "check": False, "mlockall": False})
    assert run.main(args) == 2
    assert "live_view.enabled" in capsys.readouterr().err
    assert load_daemon_config(SITL).live_view.enabled is False  # off: the SDK is not needed


# --------------------------------------------------------------------- what a client receives
def _loop_record(i: int) -> LoopRecord:
    v = np.array([0.1, -0.2, 1.0]) + 1e-3 * i
    c = LoopControl(adapt=True, ref_p_enu_m=v, ref_v_enu_m_s=v, ref_a_enu_m_s2=v, ref_yaw_enu_rad=0.3, e_p_enu_m=v,
                    S=v, chi=v, max_phi=0.5, w_hat_norm=v, eps_hat=v, m_hat=0.05, u_p=v, thrust_norm=0.45,
                    q_d_ned_frd=np.array([1.0, 0, 0, 0]), rpy_d_rad=v, saturated=False, tilt_clamped=False)
    return LoopRecord(seq=i, t_mono_ns=i, deadline_ns=i, period_s=0.01, mode=Mode.ENGAGED, vehicle_mode="OFFBOARD",
                      failsafe=Failsafe.NONE, vo_age_s=0.01, p_enu_m=v, v_enu_m_s=np.zeros(3), yaw_enu_rad=0.1,
                      yaw_vo_from_mission_rad=0.0, sent=True, compute_us=80.0, control=c)


def _telemetry(i: int) -> dict:
    """A large /telemetry item (free-form JSON): 2.4 kB, whatever the /loop encoding becomes."""
    return {"seq": i, "pad": [float(k) for k in range(400)]}


def test_a_client_receives_the_bytes_the_file_has(tmp_path):
    view = LiveView(port=0).start()
    rec = Recorder(tmp_path)
    threads = set()

    def sink(topic, t_ns, data):  # the live view's own sink, noting which thread publishes
        threads.add(threading.current_thread().name)
        view.sink(topic, t_ns, data)

    rec.add_sink(sink)
    rec.start()
    got: dict[str, list[bytes]] = {}
    subscribed = threading.Event()

    async def watch():
        await client.watch(view.url, ["/loop", "/events"], lambda: len(got.get("/events", ())) >= 1,
                           subscribed.set, payloads=got)

    t = threading.Thread(target=lambda: asyncio.run(watch()))
    t.start()
    try:
        assert subscribed.wait(30) and view.wait_subscribed("/events", 1, 30) and view.wait_subscribed("/loop", 1, 30)
        for i in range(200):  # a camera sample before each record: it rides inside it (wire version 3)
            rec.offer("/vo", {"seq": i, "capture_time_us": 0, "accepted": True, "reason": "ok", "source": "udp"},
                      log_time_ns=999 + i)
            rec.offer("/loop", _loop_record(i), log_time_ns=1_000 + i)
        rec.event("done")  # after every /loop record on the one writer thread
        t.join(60)
        assert not t.is_alive()
    finally:
        rec.close()
        view.close()
    on_file = [bytes(m.data) for m in _raw_messages(rec.current_path, "/loop")]
    assert len(on_file) == 200 and got["/loop"] == on_file, "the live view sends the file's bytes, all of them"
    c = read_mcap(rec.current_path)
    assert [m["seq"] for _, m in c.messages["/loop"]] == list(range(200))
    assert [(t, m["seq"]) for t, m in c.messages["/vo"]] == [(999 + i, i) for i in range(200)]
    assert threads == {"mcap-recorder"}, "published from the recorder's writer thread only, never the producer's"


def _raw_messages(path: str, topic: str):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [m for _, ch, m in make_reader(f).iter_messages() if ch.topic == topic]


def test_channels_are_the_recorders_schemas():
    async def advertised(url):
        ws, _ = await client.connect(url, [])
        msgs = [json.loads(await ws.recv()) for _ in range(2)]
        await ws.close()
        return next(m for m in msgs if m["op"] == "advertise")["channels"]

    view = LiveView(port=0).start()
    try:
        chans = {c["topic"]: c for c in asyncio.run(advertised(view.url))}
    finally:
        view.close()
    assert set(chans) == set(CHANNELS)
    for topic, c in chans.items():
        name, schema_encoding, schema_data, message_encoding = CHANNELS[topic]
        assert (c["schemaName"], c["schemaEncoding"], c["encoding"]) == (name, schema_encoding, message_encoding)
        assert c["schema"] == schema_data.decode()


def _rss_bytes() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmRSS:"))


def test_a_client_that_never_reads_blocks_nothing_and_memory_stays_bounded(tmp_path):
    """A client subscribes and then never reads (its socket fills, TCP pushes back): the writer
    thread keeps writing every record, the server's memory for it stays within its backlog, and a
    second client that reads still gets the newest messages."""
    backlog, n, batch = 64, 30000, 1000
    view = LiveView(port=0, backlog=backlog).start()
    rec = Recorder(tmp_path, queue_size=2 * batch, rotate_bytes=1 << 30, max_total_bytes=1 << 31)
    rec.add_sink(view.sink)
    rec.start()
    stalled_ready, reader_ready, last = threading.Event(), threading.Event(), []
    stop = threading.Event()

    async def stalled():
        ws, _ = await client.connect(view.url, ["/telemetry"], max_queue=1)  # then never recv(): it stops reading
        stalled_ready.set()
        await asyncio.get_running_loop().run_in_executor(None, stop.wait)
        ws.transport.abort()

    async def reader():
        await client.watch(view.url, ["/telemetry"], lambda: bool(last) and last[-1] >= n - 1, reader_ready.set,
                           into={"/telemetry": last})

    threads = [threading.Thread(target=lambda f=f: asyncio.run(f())) for f in (stalled, reader)]
    for t in threads:
        t.start()
    try:
        assert stalled_ready.wait(30) and reader_ready.wait(30) and view.wait_subscribed("/telemetry", 2, 30)
        rss = []
        for k in range(0, n, batch):
            for i in range(k, k + batch):
                rec.offer("/telemetry", _telemetry(i), log_time_ns=i)
            assert rec.wait_for(lambda r: r.stats.written >= k + batch, 120), "the writer thread is blocked"
            rss.append(_rss_bytes())
        threads[1].join(120)
        assert not threads[1].is_alive() and last[-1] == n - 1, "the reading client got the newest message"
    finally:
        stop.set()
        for t in threads:
            t.join(30)
        rec.close()
        view.close()
    size = len(encode_message("/telemetry", _telemetry(n)).data)
    assert rec.drops == 0 and rec.sink_errors == 0 and view.published == n
    growth = rss[-1] - rss[len(rss) // 5]  # after the first fifth: the buffers have filled
    assert growth < 16 * 2**20, (f"RSS grew {growth / 2**20:.1f} MiB over {0.8 * n * size / 2**20:.0f} MiB sent to a "
                                 f"client that never reads (backlog {backlog} x {size} B)")


def test_layout_plots_fields_the_loop_has():
    layout = json.loads(LAYOUT.read_text())
    props = {f.name for cls in (LoopRecord, LoopControl) for f in dataclasses.fields(cls)}
    paths = [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])]
    assert paths, "the layout has plots"
    for path in paths:
        topic, _, field = path.partition(".")
        assert topic == "/loop", path
        name = field.split("[")[0]
        assert name in props, f"{LAYOUT.name}: {path}: /loop has no field {name!r}"
    for needed in ("p_enu_m", "ref_p_enu_m", "S", "eps_hat", "thrust_norm"):
        assert any(f".{needed}" in p for p in paths), needed
    ids = set(layout["configById"])
    assert ids == set(_mosaic_leaves(layout["layout"])), "every panel is placed, and only those"


def _mosaic_leaves(node):
    if isinstance(node, str):
        return [node]
    return _mosaic_leaves(node["first"]) + _mosaic_leaves(node["second"])


def test_sitl_yaml_shows_the_declared_defaults():
    from companion.validate import load_yaml, settings_of

    shown = load_yaml(SITL)["live_view"]
    declared = {f.name: f.default for f in settings_of(LiveViewConfig)}
    assert shown == declared
    for f in dataclasses.fields(LiveViewConfig):
        assert f.metadata["spec"].check(f.name, f.default) == f.default


def test_a_port_in_use_is_an_error_naming_the_address():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(RuntimeError, match=rf"live_view: cannot listen on 127\.0\.0\.1:{port}: .*in use"):
            LiveView(port=port).start()
