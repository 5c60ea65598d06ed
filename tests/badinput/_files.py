"""Malformed copies of the shipped files: a shipped file (configs/...) parsed, one key changed
(or removed, or added), written to a temporary file, read back with the project's own loader."""

from __future__ import annotations

import pathlib
from typing import Any, Callable

import yaml

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _loaders() -> dict[str, Callable[[pathlib.Path], Any]]:
    from companion.config import load_controller_config
    from companion.daemon.config import load_daemon_config
    from companion.missions import load_mission
    from sitl_mock.config import load_config
    from sitl_mock.world.scenario import load_scenario

    return {"daemon": load_daemon_config, "controller": load_controller_config, "mock": load_config,
            "mission": load_mission, "scenario": load_scenario}


#: the shipped file each family's malformed copies start from
BASE = {"daemon": "configs/daemon/sitl.yaml", "controller": "configs/vehicle.yaml", "mock": "configs/mock/vision.yaml",
        "mission": "configs/missions/circle.yaml", "scenario": "configs/scenarios/hover_wind.yaml"}

DELETE = object()  # a mutation's value: remove the key


def base_data(family: str) -> Any:
    data = yaml.safe_load((ROOT / BASE[family]).read_text())
    if family == "daemon":  # the controller is relative to the daemon file: the copy lives elsewhere
        data["controller"] = str(ROOT / "configs/vehicle.yaml")
    return data


def _parts(dotted: str) -> list[str | int]:
    return [int(p) if p.isdigit() else p for p in dotted.replace("]", "").replace("[", ".").split(".")]


def mutate(data: Any, changes: dict[str, Any]) -> Any:
    """``data`` with each dotted key (``legs[0].trajectory.radius_m``) set (or removed: DELETE);
    missing intermediate mappings are created."""
    for dotted, value in changes.items():
        *head, last = _parts(dotted)
        node = data
        for p in head:
            node = node[p] if isinstance(p, int) else node.setdefault(p, {})
        if value is DELETE:
            del node[last]
        else:
            node[last] = value
    return data


def write_case(tmp_path: pathlib.Path, family: str, changes: dict | None = None, text: str | None = None,
               name: str | None = None) -> pathlib.Path:
    """A malformed ``family`` file in ``tmp_path``: ``text`` as it is, or the base file with ``changes``."""
    if text is None:
        text = yaml.safe_dump(mutate(base_data(family), dict(changes or {})), sort_keys=False)
    path = tmp_path / (name or f"bad_{family}.yaml")
    path.write_text(text)
    return path


def load(family: str, path: pathlib.Path) -> Any:
    return _loaders()[family](path)
