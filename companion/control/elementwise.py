"""Element-wise operations for math written once for one vehicle or a batch of vehicles.

The simulator's equations (``sitl_mock.world``: plant, PX4-like loops) and the Sec III conversion
(``companion.control.cascade``) are written on *components*: each quantity is a Python float for
one vehicle, or a numpy array with one entry per vehicle (the batch axis) for many. Arithmetic
(``+ - * /``) is the same code for both; the few operations that are not (clamps, branches,
square roots, trigonometry) are taken from one of the two namespaces below, chosen by the caller:

- :data:`SCALAR`: Python floats (``math``, builtins ``min``/``max``, ``a if c else b``): the fast
  path of a single vehicle (numpy's per-call cost on 3-vectors dominates there);
- :data:`ARRAY`: numpy ufuncs, element-wise over the batch axis.

Both namespaces compute the same IEEE operations (min/max/where exactly; sqrt correctly rounded
in both; trigonometric functions may differ in the last bit between libm and numpy), so a batch
of one equals the single path to rounding. Pure numpy, no I/O.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np


def _where(cond, a, b):
    return a if cond else b


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0 * x)  # numpy's sign: 0 at 0, nan at nan


def _any(cond) -> bool:
    return bool(cond)


SCALAR = SimpleNamespace(
    sqrt=math.sqrt, sin=math.sin, cos=math.cos, tan=math.tan, atan2=math.atan2, asin=math.asin, acos=math.acos,
    exp=math.exp, tanh=math.tanh, copysign=math.copysign, sign=_sign, hypot=math.hypot, minimum=min, maximum=max, where=_where, any=_any, abs=abs,
    isfinite=math.isfinite, array=False,
)

ARRAY = SimpleNamespace(
    sqrt=np.sqrt, sin=np.sin, cos=np.cos, tan=np.tan, atan2=np.arctan2, asin=np.arcsin, acos=np.arccos,
    exp=np.exp, tanh=np.tanh, copysign=np.copysign, sign=np.sign, hypot=np.hypot, minimum=np.minimum, maximum=np.maximum, where=np.where,
    any=lambda c: bool(np.any(c)), abs=np.abs, isfinite=np.isfinite, array=True,
)


def as_floats(x) -> list:
    """A vector (numpy array or sequence) as a list of Python floats (the single vehicle's path)."""
    return x.tolist() if type(x) is np.ndarray else [float(v) for v in x]


def clamp(ops, x, lo, hi):
    """``min(hi, max(lo, x))`` element-wise (exact in both namespaces)."""
    return ops.minimum(hi, ops.maximum(lo, x))
