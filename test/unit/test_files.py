"""``sutton_rl.files``: a user's file is replaced whole or not at all (issue 18, item 1).

Every test checks both halves: what a good write leaves (the new content, the mode, the
link) and what a failed one leaves (the previous content, no temporary file, one line
naming the path, the free bytes and what was being written).
"""

from __future__ import annotations

import errno
import os
import stat
import sys
from pathlib import Path

import pytest

from sutton_rl import files
from sutton_rl.files import WriteFailed, atomic_open, atomic_write_bytes, atomic_write_text, atomic_write_with

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "support"))
from small_disk import small_tmpfs  # noqa: E402


def _leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(files.PART_SUFFIX))


def test_a_write_replaces_the_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "t.txt"
    target.write_text("old")
    atomic_write_text(target, "new text\n", "a test file")
    assert target.read_text() == "new text\n"
    atomic_write_bytes(target, b"\x00\x01", "a test file")
    assert target.read_bytes() == b"\x00\x01"
    atomic_write_with(target, "a test file", lambda fh: fh.write(b"via a function"))
    assert target.read_bytes() == b"via a function"
    assert _leftovers(tmp_path) == []


def test_the_mode_of_an_existing_file_is_kept(tmp_path):
    target = tmp_path / "w.npz"
    target.write_bytes(b"old")
    os.chmod(target, 0o640)
    atomic_write_bytes(target, b"new", "weights")
    assert stat.S_IMODE(target.stat().st_mode) == 0o640
    os.chmod(target, 0o604)
    atomic_write_text(target, "again", "weights")
    assert stat.S_IMODE(target.stat().st_mode) == 0o604


def test_a_new_file_gets_the_umask_mode_not_mkstemp_0600(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write_bytes(tmp_path / "new.bin", b"x", "a test file")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new.bin").stat().st_mode) == 0o640
    assert files._umask() == old  # read without being changed


def test_a_symlink_stays_a_link_and_its_target_is_replaced(tmp_path):
    real = tmp_path / "data" / "results.csv"
    real.parent.mkdir()
    real.write_text("old")
    link = tmp_path / "results.csv"
    link.symlink_to(real)
    atomic_write_text(link, "new", "the sweep's results")
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert real.read_text() == "new"
    assert _leftovers(tmp_path) == [] and _leftovers(real.parent) == []


def test_an_exception_in_the_block_leaves_the_old_file_and_propagates(tmp_path):
    target = tmp_path / "t.txt"
    target.write_text("old")
    with pytest.raises(ZeroDivisionError), atomic_open(target, "a test file", "w") as fh:
        fh.write("half of the new conte")
        1 / 0  # noqa: B018 - the writer fails midway
    assert target.read_text() == "old"
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize("where", ["write", "fsync", "rename"])
def test_an_injected_enospc_leaves_the_old_file_and_says_so_in_one_line(tmp_path, monkeypatch, where):
    target = tmp_path / "weights.npz"
    target.write_bytes(b"the old weights")
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def fail(*a, **k):
        raise full

    if where == "fsync":
        monkeypatch.setattr(files.os, "fsync", fail)
    elif where == "rename":
        monkeypatch.setattr(files.os, "replace", fail)
    with pytest.raises(WriteFailed) as err:
        with atomic_open(target, "weights") as fh:
            fh.write(b"the new weights, partly")
            if where == "write":
                raise full
    msg = str(err.value)
    assert "\n" not in msg and str(target) in msg and "weights" in msg
    assert "No space left on device" in msg and "bytes free" in msg and "unchanged" in msg
    assert err.value.errno == errno.ENOSPC
    assert target.read_bytes() == b"the old weights"
    assert _leftovers(tmp_path) == []


def test_a_missing_directory_is_one_line(tmp_path):
    with pytest.raises(WriteFailed) as err:
        atomic_write_text(tmp_path / "no" / "such" / "summary.txt", "x", "the summary")
    assert "\n" not in str(err.value) and "No such file or directory" in str(err.value)
    assert err.value.errno == errno.ENOENT


def test_a_nested_write_failure_is_not_wrapped_twice(tmp_path):
    inner = WriteFailed("cannot write x to y: No space left on device (0 bytes free); ...")
    with pytest.raises(WriteFailed) as err, atomic_open(tmp_path / "t", "outer"):
        raise inner
    assert err.value is inner


def test_mode_other_than_w_is_refused(tmp_path):
    with pytest.raises(ValueError, match="'a'"), atomic_open(tmp_path / "t", "x", "a"):
        pass


def test_a_real_full_tmpfs_leaves_the_old_file(tmp_path):
    """A 256 KiB tmpfs: 1 MiB does not fit; the old file, its mode and the free space are as before."""
    with small_tmpfs(tmp_path / "disk", 256 * 1024) as disk:
        target = disk / "results.csv"
        target.write_text("cell,mean\na,1\n")
        os.chmod(target, 0o640)
        free_before = files.free_bytes(disk)
        with pytest.raises(WriteFailed) as err:
            atomic_write_bytes(target, b"x" * (1 << 20), "the sweep's results")
        msg = str(err.value)
        assert "\n" not in msg and f"to {target}:" in msg and "No space left on device" in msg
        assert "bytes free" in msg and "the sweep's results" in msg
        assert err.value.errno == errno.ENOSPC
        assert target.read_text() == "cell,mean\na,1\n" and stat.S_IMODE(target.stat().st_mode) == 0o640
        assert _leftovers(disk) == []
        assert files.free_bytes(disk) == free_before  # the temporary file's pages are given back
        atomic_write_text(target, "cell,mean\na,2\n", "the sweep's results")  # what fits is written
        assert target.read_text() == "cell,mean\na,2\n"
