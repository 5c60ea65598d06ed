"""The mock's import contract (sitl_mock/README.md), read from the source of every module:

- the PX4 stand-ins (commander, failsafe, land detector, flight modes, nav states, parameters,
  EKF2 stand-in, camera, battery, timesync) are pure: no sockets, clocks, files or MAVLink codec;
  the I/O is in the shell (vehicle, mavlink_rx, links, telemetry, control_endpoint, vio_link, truth,
  sign_control);
- of the companion the mock uses only what both ends share: frames, the VIO datagram, the
  TIMESYNC filter, MAVLink 2 signing (companion.signing), UDP framing (companion.mavlink_datagram), and the paper's controller for the optional attitude inner loop; never the
  flight path's logic it is there to test, nor mavsdk (clients drive the mock);
- sitl_mock/world/ (the world `companion sim` also runs) imports nothing of the MAVLink shell.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

MOCK = pathlib.Path(__file__).resolve().parents[2] / "sitl_mock"
PURE = ("commander", "failsafe", "land_detector", "flight_modes", "nav_states", "params", "estimator", "camera",
        "battery", "timesync")
SHELL = ("vehicle", "mavlink_rx", "links", "telemetry", "control_endpoint", "vio_link", "truth", "__main__", "bench",
         "sign_control")
IO = ("asyncio", "socket", "selectors", "time", "json", "yaml", "pymavlink", "mcap", "os", "sys", "pathlib",
      "subprocess", "signal", "threading")
COMPANION_SHARED = ("companion.frames", "companion.vo", "companion.daemon.vo_clock", "companion.control",
                    "companion.config", "companion.validate", "companion.signing",  # signing: the MAVLink 2 rule both ends check
                    "companion.mavlink_datagram")  # MAVLink over UDP: whole frames per datagram, both ends

#: ``sitl_mock.bench`` times the mock as a process: it starts it with the project's process tooling.
TOOLING = {"bench.py": ("companion.procs", "companion.local_stack")}


def imported(path: pathlib.Path) -> set[str]:
    """Every module a file imports anywhere (also inside functions and TYPE_CHECKING blocks)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    return names


def _within(name: str, prefixes) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def test_every_module_of_the_mock_is_classified():
    mods = {p.stem for p in MOCK.glob("*.py")} - {"__init__", "config"}
    assert mods == set(PURE) | set(SHELL), "a new module of sitl_mock/: add it to PURE or SHELL (and the README)"


@pytest.mark.parametrize("mod", PURE)
def test_px4_stand_ins_do_no_io(mod):
    names = imported(MOCK / f"{mod}.py")
    bad = sorted(n for n in names if _within(n, IO) or _within(n, [f"sitl_mock.{s}" for s in SHELL]))
    assert not bad, f"sitl_mock/{mod}.py imports {bad}"


def test_the_mock_uses_only_the_companion_parts_both_ends_share():
    bad = {}
    for path in sorted(MOCK.glob("*.py")):
        names = imported(path)
        wrong = sorted(n for n in names if (_within(n, ["companion"]) and n != "companion"
                                            and not _within(n, COMPANION_SHARED + TOOLING.get(path.name, ())))
                       or _within(n, ["mavsdk", "matplotlib"]))
        if wrong:
            bad[path.name] = wrong
    assert not bad, bad


def test_the_world_imports_nothing_of_the_mavlink_shell():
    world = sorted((MOCK / "world").glob("*.py"))
    assert world
    bad = {p.name: sorted(n for n in imported(p) if _within(n, ["sitl_mock"]) and not _within(n, ["sitl_mock.world"]))
           for p in world}
    assert not any(bad.values()), bad
