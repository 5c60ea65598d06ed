"""The adaptation checkpoint: a bad file never stops the daemon from starting nor steers it; the
write is atomic (temporary file fsync'd, renamed, directory fsync'd).

Each bad file goes through the real `Daemon.start` (link and VO socket on free loopback ports),
as under systemd: before issue 12 ``[]``, ``null``, ``{"w_hat": {}}`` and deep nesting raised out
of it (a restart loop), and a finite eps_hat[z] of -40 was restored (the thrust cap at zero error).
"""

from __future__ import annotations

import asyncio
import json
import os

import numpy as np
import pytest

from companion.control.neural_fxsmc import NeuralFxSMCState
from companion.daemon import checkpoint as ckpt
from companion.daemon.app import Daemon
from companion.daemon.config import load_daemon_config
from companion.procs import free_udp_port
from tests.daemon.test_loop_config import SITL


def _config(tmp_path):
    path = tmp_path / "adaptation.json"
    return load_daemon_config(SITL, {"checkpoint.path": str(path), "recorder.dir": str(tmp_path / "rec"),
                                     "link.url": f"udpin:127.0.0.1:{free_udp_port()}",
                                     "vo.udp.port": free_udp_port(), "socket.unix": str(tmp_path / "s.sock")}), path


def _started(cfg) -> Daemon:
    async def go():
        d = Daemon(cfg)
        try:
            await d.start(serve=False)
        finally:
            await d.close_io()
        return d
    return asyncio.run(go())


def _good_state(cfg, eps=(0.01, -0.02, -0.45), w_scale=1e-3) -> dict:
    s = Daemon(cfg).cascade.snapshot()
    w = np.full(s.w_hat.shape, w_scale)
    return NeuralFxSMCState(w, np.array(eps), s.centres).to_dict()


def _bad_files(cfg) -> dict[str, str]:
    good = _good_state(cfg)
    hostile = dict(good, eps_hat=[0.0, 0.0, -40.0])
    return {
        "empty list": "[]",
        "null": "null",
        "w_hat an object": '{"w_hat": {}}',
        "deep nesting": "[" * 200_000 + "]" * 200_000,
        "deep nesting in a value": json.dumps(dict(good, eps_hat=0))[:-1].replace('"eps_hat": 0', '"eps_hat": '
                                                                                  + "[" * 100_000 + "]" * 100_000) + "}",
        "hostile eps_hat[z] -40": json.dumps(hostile),
        "eps_hat[z] positive": json.dumps(dict(good, eps_hat=[0.0, 0.0, 0.4])),
        "eps_hat[x] beyond the tilt": json.dumps(dict(good, eps_hat=[3.0, 0.0, -0.45])),
        "NaN": json.dumps(dict(good, eps_hat=[0.0, float("nan"), -0.45])),
        "1e400 (inf)": json.dumps(good).replace(json.dumps(good["eps_hat"]), "[0.0, 1e400, -0.45]"),
        "huge W_hat": json.dumps(dict(good, w_hat=[[50.0, 0.0, 0.0]] * len(good["w_hat"]))),
        "W_hat one row short": json.dumps(dict(good, w_hat=good["w_hat"][:-1])),
        "a bool": json.dumps(dict(good, eps_hat=[True, 0.0, -0.45])),
        "a string": json.dumps(dict(good, eps_hat=["0", 0.0, -0.45])),
        "other centres": json.dumps(dict(good, centres=[[c + 1e-3 for c in row] for row in good["centres"]])),
        "unknown key": json.dumps(dict(good, extra=1)),
        "missing key": json.dumps({k: v for k, v in good.items() if k != "centres"}),
        "truncated": json.dumps(good)[:500],
        "2 MiB": json.dumps(dict(good, pad="x" * (2 << 20))),
    }


