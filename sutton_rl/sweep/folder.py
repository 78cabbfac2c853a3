"""A sweep's output folder: the manifest of the files the sweep wrote, and which recordings are whose.

``--out`` may hold files that are not the sweep's (a user's notes, another tool's MCAP).  The
sweep writes ``manifest.json`` (atomically, :mod:`sutton_rl.files`) naming every file it wrote
and the cells of its plan; then

* ``--fresh`` removes only those files (:meth:`SweepFolder.fresh`); any other file is left;
* a file that is not the sweep's where the sweep would write an output (``results.csv``, a
  recording of one of its cells...) is refused in one line, never overwritten
  (:meth:`SweepFolder.check_outputs`);
* the recordings of cells not in the plan (a grid changed) are moved from ``recordings/`` to
  ``stale/`` (:meth:`SweepFolder.tidy_recordings`), so the folder's recordings are the plan's;
* a reader (``sutton-rl analyze``) of a sweep folder reads the recordings of the cells its
  journal lists and names every other file it leaves out (:func:`folder_recordings`).

A folder written before the manifest (journal format 1) is adopted: the project's own file
names count as the sweep's (:data:`OWN_FILES`, ``recordings/*`` as the recorder names them,
the sweep's figures, ``graph_logs/*``), and the manifest is written.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from pathlib import Path

from sutton_rl.files import atomic_write_text
from sutton_rl.folder_lock import LOCK_NAME
from sutton_rl.mcap.recording import sanitize_label
from sutton_rl.sweep.journal import JOURNAL_NAME, read_journal
from sutton_rl.sweep.spec import SweepError

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "sutton_rl-sweep-manifest/1"
RECORDINGS = "recordings"
STALE = "stale"
#: Files the sweep writes at the top of its folder (with the manifest and the lock file).
OWN_FILES = (JOURNAL_NAME, "results.csv", "best_alpha.csv", "results.json", "sweep.yaml")
#: A recording's file name as :class:`~sutton_rl.mcap.recording.Recording` makes it: label, UTC stamp, PID.
_RECORDING = re.compile(r"(?P<label>.+)_\d{8}T\d{6}_\d+(\.\d+)?\.mcap")
#: The sweep's figures (:mod:`sutton_rl.results.plots`), for adopting a format-1 folder.
_FIGURE = re.compile(r"(sweep_.+|best_alpha)\.(png|svg|csv)")


class FolderError(SweepError):
    """A file in the sweep's folder that is not the sweep's would be overwritten (one line)."""


def recording_label(name: str) -> tuple[str, ...]:
    """The labels a recording file name can stand for (a ``-N`` second session of one label, or not)."""
    m = _RECORDING.fullmatch(name)
    if m is None:
        return ()
    label = m["label"]
    bare = re.sub(r"-\d+$", "", label)
    return (label,) if bare == label else (label, bare)


def _of(name: str, labels: set[str]) -> bool:
    return any(lab in labels for lab in recording_label(name))


class SweepFolder:
    """The manifest of one sweep folder, read (or adopted) at opening; the caller holds the folder's lock."""

    def __init__(self, out: str | Path, sweep_name: str) -> None:
        self.out = Path(out)
        self.path = self.out / MANIFEST_NAME
        self.sweep_name = sweep_name
        self.adopted = False
        self.had_journal = (self.out / JOURNAL_NAME).exists()
        self.files: set[str] = set()
        self.cells: list[str] = []
        if self.path.exists():
            try:
                d = json.loads(self.path.read_text(encoding="utf-8"))
                if not isinstance(d, dict) or d.get("format") != MANIFEST_FORMAT:
                    raise ValueError(f"format {d.get('format') if isinstance(d, dict) else d!r}")
                self.files = {str(f) for f in d["files"]}
                self.cells = [str(c) for c in d.get("cells", [])]
            except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
                raise SweepError(f"{self.path} is not a sweep manifest ({exc}); move it away or use another "
                                 "--out") from None
        elif self.had_journal:
            self._adopt()
        self.files |= {MANIFEST_NAME, LOCK_NAME}

    def _adopt(self) -> None:
        """A folder of journal format 1 (no manifest): the project's own file names are the sweep's."""
        self.adopted = True
        found = [n for n in OWN_FILES if (self.out / n).is_file()]
        for sub, pattern in ((RECORDINGS, _RECORDING), (STALE, _RECORDING), ("figures", _FIGURE)):
            d = self.out / sub
            if d.is_dir():
                found += [f"{sub}/{p.name}" for p in sorted(d.iterdir()) if p.is_file() and pattern.fullmatch(p.name)]
        logs = self.out / "graph_logs"
        if logs.is_dir():
            found += [f"graph_logs/{p.name}" for p in sorted(logs.iterdir()) if p.is_file()]
        self.files |= set(found)

    def owns(self, rel: str) -> bool:
        """True when the manifest names ``rel`` (a path relative to the folder)."""
        return rel in self.files

    def save(self) -> None:
        """Write the manifest (atomically)."""
        doc = {"format": MANIFEST_FORMAT, "sweep": self.sweep_name, "cells": self.cells,
               "files": sorted(self.files)}
        atomic_write_text(self.path, json.dumps(doc, indent=1) + "\n", "the sweep's manifest")

    def claim(self, rels: Iterable[str]) -> None:
        """Add files the sweep writes (or wrote) to the manifest, and save it."""
        new = set(rels) - self.files
        if new:
            self.files |= new
            self.save()

    def fresh(self) -> tuple[int, list[str]]:
        """Remove every file the manifest names (the lock file and the manifest stay); what was removed, what kept."""
        removed = 0
        for rel in sorted(self.files - {MANIFEST_NAME, LOCK_NAME}):
            p = self.out / rel
            if p.is_file() or p.is_symlink():
                p.unlink()
                removed += 1
        self.files = {MANIFEST_NAME, LOCK_NAME}
        self.had_journal = False
        self.save()
        kept = sorted(str(p.relative_to(self.out)) for p in self.out.rglob("*")
                      if p.is_file() and str(p.relative_to(self.out)) not in self.files)
        return removed, kept

    def check_outputs(self, cell_keys: Iterable[str], recording: bool) -> None:
        """Refuse (:class:`FolderError`) a file not the sweep's where the sweep writes its outputs.

        In a folder that held this sweep's journal, the recordings of its cells that the
        manifest does not list are an interrupted attempt's (recorded before the cell was
        journaled) and are claimed; in a new folder they are someone else's.
        """
        for name in OWN_FILES:
            if (self.out / name).exists() and not self.owns(name):
                raise FolderError(f"{self.out / name} is in the way: not a file this sweep wrote (its manifest "
                                  "does not list it); move it away or use another --out (nothing was changed)")
        rec = self.out / RECORDINGS
        if not (recording and rec.is_dir()):
            return
        labels = {sanitize_label(k) for k in cell_keys}
        ours = []
        for p in sorted(rec.iterdir()):
            rel = f"{RECORDINGS}/{p.name}"
            if not p.is_file() or self.owns(rel) or not _of(p.name, labels):
                continue
            if not self.had_journal:
                raise FolderError(f"{p} is in the way: a recording of one of this sweep's cells that the sweep did "
                                  "not write (its manifest does not list it); move it away or use another --out "
                                  "(nothing was changed)")
            ours.append(rel)
        self.claim(ours)

    def tidy_recordings(self, cell_keys: Iterable[str], journal_keys: Iterable[str]) -> list[str]:
        """Move the sweep's recordings of cells not in ``cell_keys`` to ``stale/``; the names moved.

        The sweep's recordings: those the manifest lists, and those named for a cell the
        journal has lines for (recorded before the manifest was updated).  Other files stay.
        """
        rec = self.out / RECORDINGS
        if not rec.is_dir():
            return []
        plan = {sanitize_label(k) for k in cell_keys}
        journaled = {sanitize_label(k) for k in journal_keys}
        moved = []
        for p in sorted(rec.iterdir()):
            rel = f"{RECORDINGS}/{p.name}"
            if not p.is_file() or _of(p.name, plan) or not (self.owns(rel) or _of(p.name, journaled)):
                continue
            stale = self.out / STALE
            stale.mkdir(exist_ok=True)
            target, k = stale / p.name, 1
            while target.exists():
                target, k = stale / f"{p.name[:-len('.mcap')]}~{k}.mcap", k + 1
            p.rename(target)
            self.files.discard(rel)
            self.files.add(f"{STALE}/{target.name}")
            moved.append(p.name)
        if moved:
            self.save()
        return moved

    def set_cells(self, cell_keys: Iterable[str]) -> None:
        """Record the cells of the plan (what a reader of the folder reads) and save the manifest."""
        self.cells = list(cell_keys)
        self.save()

    def claim_recordings(self, cell_keys: Iterable[str]) -> None:
        """Claim the recordings of ``cell_keys`` in ``recordings/`` (written by the sweep's backend)."""
        rec = self.out / RECORDINGS
        if rec.is_dir():
            labels = {sanitize_label(k) for k in cell_keys}
            self.claim(f"{RECORDINGS}/{p.name}" for p in rec.iterdir() if p.is_file() and _of(p.name, labels))

    def claim_logs(self) -> None:
        """Claim the files of ``graph_logs/`` (the logs of the pairs the sweep started)."""
        d = self.out / "graph_logs"
        if d.is_dir():
            self.claim(f"graph_logs/{p.name}" for p in d.iterdir() if p.is_file())


