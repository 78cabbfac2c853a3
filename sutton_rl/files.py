"""A user's file is written atomically: a temporary file beside it, fsync'ed, renamed over it.

The one helper for every file sutton_rl writes for a user (weights, tables, figures, reports,
recovered recordings, a journal's header).  A write that fails (a full disk, a quota, a kill)
leaves the previous file as it was and raises :class:`WriteFailed`, whose message is one line:
the path, the free bytes of its file system and what was being written.

* The target's symlinks are resolved, so a link stays a link and its target is replaced.
* An existing file's permission bits (and, where this user may, its owner and group) are kept;
  a new file gets the umask's (as ``open`` does).
* The directory is fsync'ed after the rename, so the rename itself survives a power cut.
* The temporary file (``.NAME.<random>.part`` beside the target) is removed on any failure.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import stat
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

#: The suffix of a temporary file of :func:`atomic_open` (a crashed writer's leftover is ours).
PART_SUFFIX = ".part"


class WriteFailed(OSError):
    """A file could not be written; the previous file (if any) is unchanged.  One-line message.

    ``errno`` is the cause's (``errno.ENOSPC`` for a full disk); ``str()`` is the line alone.
    """

    @classmethod
    def of(cls, path: str | os.PathLike[str], what: str, exc: BaseException) -> WriteFailed:
        """The failure of writing ``what`` to ``path`` because of ``exc`` (see :func:`describe_failure`)."""
        err = cls(describe_failure(path, what, exc))
        err.errno = getattr(exc, "errno", None)
        return err


def free_bytes(path: str | os.PathLike[str]) -> int | None:
    """Free bytes (for an unprivileged writer) of the file system that holds (or will hold) ``path``, or ``None``."""
    p = Path(path).absolute()
    for candidate in (p, *p.parents):
        try:
            return shutil.disk_usage(candidate).free
        except OSError:
            continue
    return None


def describe_failure(path: str | os.PathLike[str], what: str, exc: BaseException) -> str:
    """The one line of a failed write: path, error, free bytes and what was being written."""
    free = free_bytes(Path(path).parent)
    room = f"{free} bytes free" if free is not None else "free space unknown"
    reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc) or type(exc).__name__
    return f"cannot write {what} to {os.fspath(path)}: {reason} ({room}); the previous file, if any, is unchanged"


def _umask() -> int:
    """The process's umask, read without changing it where Linux says it (``os.umask`` sets it:
    another thread creating a file in that moment would get mode 0666)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    umask = os.umask(0o022)
    os.umask(umask)
    return umask


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return  # not every file system lets a directory be opened; the rename is still atomic
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], what: str, mode: str = "wb", **open_kw: Any) -> Iterator[IO[Any]]:
    """A file object whose content replaces ``path`` only when the ``with`` block ends normally.

    ``mode`` is ``"wb"`` or ``"w"`` (text: pass ``encoding``/``newline``).  On an exception in
    the block, or a failed flush, fsync or rename, the temporary file is removed, ``path`` is
    untouched and :class:`WriteFailed` (one line, see :func:`describe_failure`) is raised from
    an :class:`OSError`; other exceptions of the block propagate unchanged.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_open: mode {mode!r} (allowed: 'wb', 'w')")
    target = Path(os.path.realpath(os.fspath(path)))
    directory = target.parent
    try:
        old: os.stat_result | None = os.stat(target)
    except FileNotFoundError:
        old = None
    except OSError as exc:
        raise WriteFailed.of(target, what, exc) from exc
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=PART_SUFFIX, dir=directory)
    except OSError as exc:
        raise WriteFailed.of(target, what, exc) from exc
    tmp = Path(tmp_name)
    try:
        if old is not None:
            if (old.st_uid, old.st_gid) != (os.geteuid(), os.getegid()):
                with contextlib.suppress(OSError):  # only root (or the group's member) may: best effort
                    os.fchown(fd, old.st_uid, old.st_gid)
            os.chmod(fd, stat.S_IMODE(old.st_mode))
        else:  # mkstemp makes 0600: give a new file what open() would (0666 less the umask)
            os.chmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, mode, **open_kw) as fh:
            fd = -1
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except OSError as exc:
        _discard(tmp, fd)
        if isinstance(exc, WriteFailed):  # a nested write's own line says it already
            raise
        raise WriteFailed.of(target, what, exc) from exc
    except BaseException:
        _discard(tmp, fd)
        raise
    _fsync_dir(directory)


def _discard(tmp: Path, fd: int) -> None:
    if fd >= 0:
        with contextlib.suppress(OSError):
            os.close(fd)
    with contextlib.suppress(OSError):
        tmp.unlink()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, what: str) -> None:
    """Replace ``path`` with ``data`` atomically (see :func:`atomic_open`)."""
    with atomic_open(path, what, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str | os.PathLike[str], text: str, what: str, newline: str | None = None) -> None:
    """Replace ``path`` with ``text`` (UTF-8) atomically (see :func:`atomic_open`)."""
    with atomic_open(path, what, "w", encoding="utf-8", newline=newline) as fh:
        fh.write(text)


def atomic_write_with(path: str | os.PathLike[str], what: str, write: Callable[[IO[bytes]], object]) -> None:
    """Replace ``path`` with what ``write(binary_file)`` writes, atomically (e.g. ``np.savez``)."""
    with atomic_open(path, what, "wb") as fh:
        write(fh)
