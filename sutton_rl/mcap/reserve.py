"""Disk space held back for a recording's closing records, so a full disk still closes the file.

A recording's summary (schemas, channels, statistics, chunk and metadata indexes), its
``rosbag2`` record and its footer are written at close, after the data.  If the disk fills
while trials are being written, there may be no room left for them, and the file is then one
that stock readers open only after ``sutton-rl recover``.  So :class:`~sutton_rl.mcap.
recording.Recording` keeps a *reserve*: a hidden file ``.<name>.mcap.reserve`` beside the
recording, allocated (``posix_fallocate``, or zeros written where the file system cannot
allocate) to at least the bytes closing would write now, grown before each chunk is written
(each chunk adds an index entry) and released, its blocks freed, just before the closing
records are written.  A chunk that cannot be written whole, or whose reserve cannot be grown,
is not in the file (it is cut back to the last whole chunk); closing then fits in what the
reserve gives back.

Limits (docs/RECORDING.md): a file system that allocates nothing for zeros it is given
(compression, deduplication, copy-on-write snapshots) or another writer that takes the
freed blocks first defeats the reserve; a recorder killed (SIGKILL) leaves its reserve file,
which may be deleted.
"""

from __future__ import annotations

import contextlib
import errno
import os
from pathlib import Path

#: The reserve grows in steps of this many bytes (a grow is one system call per this many
#: bytes of index, about a hundred trials, not one per trial).
RESERVE_STEP = 16 * 1024
#: The suffix of a reserve file (beside ``.<name>.mcap``).
RESERVE_SUFFIX = ".reserve"

#: errno values of a file system that cannot allocate (then zeros are written instead).
_NO_FALLOCATE = {errno.EOPNOTSUPP, errno.ENOTSUP, errno.EINVAL, errno.ENOSYS}


def reserve_path(recording: Path) -> Path:
    """The reserve file of ``recording`` (hidden, beside it)."""
    return recording.with_name(f".{recording.name}{RESERVE_SUFFIX}")


class SpaceReserve:
    """Bytes held on the disk of ``recording`` until :meth:`release`; :meth:`release` is idempotent.

    ``OSError`` from the constructor or :meth:`ensure` (``ENOSPC`` when the disk cannot
    hold the reserve); :meth:`release` never raises.
    """

    def __init__(self, recording: Path) -> None:
        self.path = reserve_path(recording)
        self.bytes = 0
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0),
                                       0o600)

    def ensure(self, needed: int) -> None:
        """Hold at least ``needed`` bytes (rounded up to :data:`RESERVE_STEP`, one step ahead)."""
        if self._fd is None or needed <= self.bytes:
            return
        size = (needed // RESERVE_STEP + 2) * RESERVE_STEP
        try:
            os.posix_fallocate(self._fd, 0, size)
        except OSError as exc:
            if exc.errno not in _NO_FALLOCATE:
                raise
            self._write_zeros(size)
        self.bytes = size

    def _write_zeros(self, size: int) -> None:
        assert self._fd is not None
        block = bytes(RESERVE_STEP)
        at = self.bytes
        while at < size:
            at += os.pwrite(self._fd, block[: size - at], at)

    def release(self) -> None:
        """Free the reserved blocks (truncate, close, delete the file)."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)  # the blocks are free now, even if unlinking fails
        with contextlib.suppress(OSError):
            os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        self.bytes = 0