def test_a_bad_checkpoint_is_ignored_with_a_clear_line_and_the_daemon_starts(tmp_path, capfd):
    cfg, path = _config(tmp_path)
    default = Daemon(cfg).cascade.snapshot()
    failures = []
    for name, text in _bad_files(cfg).items():
        path.write_text(text)
        try:
            d = _started(cfg)
        except Exception as exc:  # noqa: BLE001 - the finding: it raised out of Daemon.start()
            failures.append(f"{name}: start raised {type(exc).__name__}: {str(exc)[:80]}")
            continue
        err = capfd.readouterr().err
        s = d.cascade.snapshot()
        if not (np.array_equal(s.eps_hat, default.eps_hat) and np.array_equal(s.w_hat, default.w_hat)):
            failures.append(f"{name}: restored eps_hat {s.eps_hat.tolist()}")
        elif "checkpoint_ignored" not in err or str(path) not in err or d.eps_initialised:
            failures.append(f"{name}: no clear checkpoint_ignored line: {err[-300:]!r}")
        if os.path.exists(str(path) + ".rejected"):
            os.unlink(str(path) + ".rejected")
    assert failures == []


def test_the_error_names_key_value_and_range(tmp_path):
    cfg, path = _config(tmp_path)
    d = Daemon(cfg)
    limits = d.checkpoint_limits()
    hostile = dict(_good_state(cfg), eps_hat=[0.0, 0.0, -40.0])
    with pytest.raises(ckpt.CheckpointError) as e:
        ckpt.parse(str(path), json.dumps(hostile), limits)
    assert str(e.value) == f"{path}: eps_hat[2] = -40: allowed [-0.85, -0.25] (minus position.hover_thrust_range, " \
                           f"within the thrust cap)"


def test_a_rejected_checkpoint_is_kept_aside(tmp_path):
    cfg, path = _config(tmp_path)
    path.write_text("null")
    _started(cfg)
    assert not path.exists() and (tmp_path / "adaptation.json.rejected").read_text() == "null"


def test_a_good_checkpoint_is_restored_exactly(tmp_path, capfd):
    cfg, path = _config(tmp_path)
    state = _good_state(cfg)
    path.write_text(json.dumps(state))
    d = _started(cfg)
    s = d.cascade.snapshot()
    assert s.eps_hat.tolist() == state["eps_hat"] and s.w_hat.tolist() == state["w_hat"]
    assert d.eps_initialised and "checkpoint_restored" in capfd.readouterr().err


def test_the_write_is_atomic_and_fsynced(tmp_path, monkeypatch):
    """The real os.fsync / os.replace run; the test records their order and what they touched."""
    cfg, path = _config(tmp_path)
    calls: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        calls.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    def replace(src, dst, **kw):
        calls.append(("replace", f"{src} -> {dst}"))
        return real_replace(src, dst, **kw)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)

    async def go():
        d = Daemon(cfg)
        eps = np.array([0.0, 0.0, -0.5])
        s = d.cascade.snapshot()
        d.cascade.restore(NeuralFxSMCState(s.w_hat, eps, s.centres))
        await d.save_checkpoint()
        return d

    d = asyncio.run(go())
    kinds = [k for k, _ in calls]
    assert kinds == ["fsync", "replace", "fsync"], calls
    tmp_name = calls[0][1]
    assert os.path.dirname(tmp_name) == str(tmp_path) and tmp_name != str(path)
    assert calls[1][1] == f"{tmp_name} -> {path}"
    assert calls[2][1] == str(tmp_path)  # the directory, after the rename
    restored = ckpt.load(str(path), d.checkpoint_limits())
    assert restored.eps_hat.tolist() == [0.0, 0.0, -0.5]
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")) == []


def test_a_state_outside_the_limits_is_not_written_over_a_good_checkpoint(tmp_path, capfd):
    cfg, path = _config(tmp_path)
    path.write_text(json.dumps(_good_state(cfg)))
    before = path.read_text()

    async def go():
        d = Daemon(cfg)
        s = d.cascade.snapshot()
        d.cascade.restore(NeuralFxSMCState(s.w_hat, np.array([0.0, 0.0, -0.95]), s.centres))
        await d.save_checkpoint()

    asyncio.run(go())
    assert path.read_text() == before
    assert "checkpoint_not_written" in capfd.readouterr().err
