"""The daemon's side of the adaptation checkpoint: when it is written (every ``checkpoint.interval_s``,
validated and written atomically in an executor thread, never two at once), what is recorded when a
write fails or is refused, and the restore at start. The file's format, validation and atomic write
are companion.daemon.checkpoint; this mixin is part of `companion.daemon.app.Daemon` (it uses its
``cfg``, ``cascade``, ``recorder``, ``event`` and ``eps_initialised``).
"""

from __future__ import annotations

import asyncio
import json
import os

from companion.daemon import checkpoint


class Checkpointing:
    """Checkpoint writes and the restore, for `companion.daemon.app.Daemon`."""

    def init_checkpointing(self) -> None:
        self.last_checkpoint_ns = 0
        self._checkpoint_write: asyncio.Future | None = None
        self._checkpoint_refused = self._checkpoint_failing = False
        self._checkpoint_limits: checkpoint.CheckpointLimits | None = None
        self.checkpoint_write_errors = 0

    def _maybe_checkpoint(self, now_ns: int) -> None:
        if self.cfg.checkpoint_path is None or (now_ns - self.last_checkpoint_ns) * 1e-9 < self.cfg.checkpoint_interval_s:
            return
        if self._checkpoint_write is not None and not self._checkpoint_write.done():
            return  # the previous write (fsync) is still running: never two at once
        self.last_checkpoint_ns = now_ns
        self._checkpoint_write = self.save_checkpoint()

    def checkpoint_limits(self) -> checkpoint.CheckpointLimits:
        """What a checkpoint must satisfy, from this configuration (companion.daemon.checkpoint)."""
        if self._checkpoint_limits is None:
            self._checkpoint_limits = checkpoint.CheckpointLimits.from_config(
                self.cfg.controller, self.cascade.snapshot().centres, self.cfg.failsafe.thrust_max_norm,
                self.cfg.failsafe.tilt_max_deg)
        return self._checkpoint_limits

    def save_checkpoint(self) -> asyncio.Future:
        """Write the adaptation state to ``checkpoint.path`` atomically, validated first, both in an
        executor thread (not in the loop); a state the next start would refuse (outside the limits)
        is not written over a good file. The future's result is None or the exception (recorded)."""
        path, limits = self.cfg.checkpoint_path, self.checkpoint_limits()
        text = json.dumps(self.cascade.snapshot().to_dict())

        def work() -> Exception | None:
            try:
                checkpoint.parse(path, text, limits)
                checkpoint.write_atomic(path, text)
            except Exception as exc:  # noqa: BLE001 - reported by _checkpoint_written, on the loop
                return exc
            return None

        fut = asyncio.get_running_loop().run_in_executor(None, work)
        fut.add_done_callback(self._checkpoint_written)
        return fut

    def _checkpoint_written(self, fut: asyncio.Future) -> None:
        exc = None if fut.cancelled() else fut.result()
        if isinstance(exc, checkpoint.CheckpointError):
            if not self._checkpoint_refused:
                self.event("checkpoint_not_written", f"the state is outside the checkpoint limits: {exc}")
            self._checkpoint_refused = True
            return
        self._checkpoint_refused = False
        if exc is not None:
            self.checkpoint_write_errors += 1
            if not self._checkpoint_failing:
                self.event("checkpoint_write_failed", f"{self.cfg.checkpoint_path}: {type(exc).__name__}: {exc} "
                                                      f"({self.checkpoint_write_errors} failed writes)")
            self._checkpoint_failing = True
        elif self._checkpoint_failing:
            self._checkpoint_failing = False
            self.event("checkpoint_write_ok", f"{self.cfg.checkpoint_path}: written again")

    def restore_checkpoint(self) -> None:
        """Restore a valid checkpoint; a bad one (companion.daemon.checkpoint) is moved aside to
        ``PATH.rejected``, recorded as ``checkpoint_ignored`` and the configured initial state kept."""
        path = self.cfg.checkpoint_path
        if path is None or not os.path.exists(path):
            return
        try:
            state = checkpoint.load(path, self.checkpoint_limits())
            self.cascade.restore(state)
        except (OSError, ValueError) as exc:
            try:
                os.replace(path, f"{path}.rejected")
                kept = f"; moved to {path}.rejected"
            except OSError:
                kept = ""
            self.event("checkpoint_ignored", f"{exc}{kept}; starting from the configured initial state")
            return
        self.eps_initialised = True
        self.recorder.snapshot_requested.set()
        self.event("checkpoint_restored", f"{path}: eps_hat {self.cascade.snapshot().eps_hat.round(4).tolist()}")
