"""numba for the compiled simulator, or a loud error naming the pip command.

Only the offline simulator's compiled backend imports this (``sitl_mock.world.kernel``,
``kernel_fns``); the daemon's flight path (companion/daemon, companion/control) never does
(tests/plant/test_kernel.py checks it). ``njit`` is ``numba.njit(cache=True)``: compiled once and
cached next to the sources (``__pycache__``), so later processes load it instead of compiling.
"""

from __future__ import annotations

INSTALL = "pip install -e '.[sim]'  (or: pip install 'numba>=0.63')"

try:
    import numba
except ImportError as exc:  # pragma: no cover - the test extra installs numba
    raise ImportError(f"the compiled simulator backend needs numba, which is not installed ({exc}); install it with "
                      f"{INSTALL}, or run the reference path with SimOptions(backend='python')") from exc


def njit(fn):
    """``numba.njit(cache=True)`` (IEEE arithmetic: no fastmath, so results equal the Python path to rounding)."""
    return numba.njit(cache=True)(fn)
