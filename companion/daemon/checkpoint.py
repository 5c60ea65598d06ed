"""The adaptation checkpoint (``checkpoint.path``, e.g. ``runs/daemon/adaptation.json``): W_hat and
eps_hat of the position controller, validated before they are restored and written atomically.

A checkpoint is untrusted input: the file can be damaged, truncated, hand-edited or written by
another process. `load` accepts only a JSON object with exactly the keys ``w_hat`` (neurons x 3),
``eps_hat`` (3) and ``centres`` (neurons x 9, equal to the configured network's centres), every
value a finite number inside the ranges `CheckpointLimits` derives from the configured limits:

- ``eps_hat[2]`` (minus the learned hover thrust, normalized) in
  ``[-position.hover_thrust_range[1], -position.hover_thrust_range[0]]`` and not below minus the
  thrust cap (``min(output.thrust_max, failsafe.thrust_max_norm)``): at zero error the controller
  commands ``-eps_hat[2]``, so a hostile ``-40`` would command the thrust cap;
- ``|eps_hat[0..1]|`` at most ``hover_max * tan(tilt_max)`` (the largest steady horizontal
  output that stays inside the tilt limit, ``tilt_max = min(output.tilt_max_deg, failsafe.tilt_max_deg)``);
- per axis ``sum |W_hat[:, axis]|`` at most that axis' limit (the RBF activations are <= 1, so
  the switching gain ``|W_hat^T Phi|`` can never exceed the output limit of its axis).

Anything else raises `CheckpointError` (a ValueError) naming the file, the key, the value and the
allowed range; the daemon then starts from the configured initial state (app.Daemon.restore_checkpoint).
`write_atomic` writes a temporary file in the same directory, fsyncs it, renames it over the
checkpoint and fsyncs the directory: after a crash or power loss the file is the old or the new
checkpoint, never a mixture or empty.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass

import numpy as np

from companion.config import ControllerConfig
from companion.control.neural_fxsmc import NeuralFxSMCState

#: A checkpoint of the 70-neuron network is ~20 KB of JSON; anything above this is refused unread.
MAX_BYTES = 1 << 20
KEYS = ("w_hat", "eps_hat", "centres")


class CheckpointError(ValueError):
    """A checkpoint that must not be restored; the message names file, key, value and allowed range."""


@dataclass(frozen=True)
class CheckpointLimits:
    """Shapes and ranges a checkpoint must satisfy (module docstring), from the configuration."""

    neurons: int
    centres: np.ndarray  # (neurons, 9) the configured network's centres
    eps_z_range: tuple[float, float]  # [lo, hi] of eps_hat[2]
    eps_xy_max: float  # |eps_hat[0]|, |eps_hat[1]| at most
    w_sum_max: tuple[float, float, float]  # sum |W_hat[:, axis]| at most

    @classmethod
    def from_config(cls, controller: ControllerConfig, centres: np.ndarray, thrust_max_norm: float,
                    tilt_max_deg: float) -> "CheckpointLimits":
        """``centres``: the cascade's network centres; ``thrust_max_norm``/``tilt_max_deg``: the
        daemon's failsafe limits (the tighter of each pair with ``controller.output`` applies)."""
        out, pos = controller.output, controller.position
        cap = min(out.thrust_max, thrust_max_norm)
        lo, hi = pos.hover_thrust_range
        hi = min(hi, cap)
        xy = hi * math.tan(math.radians(min(out.tilt_max_deg, tilt_max_deg)))
        return cls(neurons=int(pos.rbf.neurons), centres=np.asarray(centres, float), eps_z_range=(-hi, -lo),
                   eps_xy_max=xy, w_sum_max=(xy, xy, cap))


