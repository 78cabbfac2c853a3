"""A sweep folder seen from outside while it runs: the λ × α table filling in, and the progress.

``sutton-rl watch -p sweep:=FOLDER`` (:mod:`sutton_rl.ros.watch`) serves what this module
reads; it is pure (no ROS, no Foxglove) and **read-only**: the journal is read with
:func:`sutton_rl.sweep.journal.read_journal` (no lock taken, nothing changed, a torn last line
ignored), the sweep's definition from the copy ``sweep.yaml`` the sweep writes into its folder.

The table is the sweep's own result model (:func:`sutton_rl.results.model.summarise` over the
plan's cells and the journal's runs of the same fingerprint), so a cell's ``mean`` is the
number ``results.csv`` will hold once the sweep ends, computed from the runs done so far.

Messages (docs/RECORDING.md, "Watching a pair or a sweep live"):

* ``sweep_table``: ``std_msgs/msg/String``, JSON ``{"sweep": name, "runs": runs per cell,
  "cells": [{"task", "trace", "lambda", "alpha", "mean", "runs_done", "status"}, ...]}`` in
  the plan's order (``mean`` null until a run is done, or when not finite);
* ``sweep_progress``: ``std_msgs/msg/Float64MultiArray``, ``data = [runs_done, runs_total,
  runs_per_s, eta_s]`` (``layout.dim[0]`` labelled with :data:`PROGRESS_FIELDS` joined by
  ``,``); the rate is measured by the reader over the runs it saw arrive (NaN until two
  readings differ), the ETA ``(total - done) / rate`` (NaN without a rate).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sutton_rl import contract
from sutton_rl.experiment import ConfigError, config_dirs
from sutton_rl.results.model import CellResult, summarise
from sutton_rl.sweep.journal import read_journal
from sutton_rl.sweep.plan import Cell, plan
from sutton_rl.sweep.spec import SweepConfig, SweepError, sweep_from_dict
from sutton_rl.yamlfile import load_yaml

SWEEP_TABLE, SWEEP_PROGRESS = "sweep_table", "sweep_progress"
PROGRESS_FIELDS = ("runs_done", "runs_total", "runs_per_s", "eta_s")
#: The copy of the sweep file a sweep writes into its folder.
SWEEP_COPY = "sweep.yaml"


def load_folder_sweep(folder: str | Path) -> SweepConfig:
    """The sweep definition of ``folder`` (its ``sweep.yaml``); ``SweepError`` in one line if none loads.

    Its experiment paths are relative to the original sweep file, which the copy does not
    say: they are looked up beside the copy, then in the shipped config directories.
    """
    path = Path(folder) / SWEEP_COPY
    if not path.is_file():
        raise SweepError(f"{path} does not exist (yet): not a sweep folder, or the sweep has not started")
    data = load_yaml(path)
    last: Exception | None = None
    for base in (path.parent, *config_dirs()):
        try:
            return sweep_from_dict(data or {}, base, str(path))
        except ConfigError as exc:
            last = exc
    raise SweepError(f"{path}: {last}")


@dataclass(frozen=True)
class SweepTable:
    """What a sweep folder holds now: its cells' results so far and the run counts."""

    name: str
    runs: int  # per cell
    results: tuple[CellResult, ...]

    @property
    def done(self) -> int:
        return sum(r.runs for r in self.results)

    @property
    def total(self) -> int:
        return self.runs * len(self.results)

    def to_json(self) -> str:
        """The ``sweep_table`` message's text."""
        cells = [{"task": r.task, "trace": r.trace, "lambda": r.lam, "alpha": r.alpha,
                  "mean": r.mean if math.isfinite(r.mean) else None, "runs_done": r.runs, "status": r.status}
                 for r in self.results]
        return json.dumps({"sweep": self.name, "runs": self.runs, "cells": cells}, allow_nan=False)


def sweep_table(folder: str | Path, sweep: SweepConfig | None = None, cells: list[Cell] | None = None) -> SweepTable:
    """Read ``folder``'s journal (no lock, no change) into the table of its plan's cells.

    A journal line counts for a cell when its fingerprint is the cell's (a line of an edited
    sweep's other settings does not).  No journal yet: every cell has 0 runs.
    """
    sweep = sweep if sweep is not None else load_folder_sweep(folder)
    cells = cells if cells is not None else plan(sweep)
    fp = {c.key: c.fingerprint for c in cells}
    contents = read_journal(folder)
    outcomes = {}
    for o in contents.records if contents is not None else ():
        if fp.get(o.cell) == o.fingerprint and 0 <= o.run < sweep.runs:
            outcomes[(o.cell, o.run)] = o
    return SweepTable(sweep.name, sweep.runs, tuple(summarise(cells, outcomes, sweep.runs)))


class RateMeter:
    """Runs per second from successive readings of the runs done (``clock`` seconds)."""

    def __init__(self) -> None:
        self._first: tuple[float, int] | None = None
        self._last: tuple[float, int] | None = None

    def update(self, now: float, done: int) -> None:
        if self._first is None or done < self._first[1]:  # a --fresh restart: measure anew
            self._first = (now, done)
        if self._last is None or done != self._last[1]:
            self._last = (now, done)

    @property
    def rate(self) -> float:
        if self._first is None or self._last is None or self._last[1] == self._first[1]:
            return math.nan
        return (self._last[1] - self._first[1]) / max(self._last[0] - self._first[0], 1e-9)


def progress_data(table: SweepTable, rate: float) -> np.ndarray:
    """``[runs_done, runs_total, runs_per_s, eta_s]`` (see the module docstring)."""
    left = table.total - table.done
    eta = 0.0 if left == 0 else (left / rate if rate > 0 else math.nan)
    return np.array([table.done, table.total, rate, eta], dtype=np.float64)


def encode_progress(data: np.ndarray) -> bytes:
    """CDR bytes of a ``sweep_progress`` message."""
    return contract.encode_multiarray(np.asarray(data, dtype=np.float64),
                                      ((",".join(PROGRESS_FIELDS), len(PROGRESS_FIELDS), len(PROGRESS_FIELDS)),))


def decode_table(raw: bytes) -> dict[str, Any]:
    """The JSON of a CDR ``sweep_table`` message."""
    return json.loads(contract.decode_string(raw))
