"""Child processes for the demo, the benches and the tests: one implementation of each of

- free loopback ports (:func:`free_udp_ports`, :func:`free_udp_port`, :func:`free_tcp_port`);
- a child process (:class:`Proc`, started by :func:`start`): its own session and process group,
  stdout and stderr to a log file (appended, so a restart under the same name keeps both runs),
  SIGTERM to it when the process that started it dies (Linux ``PR_SET_PDEATHSIG``), stopped by
  :meth:`Proc.stop` (a signal to its group, SIGINT or SIGTERM, then SIGKILL after a grace);
- a stack of them (:class:`Stack`): started in order, checked alive, stopped newest first;
- waiting until something holds (:func:`wait_until`), which gives up early, naming the process
  and the end of its log, when a process it watches exits.

Nothing here knows which program it runs: `companion.local_stack` knows the mock's, the
router's and the daemon's command lines and ports.
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TypeVar

REPO = pathlib.Path(__file__).resolve().parents[1]

T = TypeVar("T")


def free_udp_ports(n: int) -> list[int]:
    """``n`` distinct free UDP ports on 127.0.0.1 (bound together while chosen, so they differ)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_udp_port() -> int:
    """One free UDP port on 127.0.0.1."""
    return free_udp_ports(1)[0]


def free_tcp_port() -> int:
    """One free TCP port on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tail(path: pathlib.Path | None, n: int = 15) -> str:
    """The last ``n`` lines of a log file, ``(no log)`` if there is none."""
    try:
        return "\n".join(pathlib.Path(path).read_text(errors="replace").splitlines()[-n:])
    except (OSError, TypeError):
        return "(no log)"


class ProcessExited(RuntimeError):
    """A process that had to keep running exited; the message names it, its code and its log's end."""


