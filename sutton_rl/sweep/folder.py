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
#: A graph-mode pair's log as :class:`sutton_rl.ros.graph_backend.GraphBackend` names it.
_LOG = re.compile(r"[A-Za-z0-9_]+_(plant_host|learner)\.log")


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
        #: Recordings :meth:`tidy_recordings` moved back from ``stale/`` (their cells are planned again).
        self.restored: list[str] = []
        if self.path.exists():
            try:
                d = json.loads(self.path.read_text(encoding="utf-8"))
                if not isinstance(d, dict) or d.get("format") != MANIFEST_FORMAT:
                    raise ValueError(f"format {d.get('format') if isinstance(d, dict) else d!r}")
                self.files = {str(f) for f in d["files"]}
                self.cells = [str(c) for c in d.get("cells", [])]
                outside = sorted(f for f in self.files if not self._inside(f))
                if outside:  # --fresh removes what the manifest lists: never a file outside the folder
                    raise ValueError(f"it lists {outside[0]!r}, not a path inside the folder")
            except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
                raise FolderError(f"{self.path} is not a sweep manifest ({exc}); move it away or use another "
                                  "--out (nothing was changed)") from None
        elif self.had_journal:
            self._adopt()
        self.files |= {MANIFEST_NAME, LOCK_NAME}

    def _inside(self, rel: str) -> bool:
        """``rel`` is a relative path that stays inside the folder (no ``..``, not absolute, no link out)."""
        p = Path(rel)
        if p.is_absolute() or ".." in p.parts or not p.parts:
            return False
        root = self.out.resolve()
        return (root / p).resolve().is_relative_to(root)

    def _adopt(self) -> None:
        """A folder of journal format 1 (no manifest): the sweep's own files, by name and by its journal.

        Its top-level files by their names; recordings (in ``recordings/`` and ``stale/``) only
        of a cell the journal has lines for; figures only of a task the journal names; pair
        logs only as graph mode names them.  Anything else stays the user's.
        """
        self.adopted = True
        found = [n for n in OWN_FILES if (self.out / n).is_file()]
        journal = read_journal(self.out)
        keys = journal.cell_keys if journal is not None else set()
        labels = {sanitize_label(k) for k in keys}
        tasks = {k.split("/", 1)[0] for k in keys}
        figures = {"best_alpha.png", "best_alpha.svg", "best_alpha.csv"} | {
            f"sweep_{t}.{ext}" for t in tasks for ext in ("png", "svg", "csv")}
        for sub, owned in ((RECORDINGS, lambda n: _of(n, labels)), (STALE, lambda n: _of(n, labels)),
                           ("figures", figures.__contains__), ("graph_logs", _LOG.fullmatch)):
            d = self.out / sub
            if d.is_dir():
                found += [f"{sub}/{p.name}" for p in sorted(d.iterdir()) if p.is_file() and owned(p.name)]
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
            if not self._inside(rel):
                continue  # never outside the folder (the manifest was checked when read: belt and braces)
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
        back = self.restored = self._stale_back(plan)
        if moved or back:
            self.save()
        return moved

    def _stale_back(self, plan: set[str]) -> list[str]:
        """The sweep's recordings in ``stale/`` of cells the plan has again go back to ``recordings/``."""
        stale, back = self.out / STALE, []
        if not stale.is_dir():
            return back
        for p in sorted(stale.iterdir()):
            rel = f"{STALE}/{p.name}"
            target = self.out / RECORDINGS / p.name
            if p.is_file() and self.owns(rel) and _of(p.name, plan) and not target.exists():
                target.parent.mkdir(exist_ok=True)
                p.rename(target)
                self.files.discard(rel)
                self.files.add(f"{RECORDINGS}/{p.name}")
                back.append(p.name)
        return back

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
            self.claim(f"graph_logs/{p.name}" for p in d.iterdir() if p.is_file() and _LOG.fullmatch(p.name))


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
