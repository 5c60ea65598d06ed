"""Fixtures for end-to-end tests of sitl_mock: the mock as a process on free loopback ports.

``start_mock(*args)`` starts ``python -m sitl_mock`` with every port chosen free, a truth MCAP
in tmp_path and the given extra arguments, and returns once its control endpoint answers; every
process started is stopped (SIGTERM, then SIGKILL) at teardown. ``MockProc.control(cmd, **kw)``
talks to the JSON control endpoint.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

import pytest

from companion.local_stack import MockPorts, mock_argv, mock_request
from companion.procs import Proc, start, wait_until


@dataclass
class MockProc:
    proc: Proc
    ports: MockPorts
    truth: pathlib.Path

    # the ports by the names the tests use (PX4 SITL's in MockPorts)
    api_port = property(lambda self: self.ports.api_port)
    api_remote = property(lambda self: self.ports.api_remote)
    gcs_port = property(lambda self: self.ports.gcs_port)
    gcs_remote = property(lambda self: self.ports.gcs_remote)
    camera_port = property(lambda self: self.ports.camera_port)
    control_port = property(lambda self: self.ports.control_port)

    def control(self, cmd: str, timeout: float = 2.0, **kw) -> dict:
        return mock_request(self.ports.control_port, {"cmd": cmd, **kw}, timeout)

    def stop(self) -> int | None:
        return self.proc.stop()

    def stderr(self) -> str:
        """The mock's output so far (stdout and stderr)."""
        return self.proc.text()


def _answers(mp: MockProc) -> bool:
    try:
        return bool(mp.control("status", timeout=0.3)["ok"])
    except (OSError, ValueError):
        return False


@pytest.fixture
def start_mock(tmp_path):
    mocks: list[MockProc] = []

    def start_one(*args: str) -> MockProc:
        ports = MockPorts.choose()
        truth = tmp_path / f"truth{len(mocks)}.mcap"
        proc = start("mock", mock_argv(ports, "-v", "--truth", str(truth), *args), tmp_path / f"mock{len(mocks)}.log")
        mp = MockProc(proc, ports, truth)
        mocks.append(mp)
        wait_until(lambda: _answers(mp), 60, "sitl_mock's control endpoint", watch=proc, interval_s=0.1,
                   diag=mp.stderr)
        return mp

    yield start_one
    for mp in mocks:
        mp.stop()
