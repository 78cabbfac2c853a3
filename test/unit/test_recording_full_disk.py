"""A recording whose disk fills still closes a valid, indexed MCAP file (issue 18, item 6).

Space for the closing records is held in a reserve file (:mod:`sutton_rl.mcap.reserve`), a
chunk that does not fit whole is cut off, and at close the file gets its summary and footer:
the mcap library's indexed reader and rosbags open it without ``sutton-rl recover``, it holds
exactly the whole trials written before the disk filled, and one line names the trials not
written.  Once with a simulated disk (a byte count shared by the file and its reserve), once
on a real 512 KiB tmpfs (skipped where mounting is not permitted).
"""

from __future__ import annotations

import errno
import os
import sys
from pathlib import Path

import numpy as np
from mcap.reader import SeekingReader
from rosbags.highlevel import AnyReader

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "support"))
from recordings import _rows  # noqa: E402
from small_disk import fill, small_tmpfs  # noqa: E402

from sutton_rl.mcap.recording import Recording  # noqa: E402
from sutton_rl.mcap.reserve import RESERVE_STEP, reserve_path  # noqa: E402
from sutton_rl.mcap.writer import MAGIC  # noqa: E402

ENOSPC = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


class _Disk:
    """Free bytes shared by a recording's file and its reserve."""

    def __init__(self, free: int) -> None:
        self.free = free


class _File:
    """A file on :class:`_Disk`: a write takes what fits (a short write), then fails with ENOSPC."""

    def __init__(self, fh, disk: _Disk) -> None:
        self._fh, self._disk = fh, disk

    def write(self, data) -> int:
        n = min(len(data), self._disk.free)
        if n == 0:
            raise ENOSPC
        self._disk.free -= n
        return self._fh.write(bytes(data[:n]))

    def truncate(self, pos: int) -> int:
        size = self._fh.seek(0, os.SEEK_END)
        self._disk.free += max(0, size - pos)
        return self._fh.truncate(pos)

    def seek(self, pos: int, whence: int = os.SEEK_SET) -> int:
        return self._fh.seek(pos, whence)

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


class _Reserve:
    def __init__(self, disk: _Disk) -> None:
        self._disk, self.bytes = disk, 0

    def ensure(self, needed: int) -> None:
        if needed <= self.bytes:
            return
        size = (needed // RESERVE_STEP + 2) * RESERVE_STEP
        if size - self.bytes > self._disk.free:
            raise ENOSPC
        self._disk.free -= size - self.bytes
        self.bytes = size

    def release(self) -> None:
        self._disk.free += self.bytes
        self.bytes = 0


def _check_closed(path: Path, first_lost: int) -> list[int]:
    """The file is a closed, indexed MCAP; returns the trials its summaries hold."""
    data = path.read_bytes()
    assert data.endswith(MAGIC)
    with open(path, "rb") as fh:
        reader = SeekingReader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None and summary.chunk_indexes
        n_summaries = sum(1 for _ in reader.iter_messages(topics=["/trial_summary"]))
        count = summary.statistics.message_count
        names = {m.name for m in reader.iter_metadata()}
    assert {"sutton_rl", "rosbag2"} <= names
    assert count == 2 * n_summaries  # the statistics count what the file holds: summary + trajectory
    with AnyReader([path]) as bag:  # rosbags opens it as a bag, no recover needed
        got = [int(bag.deserialize(raw, conn.msgtype).data[1])
               for conn, _, raw in bag.messages(connections=[c for c in bag.connections
                                                             if c.topic == "/trial_summary"])]
    assert got == list(range(first_lost))
    return got


def test_a_simulated_full_disk_closes_an_indexed_file_of_the_whole_trials(tmp_path):
    disk = _Disk(60_000)

    class Small(Recording):
        def _open_stream(self, path):
            return _File(super()._open_stream(path), disk)

        def _new_reserve(self, path):
            return _Reserve(disk)

    warned: list[str] = []
    rng = np.random.default_rng(4)
    rec = Small(tmp_path, "full", {}, warn=warned.append)
    ok = [rec.write_trial(0, k, 100, -100.0, 1, _rows(rng, 100)) for k in range(40)]
    rec.close()
    rec.close()  # idempotent
    first_lost = ok.index(False)
    assert first_lost > 0 and not any(ok[first_lost:])
    assert rec.failed is not None and "No space left" in rec.failed
    assert rec.lost_trials == [(0, k) for k in range(first_lost, 40)]
    assert len(warned) == 2, warned
    assert "recording stopped" in warned[0] and "No space left on device" in warned[0] and "bytes free" in warned[0]
    assert warned[1] == (f"recording {rec.path}: {40 - first_lost} trials not written "
                         f"({rec.failed}): run 0 trials {first_lost}-39")
    _check_closed(rec.path, first_lost)


def test_a_trial_whose_chunk_is_cut_off_is_named(tmp_path):
    """Graph mode: a trial summary is accepted, its trajectory's chunk does not fit: the trial is lost."""
    disk = _Disk(10**9)

    class Small(Recording):
        def _open_stream(self, path):
            return _File(super()._open_stream(path), disk)

        def _new_reserve(self, path):
            return _Reserve(disk)

    warned: list[str] = []
    rec = Small(tmp_path, "graph", {}, warn=warned.append)
    rng = np.random.default_rng(5)
    assert rec.write_trial(0, 0, 50, -50.0, 1, _rows(rng, 50))
    from sutton_rl import contract
    from sutton_rl.core import records

    summary = contract.encode_multiarray(records.summary_array(0, 1, 50, -50.0, 1))
    assert rec.write_raw("/trial_summary", contract.TOPICS["trial_summary"].type, summary, 10, trial=(0, 1))
    disk.free = 0  # the disk fills before the trial's chunk is written
    assert not rec.write_raw("/trial_summary", contract.TOPICS["trial_summary"].type, summary, 11, end_chunk=True)
    rec.close()
    assert rec.lost_trials == [(0, 1)]
    assert warned[-1].endswith("run 0 trials 1")
    _check_closed(rec.path, 1)


def test_a_real_full_tmpfs_closes_an_indexed_file_and_names_the_lost_trials(tmp_path):
    with small_tmpfs(tmp_path / "disk", 512 * 1024) as disk:
        warned: list[str] = []
        rng = np.random.default_rng(6)
        rec = Recording(disk / "rec", "full", {}, min_free_bytes=0, warn=warned.append, compression="none")
        assert reserve_path(rec.path).exists()
        fill(disk, leave=120_000)  # another writer takes the disk: some trials still fit
        ok = [rec.write_trial(0, k, 200, -200.0, 1, _rows(rng, 200)) for k in range(60)]
        rec.close()
        first_lost = ok.index(False)
        assert first_lost > 0 and not any(ok[first_lost:]), ok
        assert not reserve_path(rec.path).exists()
        assert rec.lost_trials == [(0, k) for k in range(first_lost, 60)]
        assert "No space left on device" in warned[0] and "bytes free" in warned[0], warned
        assert warned[-1].endswith(f"run 0 trials {first_lost}-59"), warned
        _check_closed(rec.path, first_lost)
