"""numba for the compiled simulator, or a loud error naming the pip command.

Only the offline simulator's compiled backend imports this (``sitl_mock.world.kernel``,
``kernel_fns``); the daemon's flight path (companion/daemon, companion/control) never does
(tests/plant/test_kernel.py checks it). ``njit`` is ``numba.njit(cache=True)``: compiled once and
cached next to the sources (``__pycache__``), so later processes load it instead of compiling.

numba checks a cached function against its own source file only, not the functions it calls
(``kernel.segment`` inlines ``plant.rigid_deriv`` and ``px4_like.attitude_p``): an edit of plant.py would leave a stale
compiled plant. So the cache is stamped with a hash of every source the kernel is built from
(:data:`SOURCES`); on a mismatch the kernel's cache files are deleted before anything loads them.
"""

from __future__ import annotations

import hashlib
import pathlib

_HERE = pathlib.Path(__file__).resolve().parent
SOURCES = ("plant.py", "px4_like.py", "kernel_fns.py", "kernel.py", "kernel_jit.py", "law_kernel.py")
_CACHED = ("kernel.", "kernel_fns.", "plant.", "px4_like.", "law_kernel.")  # law_kernel: kernel.py's column constants  # numba's cache files: <module>.<function>-<line>.py3XX[.N].nb[ic]

INSTALL = "pip install -e '.[sim]'  (or: pip install 'numba>=0.63')"

try:
    import numba
except ImportError as exc:  # pragma: no cover - the test extra installs numba
    raise ImportError(f"the compiled simulator backend needs numba, which is not installed ({exc}); install it with "
                      f"{INSTALL}, or run the reference path with SimOptions(backend='python')") from exc


def _drop_stale_cache() -> None:
    """Delete the kernel's numba cache files when a source in :data:`SOURCES` changed since they were written."""
    digest = hashlib.sha256(b"".join((_HERE / f).read_bytes() for f in SOURCES)).hexdigest()
    cache = _HERE / "__pycache__"
    stamp = cache / "kernel.sources.sha256"
    try:
        if stamp.read_text() == digest:
            return
    except OSError:
        pass
    if cache.is_dir():
        for f in cache.iterdir():
            if f.name.startswith(_CACHED) and f.suffix in (".nbi", ".nbc"):
                f.unlink(missing_ok=True)
    try:
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # a read-only tree: numba then compiles in memory each process
        pass


_drop_stale_cache()


def njit(fn):
    """``numba.njit(cache=True)`` (IEEE arithmetic: no fastmath, so results equal the Python path to rounding)."""
    return numba.njit(cache=True)(fn)


def njit_inline(fn):
    """:func:`njit` inlined into its callers at numba's IR level (the kernel's helpers that take the
    state arrays: a call would pass and reference-count every array, per vehicle and step)."""
    return numba.njit(cache=True, inline="always")(fn)