def _matrix(path: str, key: str, value, rows: int | None, cols: int) -> np.ndarray:
    """A list of numbers (``rows`` None) or a list of ``rows`` lists of ``cols`` numbers, finite."""
    def numbers(v, where: str) -> list[float]:
        if not isinstance(v, list) or len(v) != cols:
            raise CheckpointError(f"{path}: {where} = {_short(v)}: allowed a list of {cols} numbers")
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise CheckpointError(f"{path}: {where}[{i}] = {_short(x)}: allowed a finite number")
        return [float(x) for x in v]

    if rows is None:
        return np.array(numbers(value, key))
    if not isinstance(value, list) or len(value) != rows:
        raise CheckpointError(f"{path}: {key} = {_short(value)}: allowed a list of {rows} rows of {cols} numbers")
    return np.array([numbers(row, f"{key}[{i}]") for i, row in enumerate(value)])


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def parse(path: str, text: str, limits: CheckpointLimits) -> NeuralFxSMCState:
    """Validate a checkpoint's text (module docstring); the state to restore or `CheckpointError`."""
    def no_constant(name: str):
        raise CheckpointError(f"{path}: {name} in the file: allowed finite numbers only")

    try:
        data = json.loads(text, parse_constant=no_constant)
    except RecursionError:
        raise CheckpointError(f"{path}: JSON nested too deeply: allowed an object of {', '.join(KEYS)}") from None
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: top level is {type(data).__name__} {_short(data)}: allowed an object "
                              f"with keys {', '.join(KEYS)}")
    unknown, missing = sorted(set(data) - set(KEYS)), [k for k in KEYS if k not in data]
    if unknown or missing:
        raise CheckpointError(f"{path}: keys {sorted(data)[:8]}: allowed exactly {', '.join(KEYS)}"
                              + (f" (missing {', '.join(missing)})" if missing else "")
                              + (f" (unknown {', '.join(map(str, unknown[:4]))})" if unknown else ""))
    n = limits.neurons
    w = _matrix(path, "w_hat", data["w_hat"], n, 3)
    eps = _matrix(path, "eps_hat", data["eps_hat"], None, 3)
    centres = _matrix(path, "centres", data["centres"], n, limits.centres.shape[1])
    if not np.array_equal(centres, limits.centres):
        raise CheckpointError(f"{path}: centres differ from the configured network's (position.rbf seed, size or "
                              f"centre_half_range changed): allowed the centres of this controller")
    lo, hi = limits.eps_z_range
    if not lo <= eps[2] <= hi:
        raise CheckpointError(f"{path}: eps_hat[2] = {eps[2]:g}: allowed [{lo:g}, {hi:g}] (minus "
                              f"position.hover_thrust_range, within the thrust cap)")
    for i in (0, 1):
        if abs(eps[i]) > limits.eps_xy_max:
            raise CheckpointError(f"{path}: eps_hat[{i}] = {eps[i]:g}: allowed [{-limits.eps_xy_max:g}, "
                                  f"{limits.eps_xy_max:g}] (hover_max * tan(tilt_max))")
    for axis, cap in enumerate(limits.w_sum_max):
        s = float(np.abs(w[:, axis]).sum())
        if s > cap:
            raise CheckpointError(f"{path}: sum |w_hat[:, {axis}]| = {s:g}: allowed <= {cap:g} (the switching gain "
                                  f"|W_hat^T Phi| within the axis' output limit)")
    return NeuralFxSMCState(w, eps, centres)


def load(path: str, limits: CheckpointLimits) -> NeuralFxSMCState:
    """Read and validate ``path`` (at most `MAX_BYTES`); `CheckpointError` for anything wrong,
    OSError if it cannot be read."""
    with open(path, "rb") as f:
        raw = f.read(MAX_BYTES + 1)
    if len(raw) > MAX_BYTES:
        raise CheckpointError(f"{path}: larger than {MAX_BYTES} bytes: allowed a checkpoint (~20 KB)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CheckpointError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    return parse(path, text, limits)


def write_atomic(path: str, text: str) -> None:
    """Write ``text`` to ``path`` so that a crash leaves the old or the new file: a temporary file in
    the same directory, fsync, rename over ``path``, fsync of the directory."""
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    dfd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)
