"""`companion demo`: Ctrl-C in the middle of the flight stops every process it started."""

from __future__ import annotations

import json
import os
import signal
import subprocess

import pytest

from companion.procs import start, wait_until

from ._util import PYTHON

pytestmark = pytest.mark.e2e
pytest.importorskip("sitl_mock.vehicle", reason="sitl_mock.vehicle (H3) is not in this tree")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_ctrl_c_mid_flight_stops_every_process_and_keeps_the_record(tmp_path):
    err_path = tmp_path / "demo.err"
    with open(err_path, "wb") as err:
        demo = start("demo", [PYTHON, "-m", "companion", "demo", "--runs", str(tmp_path), "--json"], None,
                     stdout=subprocess.PIPE, stderr=err)
    try:
        wait_until(lambda: "takeoff" in err_path.read_text().split("flying", 1)[-1], 120, "the demo's take-off",
                   watch=demo)
        run_dir = next(p for p in tmp_path.iterdir() if p.is_dir())
        pids = json.loads((run_dir / "pids.json").read_text())
        assert set(pids) == {"mock", "router", "daemon", "mission"}
        assert all(_alive(pid) for pid in pids.values())
        demo.popen.send_signal(signal.SIGINT)  # what Ctrl-C delivers to the demo
        out, _ = demo.popen.communicate()  # the demo stops its processes and exits by itself
    finally:
        if demo.alive():
            demo.kill9()
    assert demo.returncode == 130, err_path.read_text()[-2000:]
    left = {name: pid for name, pid in pids.items() if _alive(pid)}
    assert left == {}, left
    summary = json.loads(out)
    assert summary["error"] == "interrupted" and summary["ok"] is False
    assert set(summary["exit_codes"]) == {"mock", "router", "daemon", "mission"}
    # What was flown until then is kept: the daemon's MCAP (finished on SIGTERM), the plot.
    assert summary["flight"]["loops"] > 100 and summary["flight"]["seq_contiguous"]
    assert (run_dir / "flight.png").stat().st_size > 10_000
    assert "interrupted: stopping every process" in err_path.read_text()


def test_children_die_with_a_sigkilled_demo(tmp_path):
    """SIGKILL cannot be handled: the children stop by themselves (PR_SET_PDEATHSIG)."""
    demo = start("demo", [PYTHON, "-m", "companion", "demo", "--runs", str(tmp_path)], tmp_path / "demo.log")
    try:
        pids_path = wait_until(lambda: next(tmp_path.glob("*/pids.json"), None), 120, "the demo's first process",
                               watch=demo)
        wait_until(lambda: len(json.loads(pids_path.read_text())) >= 2, 120, "the router", watch=demo)
        pids = json.loads(pids_path.read_text())
    finally:
        demo.kill9()  # the demo alone (its children are in their own sessions)
    wait_until(lambda: not any(_alive(pid) for pid in pids.values()), 60, f"{pids} to exit after the demo's SIGKILL")
