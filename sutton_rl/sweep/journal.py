"""The sweep journal: completed runs appended and fsync'ed, so an interrupted sweep resumes exactly.

The first line is a header (format, sweep name, sutton_rl version, contract version,
recording or not); a journal of another contract version is refused, never resumed.

Every line (format 2) ends in ``"ck"``: the first 16 hex digits of the SHA-256 of the line's
canonical content (the JSON of its other fields, keys sorted, no spaces).  A line that fails
it (a number changed by hand, a flipped bit) is refused naming its line number; a second line
for the same run (cell, fingerprint, run) is refused unless it is identical.  The checksum
catches mistakes and bit rot, not a determined editor (anyone can compute it).

Two ways to open it: :class:`Journal` (the sweep's writer, which holds the folder's lock:
it cuts a torn last line off, upgrades a format-1 journal and appends) and
:func:`read_journal` (any reader: takes no lock, changes nothing, ignores a torn last line).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sutton_rl import __version__, contract
from sutton_rl.files import WriteFailed, atomic_write_text, free_bytes
from sutton_rl.folder_lock import FolderLock
from sutton_rl.sweep.plan import RunOutcome
from sutton_rl.sweep.spec import SweepError

JOURNAL_NAME = "journal.jsonl"
JOURNAL_FORMAT = "sutton_rl-sweep-journal/2"
#: The format before checksums (and before the folder manifest): read, adopted and upgraded.
JOURNAL_FORMAT_1 = "sutton_rl-sweep-journal/1"
#: The program named in the folder lock the journal's writer takes.
LOCK_PROGRAM = "sutton-rl sweep"
CHECK_KEY = "ck"


def checksum(d: dict[str, Any]) -> str:
    """The checksum of a journal line's fields (its own ``ck`` left out)."""
    blob = json.dumps({k: v for k, v in d.items() if k != CHECK_KEY}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _line(d: dict[str, Any]) -> str:
    return json.dumps({**d, CHECK_KEY: checksum(d)}) + "\n"


@dataclass
class JournalContents:
    """What a journal file holds: its header, its runs (each once) and how it ends."""

    path: Path
    header: dict[str, Any] = field(default_factory=dict)
    records: list[RunOutcome] = field(default_factory=list)
    format: int = 2
    torn: int = 0  # a torn last line (0 or 1), not counted in records
    good_end: int = 0  # bytes of whole lines
    needs_newline: bool = False  # the last line is whole but has no newline yet
    duplicates: int = 0  # identical second lines for one run (each run is in records once)
    index: dict[tuple[str, str, int], tuple[str, int]] = field(default_factory=dict)  # run -> (ck, line)

    @property
    def cell_keys(self) -> set[str]:
        """The cells the journal has lines for."""
        return {o.cell for o in self.records}


def _parse(path: Path, data: bytes, recording: bool | None) -> JournalContents:
    out = JournalContents(path)
    lines = data.split(b"\n")
    for n, raw in enumerate(lines):
        last = n == len(lines) - 1
        if last and raw == b"":
            break
        try:
            d = json.loads(raw)
            if not isinstance(d, dict):
                raise ValueError("not an object")
            if n == 0:
                _check_header(path, d, recording, out)
            else:
                o = RunOutcome.from_dict(d)
        except SweepError:
            raise
        except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
            if last:
                out.torn = 1
                break
            raise SweepError(f"{path}: line {n + 1} is not a journal line ({exc}); "
                             "move the file away or start with --fresh") from exc
        if out.format >= 2 and d.get(CHECK_KEY) != checksum(d):
            raise SweepError(f"{path}: line {n + 1} fails its checksum (changed by hand or damaged on disk); "
                             "delete that line to have its run run again, or start with --fresh")
        if n > 0:
            key = (o.cell, o.fingerprint, o.run)
            ck = checksum(d)
            seen = out.index.get(key)
            if seen is None:
                out.index[key] = (ck, n + 1)
                out.records.append(o)
            elif seen[0] == ck:
                out.duplicates += 1
            else:
                raise SweepError(f"{path}: line {n + 1} is a second line for run {o.run} of {o.cell} (first at line "
                                 f"{seen[1]}) with other results; delete the wrong one (a run is deterministic: "
                                 "delete both to have it run again), or start with --fresh")
        out.good_end += len(raw) + (0 if last else 1)
        out.needs_newline = last
    return out


def _check_header(path: Path, d: dict[str, Any], recording: bool | None, out: JournalContents) -> None:
    fmt = d.get("format")
    if fmt not in (JOURNAL_FORMAT, JOURNAL_FORMAT_1):
        raise ValueError(f"header format {fmt!r}")
    out.format = 1 if fmt == JOURNAL_FORMAT_1 else 2
    if out.format >= 2 and d.get(CHECK_KEY) != checksum(d):
        raise SweepError(f"{path}: line 1 (the header) fails its checksum (changed by hand or damaged on disk); "
                         "move the file away or start with --fresh")
    try:
        contract.check_version(d.get(contract.VERSION_KEY), str(path))
    except contract.ContractVersionError as exc:
        raise SweepError(f"{exc}; start with --fresh (or another --out) to run the sweep again") from None
    if recording is not None and bool(d.get("recording")) != recording:
        was = "with" if d.get("recording") else "without"
        raise SweepError(f"{path} was written {was} recording; resume it the same way (--record / --no-record) "
                         "or start with --fresh, so that either every trial is recorded or none is")
    out.header = {k: v for k, v in d.items() if k != CHECK_KEY}


def read_journal(directory: str | Path) -> JournalContents | None:
    """Read ``directory``'s journal without a lock and without changing it (None: there is none).

    A torn last line (a writer killed mid-line, or still writing) is ignored; any other bad
    line raises :class:`SweepError` as :class:`Journal` does.
    """
    path = Path(directory) / JOURNAL_NAME
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise SweepError(f"cannot read {path}: {exc.strerror or exc}") from None
    return _parse(path, data, None)


class Journal:
    """Append-only record of completed runs: one JSON line per run, fsync'ed per batch.

    The writer: it holds the folder's lock (``lock``, or one it takes itself and releases at
    :meth:`close`).  Opening reads what is there: a torn last line (a kill mid-write) is cut
    off; a bad line elsewhere is an error, since it means the file is not a journal we wrote;
    a format-1 journal is rewritten (atomically) in format 2 (:attr:`upgraded`).  A new
    journal's header is written with :func:`sutton_rl.files.atomic_write_text`.
    """

    def __init__(self, directory: str | Path, sweep_name: str, recording: bool = False,
                 lock: FolderLock | None = None) -> None:
        self.directory = Path(directory)
        self.path = self.directory / JOURNAL_NAME
        self.sweep_name = sweep_name
        self.recording = bool(recording)
        self.upgraded = False
        self._fd = -1
        self._own_lock = lock is None
        self._lock = FolderLock(self.directory, LOCK_PROGRAM) if lock is None else lock
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    def _open(self) -> None:
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            data = b""
        c = _parse(self.path, data, self.recording) if data else JournalContents(self.path)
        self.contents = c
        if not c.header:  # a new journal (or a header torn by a kill at its first write)
            header = {"format": JOURNAL_FORMAT, "sweep": self.sweep_name, "version": __version__,
                      contract.VERSION_KEY: contract.CONTRACT_VERSION, "recording": self.recording}
            atomic_write_text(self.path, _line(header), "the sweep journal's header")
        elif c.format == 1:  # adopted: every line (checked as format 1 always was) gets its checksum
            header = {**c.header, "format": JOURNAL_FORMAT}
            text = _line(header) + "".join(_line(o.to_dict()) for o in c.records)
            atomic_write_text(self.path, text, "the sweep journal (upgraded to format 2)")
            self.upgraded = True
        elif c.good_end < len(data):  # the torn last line: only the lock holder cuts it off
            with open(self.path, "r+b") as fh:
                fh.truncate(c.good_end)
                fh.flush()
                os.fsync(fh.fileno())
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        if c.needs_newline and c.format == 2 and not self.upgraded:
            self._write(b"\n")

    @property
    def records(self) -> list[RunOutcome]:
        """The runs the journal held when it was opened (each once)."""
        return self.contents.records

    @property
    def torn(self) -> int:
        """1 when a torn last line was cut off at opening."""
        return self.contents.torn

    def _write(self, data: bytes) -> None:
        """Append ``data`` durably, or leave the file as it was and raise :class:`WriteFailed` (one line)."""
        before = os.fstat(self._fd).st_size
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(self._fd, view):]
            os.fsync(self._fd)
        except OSError as exc:
            try:  # no torn line: cut what part of the batch got out
                os.ftruncate(self._fd, before)
                os.fsync(self._fd)
            except OSError:
                pass
            free = free_bytes(self.directory)
            room = f"{free} bytes free" if free is not None else "free space unknown"
            raise WriteFailed(f"cannot append completed runs to the sweep journal {self.path}: "
                              f"{exc.strerror or exc} ({room}); it holds every run completed before: free space "
                              "and run the same command to resume") from exc

    def append(self, outcomes: Iterable[RunOutcome]) -> None:
        """Write the runs and make them durable before returning.

        A run already journaled with the same results is not written again; with other
        results it is refused (:class:`SweepError`: a run is deterministic).
        """
        if self._fd < 0:
            raise SweepError(f"journal {self.path} is closed")
        lines = []
        index = self.contents.index
        for o in outcomes:
            d = o.to_dict()
            ck = checksum(d)
            key = (o.cell, o.fingerprint, o.run)
            seen = index.get(key)
            if seen is not None:
                if seen[0] != ck:
                    raise SweepError(f"run {o.run} of {o.cell} came back with other results than its journal line "
                                     f"{seen[1]} in {self.path}; not journaled")
                continue
            lines.append(_line(d))
            index[key] = (ck, 0)
        if lines:
            self._write("".join(lines).encode())

    def close(self) -> None:
        """Idempotent."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
        if self._own_lock and self._lock is not None:
            self._lock.close()
            self._lock = None

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
