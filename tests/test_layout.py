"""The layout's import rules (issue 11), each a test:

1. the flight path (`companion.daemon` and every module it imports, transitively) imports
   neither sitl_mock nor mavsdk nor matplotlib;
2. `companion.control` (and what it imports) does no I/O: no asyncio, sockets, clocks, YAML,
   MAVLink, MCAP, files, processes or threads;
3. no module of companion/ or sitl_mock/ is above 450 lines.

Rules 1 and 2 are checked statically (every ``import`` in the modules' source, also inside
functions, where a lazy import still runs in flight; ``if TYPE_CHECKING:`` blocks excepted),
rule 1 also by importing `companion.daemon.app` in a fresh interpreter and reading sys.modules.
"""

from __future__ import annotations

import ast
import json
import pathlib
import subprocess
import sys


ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("companion", "sitl_mock")
MAX_LINES = 450

WORLD_AND_TOOLS = ("sitl_mock", "mavsdk", "matplotlib")
#: Modules whose import means I/O, a clock, concurrency or a file format in the control math.
IO_MODULES = ("asyncio", "socket", "selectors", "select", "ssl", "time", "datetime", "yaml", "json", "pymavlink",
              "mavsdk", "mcap", "os", "pathlib", "io", "shutil", "tempfile", "subprocess", "threading",
              "multiprocessing", "signal", "logging", "sys", "termios", "ctypes", "sitl_mock", "matplotlib")


def _module_file(name: str) -> pathlib.Path | None:
    """The source file of module ``name`` inside this repo's packages, None if it is not one."""
    if name.split(".")[0] not in PACKAGES:
        return None
    base = ROOT.joinpath(*name.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(path: pathlib.Path, module: str) -> set[str]:
    """Every module name ``module`` (at ``path``) imports, relative imports resolved; for
    ``from X import y`` also ``X.y`` (y may be a submodule)."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for sub in child.orelse:
                    visit(sub)
                continue
            if isinstance(child, ast.Import):
                out.update(a.name for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    parts = package.split(".")
                    base = ".".join(parts[: len(parts) - child.level + 1])
                    src = f"{base}.{child.module}" if child.module else base
                else:
                    src = child.module or ""
                out.add(src)
                out.update(f"{src}.{a.name}" for a in child.names)
            visit(child)

    visit(tree)
    return out


def _closure(roots: list[str]) -> dict[str, tuple[str, ...]]:
    """Every module reachable from ``roots`` by imports, with the chain that reaches it
    (repo modules are followed, others are leaves)."""
    chains: dict[str, tuple[str, ...]] = {r: (r,) for r in roots}
    todo = list(roots)
    while todo:
        mod = todo.pop()
        path = _module_file(mod)
        if path is None:
            continue
        names = _imports(path, mod)
        # importing a.b.c runs a/__init__ and a/b/__init__ first
        names |= {".".join(n.split(".")[:i]) for n in names for i in range(1, n.count(".") + 1)}
        for name in sorted(names):
            if name and name not in chains and (_module_file(name) is not None or name.split(".")[0] not in PACKAGES):
                chains[name] = (*chains[mod], name)
                todo.append(name)
    return chains


def _package_modules(package: str) -> list[str]:
    base = ROOT.joinpath(*package.split("."))
    mods = []
    for f in sorted(base.rglob("*.py")):
        rel = f.relative_to(ROOT).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        mods.append(".".join(parts))
    return mods


def _offenders(chains: dict[str, tuple[str, ...]], banned: tuple[str, ...]) -> list[str]:
    return [" -> ".join(chain) for name, chain in sorted(chains.items()) if name.split(".")[0] in banned]


def test_the_walker_finds_a_known_import():
    """The static walker is not blind: companion.daemon.recorder reaches mcap, sitl_mock.vehicle
    reaches pymavlink, and a lazy import inside a function is seen (commands.demo -> analysis)."""
    assert "mcap" in _closure(["companion.daemon.recorder"])
    assert "pymavlink" in _closure(["sitl_mock.vehicle"])
    demo = ROOT / "companion/commands/demo.py"
    assert "companion.analysis" in _imports(demo, "companion.commands.demo")


def test_flight_path_imports_no_world_no_mavsdk_no_matplotlib_statically():
    chains = _closure(_package_modules("companion.daemon"))
    assert not _offenders(chains, WORLD_AND_TOOLS), "\n".join(_offenders(chains, WORLD_AND_TOOLS))


def test_the_daemon_process_loads_no_world_no_mavsdk_no_matplotlib():
    """What `companion run` loads before it flies: the CLI's parser with the run command."""
    code = ("import json, sys; from companion import cli; cli.build_parser(['run', '--config', 'x']); import companion.daemon.app; "
            "print(json.dumps(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    bad = [m for m in json.loads(out.stdout) if m.split(".")[0] in WORLD_AND_TOOLS]
    assert bad == [], bad


def test_control_math_modules_import_no_io_themselves():
    """Each module of companion/control imports only the math (numpy, math, dataclasses, ...)
    and other modules of the package; no I/O module appears in its own source."""
    bad = []
    for mod in _package_modules("companion.control"):
        for name in _imports(_module_file(mod), mod):
            if name.split(".")[0] in IO_MODULES:
                bad.append(f"{mod}: import {name}")
    assert bad == [], "\n".join(bad)


def test_control_math_calls_no_open():
    bad = []
    for mod in _package_modules("companion.control"):
        tree = ast.parse(_module_file(mod).read_text())
        bad += [f"{mod}:{n.lineno}: open()" for n in ast.walk(tree)
                if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id in ("open", "input", "print")]
    assert bad == [], bad


def test_control_math_imports_no_io_transitively():
    chains = _closure(_package_modules("companion.control"))
    offenders = _offenders(chains, IO_MODULES)
    assert offenders == [], "\n".join(offenders)


def test_no_module_above_450_lines():
    sizes = {str(f.relative_to(ROOT)): len(f.read_text().splitlines())
             for pkg in PACKAGES for f in sorted((ROOT / pkg).rglob("*.py"))}
    offenders = {f: n for f, n in sizes.items() if n > MAX_LINES}
    assert offenders == {}, "modules above 450 lines:\n" + "\n".join(f"{n:5d} {f}" for f, n in sorted(offenders.items()))
