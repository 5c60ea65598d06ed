"""The import contract of sitl_mock/world (its README): numpy, PyYAML, matplotlib (plots only) and
companion's pure packages; never the flight path, the MAVLink shell, sockets or asyncio. numba only
in kernel_jit.py (the compiled simulator), loaded only when the compiled loop runs."""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

WORLD = pathlib.Path(__file__).resolve().parents[2] / "sitl_mock" / "world"
ALLOWED_THIRD_PARTY = {"numpy", "yaml", "matplotlib"}
NUMBA_ONLY_IN = "kernel_jit.py"
ALLOWED_COMPANION = ("companion.control", "companion.frames", "companion.trajectory", "companion.config",
                     "companion.validate")
STDLIB_FORBIDDEN = {"asyncio", "socket", "selectors", "subprocess", "threading"}


def _imports(path: pathlib.Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.append(node.module)
    return names


def test_every_world_module_imports_only_what_its_readme_allows():
    modules = sorted(WORLD.glob("*.py"))
    assert len(modules) >= 10  # the package is there, not an empty glob
    bad = []
    for path in modules:
        for name in _imports(path):
            top = name.split(".")[0]
            if top == "companion":
                ok = name.startswith(ALLOWED_COMPANION)
            elif top == "sitl_mock":
                ok = name.startswith("sitl_mock.world")
            elif top in sys.stdlib_module_names:
                ok = top not in STDLIB_FORBIDDEN
            elif top == "numba":
                ok = path.name == NUMBA_ONLY_IN
            else:
                ok = top in ALLOWED_THIRD_PARTY
            if not ok:
                bad.append(f"{path.name}: {name}")
    assert bad == []


def test_importing_the_world_loads_no_flight_path_no_mavlink_no_asyncio():
    code = ("import sys, sitl_mock.world.offline, sitl_mock.world.inner_loop, sitl_mock.world.scenario\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('pymavlink', 'mavsdk', 'asyncio', 'matplotlib', 'numba') or m.startswith('companion.daemon')"
            " or (m.startswith('sitl_mock.') and not m.startswith('sitl_mock.world'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
