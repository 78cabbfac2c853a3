"""Child processes of ours: start one in its own session with a log file, end it by its PID.

The one place the package (graph mode's spawned pairs, the demo) and the tests start and
stop node processes.  Standard library only, so it sits below every layer that uses it.

* :func:`start` runs a command in a new session (``start_new_session``), so the child and
  whatever it starts form one process group that :meth:`Child.stop` signals as a whole,
  and a Ctrl-C in our terminal does not reach it behind our back.  Its stdout and stderr
  go to a log file (a path; ``os.devnull`` discards them; ``None``: an anonymous temporary
  file that :meth:`Child.output` reads back).
* :meth:`Child.stop` ends it the way a node expects to be ended: SIGINT (its clean
  shutdown), ``grace`` seconds, then SIGKILL.  Idempotent: a second call, or a call after
  the child exited by itself, only returns the exit status.  :func:`stop_all` signals every
  child first and then waits for all of them against one deadline, so ending N children
  takes one grace period, not N.

Only the process group of a child we started is ever signalled, by its PID.

**Children that cannot outlive us.**  ``start(..., die_with_parent=True)`` asks the kernel
(Linux ``prctl(PR_SET_PDEATHSIG)``, set in the child between fork and exec) to send the
child SIGTERM (a node's clean shutdown) the moment its parent dies, however it dies
(SIGKILL included), and a child whose parent is already gone by then ends at once.  The
signal follows the *thread* that started the child: start such children from a thread
that lives as long as they should (graph mode starts its pairs from the sweep's own
thread).  On other systems the option does nothing (:data:`PARENT_DEATH_SIGNAL` is None);
pairs on other hosts are not our children at all (graph mode's lease covers them).
``pass_fds`` hands the child open files of ours (a lock: the demo's domain lock is shared
by its children, so it is released only when the last of them has exited, not when the
demo is SIGKILLed, :mod:`sutton_rl.ros.domain`).

**Ending in order when we are signalled.**  :class:`StopSignals` turns the first SIGINT,
SIGTERM or SIGHUP into :class:`Stopped` (a ``KeyboardInterrupt``) in the main thread, so
``finally`` blocks stop the children by PID instead of the default action ending us
(SIGTERM, SIGHUP) with the children left to the parent-death signal alone; later signals
change nothing, and :meth:`StopSignals.held` puts off the first one until
a block (the ordered stop itself) is over.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import IO, Any

#: Seconds a child gets between SIGINT and SIGKILL unless the caller says otherwise.
DEFAULT_GRACE_S = 5.0

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _libc_prctl() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


# Resolved once, in the parent: the hook that runs in the forked child only calls it.
_PRCTL = _libc_prctl()
#: The signal a ``die_with_parent`` child gets when its parent dies (None: not supported here).
PARENT_DEATH_SIGNAL: int | None = signal.SIGTERM if _PRCTL is not None else None


def _parent_death_hook() -> Callable[[], None] | None:
    """A ``preexec_fn`` that ties the child's life to this process (see the module docstring)."""
    prctl, sig = _PRCTL, PARENT_DEATH_SIGNAL
    if prctl is None or sig is None:
        return None
    parent = os.getpid()

    def hook() -> None:
        prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the request was in place
            os.kill(os.getpid(), sig)

    return hook


