"""``land`` wins over a pending ``engage`` on the real stack: sitl_mock + the daemon as processes.

One short flight (issue 12). The daemon's preflight lists a parameter the vehicle does not have
(``NO_SUCH_PARAM``), so every ``engage`` awaits its PARAM_VALUE for the read's timeout (2 s) —
the window in which the field's ``land`` was lost. ``status.engage_pending`` says when the engage
is in it; ``land`` is sent then, on its own connection:

1. on the ground: the engage is cancelled; the vehicle is never put in OFFBOARD nor armed;
2. in the air (the pilot has taken over in Position mode, then ``engage`` again): LAND at once,
   and the engage never overwrites ``landing`` with ``engaging``; the vehicle lands and disarms.

(Every ordering, with the vehicle's answers timed by the test, is in test_abort_engage.py.)
"""

from __future__ import annotations

import threading

import pytest

from tests.daemon.harness import Daemon, Mock, piloted_stack, wait_for

pytestmark = pytest.mark.e2e

# a parameter PX4 never answers: each engage awaits it (2 s), then the daemon's own config overrides
# that failed row (preflight.override) so the engage would go on
DAEMON_EXTRA = ["--set", "preflight.params={NO_SUCH_PARAM: {eq: 1}}", "--set", "preflight.override=true"]


class Watch(threading.Thread):
    """Polls the mock's nav_state / armed and the daemon's mode until stopped; keeps what it saw."""

    def __init__(self, mock: Mock, daemon: Daemon) -> None:
        super().__init__(daemon=True)
        self.mock, self.daemon = mock, daemon
        self.nav, self.armed, self.modes = set(), set(), []
        self.stop = threading.Event()
        self._sample()  # the state the caller is in now, before it goes on (the thread may start late)
        self.start()

    def _sample(self) -> None:
        s = self.mock.status()
        self.nav.add(s["nav_state"])
        self.armed.add(s["armed"])
        mode = self.daemon.status()["mode"]
        if not self.modes or self.modes[-1] != mode:
            self.modes.append(mode)

    def run(self) -> None:
        while True:
            last = self.stop.is_set()  # one more sample after `done`: what the caller waited for is seen
            self._sample()
            if last:
                return
            self.stop.wait(0.05)

    def done(self) -> Watch:
        self.stop.set()
        self.join()
        return self


def _engage_then_land(daemon: Daemon, engage: dict) -> tuple[dict, dict]:
    """``engage`` on one connection; once it awaits its parameter reads, ``land`` on another."""
    out: dict = {}
    t = threading.Thread(target=lambda: out.setdefault("engage", daemon.request(engage, timeout_s=60)), daemon=True)
    t.start()
    wait_for("engage awaiting its parameter reads",
             lambda: "parameter" in (daemon.status()["engage_pending"] or ""), 30, period_s=0.02)
    land = daemon.request({"cmd": "land"})
    t.join()
    return land, out["engage"]


def test_land_wins_over_a_pending_engage_on_the_ground_and_in_the_air(tmp_path):
    with piloted_stack(tmp_path, DAEMON_EXTRA) as rig:
        mock, pilot, daemon, diag = rig.mock, rig.pilot, rig.daemon, rig.diag
        wait_for("VO fused, link up", lambda: (lambda s: s["vo_ok"] and s["vehicle_link_ok"])(daemon.status())
                 and mock.status()["estimate"]["xy_valid"], 30, diag=diag)

        # 1. on the ground
        watch = Watch(mock, daemon)
        land, engaged = _engage_then_land(daemon, {"cmd": "engage", "takeoff": {"altitude_m": 1.0, "ramp_s": 3.0}})
        loops = daemon.status()["loops"]
        wait_for("2 s of loops after the engage's reply", lambda: daemon.status()["loops"] > loops + 200, 30)
        watch.done()
        assert land["ok"] and "engage cancelled" in land["detail"], land
        assert not engaged["ok"] and "engage cancelled: land requested" in engaged["error"], engaged
        assert watch.nav.isdisjoint({"Offboard"}) and watch.armed == {False}, (watch.nav, watch.armed)
        assert watch.modes == ["idle"], watch.modes

        # 2. in the air: take off (this engage is let through), the pilot takes over, engage again, land
        r = daemon.request({"cmd": "engage", "takeoff": {"altitude_m": 1.0, "ramp_s": 3.0}}, timeout_s=60)
        assert r["ok"], r
        wait_for("take-off done", lambda: (lambda s: s["mode"] == "engaged" and s["takeoff"] is None)(daemon.status()),
                 30, diag=diag)
        pilot.sticks = (0.0, 0.6, 0.5, 0.0)
        wait_for("daemon taken_over", lambda: daemon.status()["mode"] == "taken_over", 10, diag=diag)
        pilot.sticks = (0.0, 0.0, 0.5, 0.0)
        watch = Watch(mock, daemon)
        land, engaged = _engage_then_land(daemon, {"cmd": "engage"})
        wait_for("landed and disarmed", lambda: (lambda s: s["landed"] and not s["armed"])(mock.status()), 40,
                 period_s=0.2, diag=diag)
        wait_for("daemon idle", lambda: daemon.status()["mode"] == "idle", 10, diag=diag)
        watch.done()
        assert land["ok"] and "engage cancelled" in land["detail"], land
        assert not engaged["ok"] and "cancelled" in engaged["error"], engaged
        assert "Offboard" not in watch.nav and "Land" in watch.nav, watch.nav
        assert watch.modes == ["taken_over", "landing", "idle"], watch.modes
        log = daemon.proc.text()
        assert log.count("engage_cancelled") == 2 and "Traceback" not in log