@dataclass
class Proc:
    """A started child process. ``log`` holds its stdout and stderr (None: they went elsewhere)."""

    name: str
    popen: subprocess.Popen
    log: pathlib.Path | None = None

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    def alive(self) -> bool:
        return self.popen.poll() is None

    def text(self) -> str:
        """Everything in its log so far ('' without one)."""
        try:
            return self.log.read_text(errors="replace") if self.log is not None else ""
        except OSError:
            return ""

    def tail(self, n: int = 15) -> str:
        return tail(self.log, n)

    def check_alive(self) -> None:
        """Raise :class:`ProcessExited` if it has exited."""
        code = self.popen.poll()
        if code is not None:
            raise ProcessExited(f"{self.name} exited with code {code}; last lines of {self.log}:\n{self.tail()}")

    def signal_group(self, sig: int) -> None:
        """``sig`` to its process group (it and any child it left behind); nothing if gone."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.popen.pid, sig)

    def stop(self, grace_s: float = 10.0, sig: int = signal.SIGTERM) -> int | None:
        """``sig`` (SIGTERM or SIGINT) to its group, SIGKILL if it has not exited after ``grace_s``;
        then SIGKILL to whatever is left in its group. Returns its exit code (negative: a signal)."""
        if self.popen.poll() is None:
            self.signal_group(sig)
            try:
                self.popen.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.signal_group(signal.SIGKILL)
                self.popen.wait()
        self.signal_group(signal.SIGKILL)  # a child it spawned goes too
        return self.popen.returncode

    def kill9(self) -> int | None:
        """SIGKILL now (a crash, as the tests make one), and reap it."""
        self.signal_group(signal.SIGKILL)
        return self.popen.wait()


def _prctl():
    """libc's ``prctl``, resolved in this process (None where there is none, e.g. not Linux)."""
    import ctypes

    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _prctl()
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the process that started it dies, even by SIGKILL
    (Linux ``prctl(PR_SET_PDEATHSIG)``), so a killed demo or test leaves nothing running.
    ``prctl`` is looked up beforehand, in the parent: a forked child of a threaded parent must
    not load libraries (another thread may have held the loader's lock at the fork).

    SIGINT goes back to its default action too: a shell starts background jobs with SIGINT
    ignored, and an ignored signal stays ignored across exec, so a child started from one would
    not see a Ctrl-C (:meth:`Proc.stop` with SIGINT) at all."""
    if _PRCTL is not None:
        _PRCTL(PR_SET_PDEATHSIG, signal.SIGTERM)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(name: str, argv: list[str], log: pathlib.Path | None, *, env: dict | None = None,
          cwd: pathlib.Path = REPO, stdout=None, stderr=None) -> Proc:
    """Start ``argv`` in a new session (its own process group), unbuffered Python output.

    ``log``: stdout and stderr appended to this file; ``stdout`` / ``stderr`` (``subprocess.PIPE``,
    a file) send either elsewhere, and without a log both are inherited unless given. ``env``
    adds to (and overrides) this process's environment.
    """
    full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
    fh = open(log, "ab") if log is not None else None  # noqa: SIM115 (the child holds its own copy)
    try:
        popen = subprocess.Popen(argv, stdin=subprocess.DEVNULL, cwd=cwd, env=full_env,
                                 stdout=stdout if stdout is not None else fh,
                                 stderr=stderr if stderr is not None else (subprocess.STDOUT if fh else None),
                                 start_new_session=True, preexec_fn=_die_with_parent)
    finally:
        if fh is not None:
            fh.close()
    return Proc(name, popen, pathlib.Path(log) if log is not None else None)


@dataclass
class Stack:
    """Processes started in order, each logging to ``LOG_DIR/NAME.log``; stopped newest first.

    With ``pids_file``, every process id is written to it as the process starts (``{name: pid}``),
    so that anyone can check afterwards that none is left running. Processes started with
    ``watch=False`` (a mission that ends by itself) may exit without :meth:`check_alive` raising.
    """

    log_dir: pathlib.Path
    pids_file: pathlib.Path | None = None
    grace_s: float = 10.0
    procs: list[Proc] = field(default_factory=list)
    _watched: set[str] = field(default_factory=set)

    def start(self, name: str, argv: list[str], *, env: dict | None = None, watch: bool = True) -> Proc:
        proc = start(name, argv, self.log_dir / f"{name}.log", env=env)
        self.procs.append(proc)
        if watch:
            self._watched.add(name)
        if self.pids_file is not None:
            known = json.loads(self.pids_file.read_text()) if self.pids_file.exists() else {}
            known[name] = proc.pid
            tmp = self.pids_file.with_name(self.pids_file.name + ".tmp")
            tmp.write_text(json.dumps(known))
            os.replace(tmp, self.pids_file)  # whoever reads it meanwhile sees the old or the new
        return proc

    def get(self, name: str) -> Proc:
        return next(p for p in self.procs if p.name == name)

    def check_alive(self) -> None:
        """Raise :class:`ProcessExited` for the first watched process that has exited."""
        for p in self.procs:
            if p.name in self._watched:
                p.check_alive()

    def stop(self, proc: Proc, forget: bool = False) -> int | None:
        """Stop one process (:meth:`Proc.stop` with this stack's grace); ``forget``: drop it too."""
        code = proc.stop(self.grace_s)
        if forget:
            self.procs.remove(proc)
        return code

    def kill9(self, proc: Proc) -> int | None:
        """SIGKILL one process (a crash) and drop it from the stack."""
        code = proc.kill9()
        self.procs.remove(proc)
        return code

    def stop_all(self) -> dict[str, int | None]:
        """Stop every process, newest first; their exit codes by name."""
        return {proc.name: proc.stop(self.grace_s) for proc in reversed(self.procs)}

    def __enter__(self) -> Stack:
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()


Watched = Stack | Proc | Iterable[Proc] | None


def _check(watch: Watched) -> None:
    if watch is None:
        return
    if isinstance(watch, (Stack, Proc)):
        watch.check_alive()
        return
    for p in watch:
        p.check_alive()


def wait_until(pred: Callable[[], T], timeout_s: float, what: str, *, watch: Watched = None,
               interval_s: float = 0.1, diag: Callable[[], str] | None = None) -> T:
    """Poll ``pred()`` every ``interval_s`` until it returns something true, and return that.

    Before each poll the processes in ``watch`` (a stack, a process or several) are checked:
    one that exited raises :class:`ProcessExited` at once. After ``timeout_s`` (a guard against a
    hang, not a speed requirement: give it room on a loaded machine) raises ``TimeoutError``
    naming ``what``, followed by ``diag()`` when given.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        _check(watch)
        value = pred()
        if value:
            return value
        if time.monotonic() >= deadline:
            break
        time.sleep(interval_s)
    raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}" + (f"\n{diag()}" if diag else ""))
