"""Wake-ups of the asyncio loop on an absolute CLOCK_MONOTONIC deadline, sub-millisecond, no spinning.

asyncio's own timers wake up to 1 ms late: epoll's timeout is whole milliseconds, rounded up.
Two ways around it, both on the kernel's high-resolution timers (Python 3.11 has no
``os.timerfd_*``, so both go through ctypes to the C library):

- ``timerfd`` (the default): a timerfd on CLOCK_MONOTONIC armed with ``TFD_TIMER_ABSTIME`` for the
  deadline, registered with the event loop's selector, so the kernel's timer wakes epoll itself
  and other callbacks (VO datagrams) keep running while the loop waits. The step runs where the
  expiry is first seen: `TimerfdWaiter.attach` wraps the loop selector's ``select`` so that the
  fire callback runs as soon as epoll returns with the timerfd ready, before asyncio dispatches
  the other ready events (each hop after the wake-up costs tens of microseconds of cold Python
  on this machine: README "Speed"); where the loop has no such selector, the fd's reader
  callback runs it (one loop hop later). Re-arming (``timerfd_settime``) clears the expiry, so
  the fd needs no read. `TimerfdWaiter.wait_until` is the awaitable form (for async steps);
- ``thread``: a dedicated thread sleeps in ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)``
  (ctypes releases the GIL) and hands the deadline to the loop with ``call_soon_threadsafe``
  (one more thread wake-up and the loop's self-pipe on the way);
- ``sleep``: ``asyncio.sleep`` (millisecond resolution; the fallback, and what an injected clock uses).

`make_waiter` returns the requested kind or, where it is not available (not Linux, no libc
symbol), the next one down, saying why in ``Waiter.fallback``. ``companion bench loop`` measures
all three side by side (README "Speed"). Timer slack: a SCHED_OTHER thread's timers may fire up
to its slack late (50 us by default); `set_timer_slack` sets it to 1 ns (SCHED_FIFO threads have
none: the kernel ignores it for them).
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import os
import selectors
import threading

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1  # also TFD_TIMER_ABSTIME
TFD_NONBLOCK = os.O_NONBLOCK
TFD_CLOEXEC = os.O_CLOEXEC
KINDS = ("timerfd", "thread", "sleep")
PR_SET_TIMERSLACK, PR_GET_TIMERSLACK = 29, 30


def set_timer_slack(ns: int = 1) -> bool:
    """``prctl(PR_SET_TIMERSLACK, ns)`` for the calling thread (and the threads it starts): a
    non-real-time thread's timers then fire within ``ns`` of their expiry instead of within the
    default 50 us. True if it was set."""
    try:
        return _libc().prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def timer_slack_ns() -> int:
    """The calling thread's timer slack (ns; -1 where prctl is not available)."""
    try:
        return int(_libc().prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0))
    except (OSError, AttributeError):
        return -1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