def sweep_root(path: str | Path) -> Path | None:
    """The sweep folder ``path`` is (a folder with a journal) or whose ``recordings/`` it is; else None."""
    p = Path(path)
    if (p / JOURNAL_NAME).is_file():
        return p
    if p.name == RECORDINGS and (p.parent / JOURNAL_NAME).is_file():
        return p.parent
    return None


def folder_recordings(root: str | Path) -> tuple[list[Path], list[Path], list[str]]:
    """What a reader of sweep folder ``root`` reads: (the recordings of its cells, the ``*.mcap`` left out, cells).

    The cells are those its journal lists (read without lock, changing nothing; a torn last
    line is ignored) that are in the plan its manifest names (a format-1 folder: every cell
    of the journal).  :class:`SweepError` for a journal that does not check out.
    """
    root = Path(root)
    contents = read_journal(root)
    keys = contents.cell_keys if contents is not None else set()
    manifest = root / MANIFEST_NAME
    if manifest.is_file():
        try:
            planned = set(json.loads(manifest.read_text(encoding="utf-8")).get("cells", []))
        except (ValueError, AttributeError, UnicodeDecodeError):
            raise SweepError(f"{manifest} is not a sweep manifest; read the recordings as files instead") from None
        keys &= planned
    labels = {sanitize_label(k) for k in keys}
    rec = (root / RECORDINGS).resolve()
    chosen, left = [], []
    for p in sorted(q for q in root.rglob("*.mcap") if q.is_file()):
        (chosen if p.resolve().parent == rec and _of(p.name, labels) else left).append(p)
    return chosen, left, sorted(keys)
