"""A small tmpfs for full-disk tests: ``with small_tmpfs(dir, size) as mnt:``, skipped if not permitted.

Mounting needs root (or CAP_SYS_ADMIN); where the mount is refused the test is skipped with
the reason (the fault-injected tests cover the same code paths).  The mount is undone on
exit, lazily if a file is still open in it.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest


@contextlib.contextmanager
def small_tmpfs(where: Path, size: int) -> Iterator[Path]:
    """A tmpfs of ``size`` bytes mounted on ``where`` (made if missing) for the ``with`` block."""
    where.mkdir(parents=True, exist_ok=True)
    mount, umount = shutil.which("mount"), shutil.which("umount")
    if mount is None or umount is None:
        pytest.skip("no mount(8) on this machine: the small-tmpfs test needs one")
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root: not root here")
    done = subprocess.run([mount, "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True, text=True, timeout=30)
    if done.returncode != 0:
        pytest.skip(f"mount -t tmpfs refused: {(done.stderr or done.stdout).strip()[:200]}")
    try:
        yield where
    finally:
        if subprocess.run([umount, str(where)], capture_output=True, timeout=30).returncode != 0:
            subprocess.run([umount, "-l", str(where)], capture_output=True, timeout=30)


def fill(directory: Path, leave: int = 0) -> Path:
    """Fill the file system of ``directory`` up to ``leave`` free bytes (about); the filler file."""
    filler = directory / "filler"
    with open(filler, "wb") as fh:
        while shutil.disk_usage(directory).free > leave:
            step = max(512, min(65536, shutil.disk_usage(directory).free - leave))
            try:
                fh.write(b"\0" * step)
                fh.flush()
            except OSError:
                break
    return filler
