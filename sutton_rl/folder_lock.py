"""One writer per output folder: an exclusive ``flock`` on a lock file inside it, naming its holder.

A sweep's ``--out`` (and the demo's folder) is written by one program at a time: two managers
on one folder would both append to its journal and overwrite each other's results.  The
writer takes :class:`FolderLock` before it changes anything there; a second writer is refused
in one line naming the holder's PID and host (:class:`FolderBusy`).  Readers (``sutton-rl
analyze``, a viewer) never take it.

The lock is the kernel's (``flock`` on ``sutton_rl.lock``): it is released however the holder
ends, even by SIGKILL, so a stale lock file never blocks anyone; the file's content (PID, host,
program) only says who holds it.  The file is left in place when the lock is released
(removing it would let a third writer lock a new file while a second still holds the old one).
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
from pathlib import Path
from typing import IO, TypeVar

from sutton_rl.files import WriteFailed, describe_failure

#: The lock file inside a locked folder.
LOCK_NAME = "sutton_rl.lock"


class FolderBusy(RuntimeError):
    """Another process holds the folder's lock (one-line message naming its PID and host)."""


_L = TypeVar("_L", bound="HeldLock")


class HeldLock:
    """An flock held on an open file until :meth:`close` (idempotent) or the process ends.

    The one holder of the project's lock files (a folder's, :class:`FolderLock`; a ROS
    domain's, :class:`sutton_rl.ros.domain.DomainLock`); ``_fh`` is the open file, ``_what``
    what it locks, for the message of :meth:`fileno` once released.
    """

    _fh: IO[str] | None
    _what: str

    def fileno(self) -> int:
        """The lock file's descriptor: a child that inherits it holds the lock with us (until it exits)."""
        if self._fh is None:
            raise ValueError(f"the lock on {self._what} is released")
        return self._fh.fileno()

    @property
    def held(self) -> bool:
        """True until :meth:`close`."""
        return self._fh is not None

    def close(self) -> None:
        """Release the lock (idempotent; the kernel releases it anyway when the process ends)."""
        fh, self._fh = self._fh, None
        if fh is not None:
            fh.close()

    def __enter__(self: _L) -> _L:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FolderLock(HeldLock):
    """An exclusive lock on ``directory`` (created if missing), held until :meth:`close` or the process ends."""

    def __init__(self, directory: str | os.PathLike[str], program: str) -> None:
        self.directory = Path(directory)
        self.path = self.directory / LOCK_NAME
        self.program = program
        try:  # a read-only or unwritable folder: one line, as a busy one
            self.directory.mkdir(parents=True, exist_ok=True)
            fh: IO[str] = open(self.path, "a+", encoding="utf-8")  # noqa: SIM115 - held open: the lock lives with it
        except OSError as exc:
            raise FolderBusy(describe_failure(self.path, "the folder's lock file", exc)) from None
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            fh.seek(0)
            holder = _describe(fh.read())
            fh.close()
            if exc.errno in (11, 13):  # EAGAIN / EACCES: another process holds it
                raise FolderBusy(f"{self.directory} is in use by {holder} (lock {self.path}); wait for it to end "
                                 "or use another output folder") from None
            raise FolderBusy(f"cannot lock {self.path}: {exc.strerror or exc}") from None
        try:
            fh.seek(0)
            fh.truncate()
            fh.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "program": program}) + "\n")
            fh.flush()
        except OSError as exc:  # e.g. a full disk: the lock is held, but it could not say by whom
            fh.close()
            raise WriteFailed(describe_failure(self.path, "the folder's lock file", exc)) from None
        self._fh = fh
        self._what = str(self.directory)


def _describe(text: str) -> str:
    try:
        d = json.loads(text)
        return f"{d.get('program', 'a sutton_rl program')} (PID {d['pid']} on host {d['host']})"
    except (ValueError, KeyError, TypeError):
        return "another process (PID and host not written yet)"
