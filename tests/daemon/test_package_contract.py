"""companion/daemon/README.md's import rule, checked in a fresh interpreter: the flight path (the
daemon and everything it imports) loads neither the simulated world nor the ground tools."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

FORBIDDEN = ("sitl_mock", "mavsdk", "matplotlib")


@pytest.mark.parametrize("module", ["companion.daemon.app", "companion.commands.run", "companion.replay"])
def test_flight_path_imports_no_world_nor_ground_tools(module):
    code = (f"import sys, json, {module}; "
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    loaded = set(json.loads(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                                           text=True).stdout))
    assert "companion" in loaded
    assert not loaded & set(FORBIDDEN), sorted(loaded & set(FORBIDDEN))