class Child:
    """A process started by :func:`start`; use it as a context manager or call :meth:`stop`."""

    def __init__(self, cmd: Sequence[str], log: str | Path | None = None, *, env: Mapping[str, str] | None = None,
                 cwd: str | Path | None = None, die_with_parent: bool = False, pass_fds: Sequence[int] = ()) -> None:
        """Start ``cmd`` in a new session, its output to ``log`` (see the module docstring).

        ``die_with_parent``: the child gets :data:`PARENT_DEATH_SIGNAL` when this process dies.
        ``pass_fds``: file descriptors of ours the child inherits (as ``subprocess.Popen``'s).
        """
        self.cmd = [str(c) for c in cmd]
        self.log_path = None if log is None else Path(log)
        if self.log_path is not None and str(self.log_path) != os.devnull:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log: IO[bytes] = (tempfile.TemporaryFile() if self.log_path is None  # noqa: SIM115 - closed by stop()
                                else open(self.log_path, "w+b"))  # noqa: SIM115 - closed by stop(); readable: output()
        try:
            self.proc = subprocess.Popen(self.cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, start_new_session=True,
                                         env=None if env is None else dict(env), cwd=cwd,
                                         pass_fds=tuple(pass_fds),
                                         preexec_fn=_parent_death_hook() if die_with_parent else None)
        except BaseException:
            self._log.close()
            raise
        self._output: str | None = None
        #: ``time.monotonic()`` when it was started.
        self.started = time.monotonic()

    @property
    def pid(self) -> int:
        """The child's PID (also its process group id: it leads its own session)."""
        return self.proc.pid

    @property
    def returncode(self) -> int | None:
        """The exit status once it ended (negative: killed by that signal), else None."""
        return self.proc.returncode

    def poll(self) -> int | None:
        """The exit status if the child has ended, else None (does not wait)."""
        return self.proc.poll()

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the child to end; ``subprocess.TimeoutExpired`` after ``timeout`` s."""
        return self.proc.wait(timeout=timeout)

    def send(self, sig: int) -> bool:
        """Send ``sig`` to the child's process group; False if it has already ended."""
        if self.proc.poll() is not None:
            return False
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:  # ended between the poll and the kill
            return False
        return True

    def stop(self, grace: float = DEFAULT_GRACE_S, sig: int = signal.SIGINT) -> int:
        """End the child: ``sig``, up to ``grace`` s, then SIGKILL; return its exit status (idempotent)."""
        stop_all([self], grace=grace, sig=sig)
        return self.proc.returncode  # type: ignore[return-value]  # set: stop_all waited

    def close(self) -> None:
        """Same as :meth:`stop` with the defaults (for ``contextlib.closing``)."""
        self.stop()

    def output(self) -> str:
        """What the child wrote so far (all of it once stopped); '' when discarded to ``os.devnull``."""
        if self._output is not None:
            return self._output
        if self.log_path is not None and str(self.log_path) == os.devnull:
            return ""
        if self._log.closed:
            return self.log_path.read_text(errors="replace") if self.log_path is not None else ""
        fd = self._log.fileno()
        return os.pread(fd, os.fstat(fd).st_size, 0).decode(errors="replace")

    def _finish(self) -> None:
        if not self._log.closed:
            if self.log_path is None:
                self._output = self.output()  # an anonymous file is gone once closed: keep its text
            self._log.close()

    def __enter__(self) -> Child:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __repr__(self) -> str:
        state = "running" if self.proc.returncode is None else f"exited {self.proc.returncode}"
        return f"Child(pid={self.pid}, {state}, {' '.join(self.cmd[:3])}...)"


def start(cmd: Sequence[str], log: str | Path | None = None, *, env: Mapping[str, str] | None = None,
          cwd: str | Path | None = None, die_with_parent: bool = False, pass_fds: Sequence[int] = ()) -> Child:
    """Start ``cmd`` as a :class:`Child` (own session, output to ``log``; the options: see the module docstring)."""
    return Child(cmd, log, env=env, cwd=cwd, die_with_parent=die_with_parent, pass_fds=pass_fds)


def stop_all(children: Iterable[Child], grace: float = DEFAULT_GRACE_S, sig: int = signal.SIGINT) -> list[int]:
    """Send ``sig`` to every live child, wait up to ``grace`` s for all, SIGKILL the rest.

    Returns the exit statuses in the order given; closes the log files.  Idempotent.
    """
    kids = list(children)
    for c in kids:
        c.send(sig)
    end = time.monotonic() + grace
    for c in kids:
        try:
            c.proc.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            c.send(signal.SIGKILL)
            c.proc.wait()
    for c in kids:
        c._finish()
    return [c.proc.returncode for c in kids]  # type: ignore[misc]  # all waited for


class Stopped(KeyboardInterrupt):
    """The stop signal :class:`StopSignals` turned into an exception (``signum``; ``name``: ``SIGTERM``)."""

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        self.name = signal.Signals(self.signum).name
        super().__init__(self.name)

    @property
    def exit_status(self) -> int:
        """The shell's status for a program ended by this signal: 128 + its number (130 for SIGINT)."""
        return 128 + self.signum


class StopSignals:
    """SIGINT, SIGTERM and SIGHUP as :class:`Stopped` in the main thread, for the lifetime of a ``with`` block.

    The first signal raises (at once, or when the outermost :meth:`held` block ends); later
    ones change nothing, so a second Ctrl-C cannot cut the ordered stop short.  Outside the
    main thread nothing is installed.  The previous handlers are put back at the end.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        #: The first signal that came (None: none yet).
        self.signum: int | None = None
        self._raised = False
        self._held = 0
        self._previous: dict[int, Any] = {}

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        """The handler: remember the first signal and raise it unless held (later ones change nothing)."""
        if self.signum is None:
            self.signum = signum
            if not self._held:
                self._raised = True
                raise Stopped(signum)

    @contextmanager
    def held(self) -> Iterator[None]:
        """A block the first signal does not interrupt: it is raised when the block ends instead."""
        self._held += 1
        try:
            yield
        finally:
            self._held -= 1
            if not self._held and self.signum is not None and not self._raised:
                self._raised = True
                raise Stopped(self.signum)

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()