def _ts(deadline_ns: int) -> _Timespec:
    return _Timespec(deadline_ns // 1_000_000_000, deadline_ns % 1_000_000_000)


class SleepWaiter:
    """``asyncio.sleep`` until the deadline (millisecond resolution)."""

    kind = "sleep"
    fallback = ""

    def __init__(self, clock_ns) -> None:
        self.clock_ns = clock_ns

    async def wait_until(self, deadline_ns: int) -> None:
        delay = deadline_ns - self.clock_ns()
        if delay > 0:
            await asyncio.sleep(delay * 1e-9)

    def close(self) -> None:
        pass


class TimerfdWaiter:
    """A timerfd armed for each deadline, read by the running event loop (module docstring)."""

    kind = "timerfd"
    fallback = ""

    def __init__(self) -> None:
        libc = _libc()
        self._create, self._settime = libc.timerfd_create, libc.timerfd_settime
        self._settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec), ctypes.c_void_p]
        fd = self._create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC)
        if fd < 0:
            raise OSError(ctypes.get_errno(), f"timerfd_create: {os.strerror(ctypes.get_errno())}")
        self.fd = fd
        self._spec = _Itimerspec()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._fut: asyncio.Future | None = None

        self._fire = None  # attach(): the callback the expiry runs
        self._unhook = None

    def arm(self, deadline_ns: int) -> None:
        """Expire at ``deadline_ns`` (CLOCK_MONOTONIC, absolute; one in the past expires at once);
        clears an expiry not yet seen."""
        self._spec.it_value = _ts(max(deadline_ns, 1))
        if self._settime(self.fd, TIMER_ABSTIME, ctypes.byref(self._spec), None) != 0:
            raise OSError(ctypes.get_errno(), f"timerfd_settime: {os.strerror(ctypes.get_errno())}")

    def disarm(self) -> None:
        """Stop the timer and clear an expiry not yet seen (the fd is no longer readable)."""
        self._spec.it_value = _Timespec(0, 0)
        self._settime(self.fd, TIMER_ABSTIME, ctypes.byref(self._spec), None)

    def attach(self, loop: asyncio.AbstractEventLoop, fire) -> bool:
        """Run ``fire()`` (no arguments, never raising) on each expiry of the armed timer, in
        ``loop``'s thread; ``fire`` must `arm` or `disarm` before it returns (that clears the
        expiry). True if it runs straight from the selector (module docstring), False if from the
        fd's reader callback."""
        self._use(loop, self._readable)
        self._fire = fire
        self._unhook = _hook_select(loop, self.fd, fire)
        return self._unhook is not None

    def detach(self) -> None:
        if self._unhook is not None:
            self._unhook()
            self._unhook = None
        self._fire = None
        self.disarm()

    def _readable(self) -> None:
        if self._fire is not None:
            self._fire()
            return
        try:
            os.read(self.fd, 8)
        except BlockingIOError:
            return
        if self._fut is not None and not self._fut.done():
            self._fut.set_result(None)

    def _use(self, loop: asyncio.AbstractEventLoop, callback) -> None:
        if self._loop is not loop:
            if self._loop is not None:
                try:
                    self._loop.remove_reader(self.fd)
                except (RuntimeError, ValueError):  # the previous loop is closed
                    pass
            loop.add_reader(self.fd, callback)
            self._loop = loop

    async def wait_until(self, deadline_ns: int) -> None:
        loop = asyncio.get_running_loop()
        self._use(loop, self._readable)
        self._fut = loop.create_future()
        self.arm(deadline_ns)
        try:
            await self._fut
        finally:
            self._fut = None

    def close(self) -> None:
        if self._unhook is not None:
            self._unhook()
            self._unhook = None
        if self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(self.fd)
        self._loop = None
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


class ThreadWaiter:
    """A thread in ``clock_nanosleep(TIMER_ABSTIME)`` hands each deadline to the loop."""

    kind = "thread"
    fallback = ""

    def __init__(self) -> None:
        self._sleep = _libc().clock_nanosleep
        self._sleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.c_void_p]
        self._cv = threading.Condition()
        self._job: tuple[int, asyncio.AbstractEventLoop, asyncio.Future] | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="loop-wakeup", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._job is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                deadline, loop, fut = self._job
                self._job = None
            ts = _ts(deadline)
            while self._sleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None) == 4:  # EINTR
                pass
            try:
                loop.call_soon_threadsafe(_set, fut)
            except RuntimeError:  # the loop closed meanwhile
                pass

    async def wait_until(self, deadline_ns: int) -> None:
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        with self._cv:
            self._job = (deadline_ns, loop, fut)
            self._cv.notify()
        await fut

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()


def _hook_select(loop, fd: int, fire):
    """Wrap ``loop``'s selector ``select`` (a `selectors.BaseSelector`, as asyncio's
    SelectorEventLoop has) so that ``fire()`` runs when it returns with ``fd`` ready, and that
    event is not dispatched again; returns the undo, or None where the loop has no such selector
    (then the fd's reader callback runs ``fire``). One hook per selector."""
    sel = getattr(loop, "_selector", None)
    if not isinstance(sel, selectors.BaseSelector) or "select" in vars(sel):
        return None
    inner = sel.select

    def select(timeout=None):
        ready = inner(timeout)
        for i, (key, _events) in enumerate(ready):
            if key.fd == fd:
                del ready[i]
                fire()
                break
        return ready

    sel.select = select

    def undo() -> None:
        if vars(sel).get("select") is select:
            del sel.select

    return undo


def _set(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)


def make_waiter(kind: str, clock_ns):
    """The waiter of ``kind`` (`KINDS`), or the next one down where it is not available (the
    reason in ``fallback``). Only ``sleep`` follows an injected clock: the others wait on
    CLOCK_MONOTONIC, which is ``time.monotonic_ns``."""
    if kind not in KINDS:
        raise ValueError(f"loop wake-up {kind!r}: allowed {', '.join(KINDS)}")
    why = []
    for k in KINDS[KINDS.index(kind):]:
        try:
            w = TimerfdWaiter() if k == "timerfd" else ThreadWaiter() if k == "thread" else SleepWaiter(clock_ns)
        except (OSError, AttributeError, TypeError) as exc:  # no such libc symbol, not Linux
            why.append(f"{k}: {type(exc).__name__}: {exc}")
            continue
        w.fallback = "; ".join(why)
        return w
    raise AssertionError("unreachable: sleep is always available")
