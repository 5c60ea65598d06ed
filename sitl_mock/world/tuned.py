"""Tuned gains: ``configs/tuned/<controller>.yaml`` (written by ``companion tune``) and the
controller config they are applied to (``configs/sim.yaml`` for Neural-FxSMC).

A tuned file holds ``overrides``: dotted keys of the controller config (``position.lambda``) for
Neural-FxSMC, the gain fields of ``companion.control.baselines`` for the baselines.
"""

from __future__ import annotations

import copy
import pathlib
from typing import Any

from companion.config import ControllerConfig, load_yaml, parse_controller_config
from companion.validate import FILE, Reader

REPO = pathlib.Path(__file__).resolve().parents[2]
BASE_CONFIG = REPO / "configs" / "sim.yaml"
TUNED_DIR = REPO / "configs" / "tuned"


def tuned_path(controller: str) -> pathlib.Path:
    return TUNED_DIR / f"{controller}.yaml"


def read_overrides(controller: str) -> dict[str, Any]:
    """The tuned overrides of ``controller`` ({} when it has not been tuned)."""
    p = tuned_path(controller)
    if not p.exists():
        return {}
    # a tuning record (companion/commands/tune.py writes it): only its ``overrides`` are read here
    return dict(Reader(load_yaml(p), str(p), "", FILE).sub("overrides").data)


def apply_overrides(raw: dict, overrides: dict[str, Any]) -> dict:
    out = copy.deepcopy(raw)
    for key, value in overrides.items():
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node[part]
        node[parts[-1]] = value
    return out


def load_tuned_config(base: str | pathlib.Path = BASE_CONFIG, overrides: dict[str, Any] | None = None) -> ControllerConfig:
    """``configs/sim.yaml`` with the tuned Neural-FxSMC overrides (``configs/tuned/neural-fxsmc.yaml``)."""
    ov = read_overrides("neural-fxsmc") if overrides is None else overrides
    return parse_controller_config(apply_overrides(load_yaml(base), ov), source=f"{base} + tuned overrides")
