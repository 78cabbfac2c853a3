"""The plan of a sweep: its cells (task × trace × λ × α) and the outcome of one run of a cell.

A **cell** is one task × trace × λ × α; it has ``runs`` runs whose seeds follow
:meth:`~sutton_rl.experiment.ExperimentConfig.run_seeds` (run ``i`` of the sweep seed gets the same seed in
every cell, whichever batch or host runs it: common random numbers across cells). A cell's
``fingerprint`` hashes its whole experiment, so a journal line is only ever matched to the
cell it was computed for.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sutton_rl.core.records import ABORTED
from sutton_rl.experiment import ExperimentConfig, experiment_to_dict
from sutton_rl.sweep.spec import SweepConfig

# ----------------------------------------------------------------------------- cells


def _fmt(x: float) -> str:
    return repr(float(x))


@dataclass(frozen=True)
class Cell:
    """One task × trace × λ × α setting: an experiment with ``runs`` runs.

    ``exp`` is the base experiment with the grid values, the sweep's step cap, trial count,
    runs and seed applied; ``seeds[i]`` is run ``i``'s seed; ``fingerprint`` identifies
    everything that determines a run's result, so a journal line of another setting (an
    edited sweep file) is never taken for this cell's.
    """

    task: str
    trace: str
    lam: float
    alpha: float
    exp: ExperimentConfig
    first_n: int
    measure: str
    seeds: tuple[int, ...]
    fingerprint: str

    @property
    def key(self) -> str:
        """``task/trace/lambda=λ/alpha=α``, e.g. ``mountain_car/replace/lambda=0.9/alpha=0.5``."""
        return f"{self.task}/{self.trace}/lambda={_fmt(self.lam)}/alpha={_fmt(self.alpha)}"

    @property
    def group(self) -> str:
        """Cells of one group can share a runner call (same task, tile layout, trial count)."""
        return self.task


def _fingerprint(exp: ExperimentConfig) -> str:
    d = experiment_to_dict(exp)
    d.pop("runs")  # extending runs keeps the completed ones
    blob = json.dumps(d, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def cell_for(task: str, exp: ExperimentConfig, first_n: int, measure: str) -> Cell:
    """The :class:`Cell` of an experiment that already holds its grid values (as :func:`plan` builds it).

    A remote worker rebuilds the cells it is sent with this, so the seeds and the
    fingerprint are computed by its own code and a version skew shows as a mismatch.
    """
    a = exp.agent
    return Cell(task, a.trace, a.lam, a.alpha, exp, first_n, measure, tuple(exp.run_seeds()), _fingerprint(exp))


def plan(sweep: SweepConfig) -> list[Cell]:
    """The sweep's cells, task by task, then trace, λ and α in file order."""
    cells: list[Cell] = []
    seed_cache: dict[tuple[int, int], tuple[int, ...]] = {}
    for t in sweep.tasks:
        base = replace(
            t.base,
            task=replace(t.base.task, max_steps=t.max_steps),
            trials=t.trials,
            runs=sweep.runs,
            seed=sweep.seed,
        )
        for trace in sweep.traces:
            for lam, alphas in sweep.alphas:
                for alpha in alphas:
                    exp = replace(base, agent=replace(base.agent, trace=trace, lam=lam, alpha=alpha))
                    k = (exp.seed, exp.runs)
                    if k not in seed_cache:
                        seed_cache[k] = tuple(exp.run_seeds())
                    cells.append(Cell(t.label, trace, lam, alpha, exp, t.first_n, t.measure, seed_cache[k],
                                      _fingerprint(exp)))
    return cells


# ----------------------------------------------------------------------------- run outcomes


@dataclass(frozen=True)
class RunOutcome:
    """One completed run of one cell: its per-trial steps, returns and how each trial ended.

    ``finite`` is False when the run's final weights hold inf or NaN.  A run the kernel saw
    diverge has ``diverged`` trials in ``ended`` (its weights kept finite); the verdict of
    both is :func:`sutton_rl.results.model.run_diverged`.  ``errors`` (a prediction task
    only, :attr:`sutton_rl.runner.RunResult.errors`) is the RMS error of the value estimates
    after each trial; a journal line carries it only then, so other lines are unchanged.
    """

    cell: str
    fingerprint: str
    run: int
    seed: int
    steps: np.ndarray
    returns: np.ndarray
    ended: np.ndarray
    finite: bool = True
    errors: np.ndarray | None = None

    @property
    def aborted(self) -> bool:
        """True when a trial was aborted (graph mode: a node went away); the run is redone."""
        return bool((self.ended == ABORTED).any())

    def to_json(self) -> str:
        """One journal line (no newline, no checksum: :mod:`sutton_rl.sweep.journal` adds it)."""
        return json.dumps(self.to_dict())

    def to_dict(self) -> dict[str, Any]:
        """The journal line's fields."""
        d: dict[str, Any] = {
            "cell": self.cell, "fp": self.fingerprint, "run": self.run, "seed": self.seed,
            "steps": [int(v) for v in self.steps], "returns": [float(v) for v in self.returns],
            "ended": [int(v) for v in self.ended], "finite": bool(self.finite),
        }
        if self.errors is not None:  # JSON has no NaN: a trial not run (diverged) is null
            d["errors"] = [float(v) if np.isfinite(v) else None for v in self.errors]
        return d

    @classmethod
    def from_json(cls, line: str) -> RunOutcome:
        """Parse a journal line written by :meth:`to_json`."""
        return cls.from_dict(json.loads(line))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunOutcome:
        """The outcome of a journal line's fields (other keys, e.g. the checksum, are ignored)."""
        return cls(
            cell=d["cell"], fingerprint=d["fp"], run=int(d["run"]), seed=int(d["seed"]),
            steps=np.asarray(d["steps"], dtype=np.int64), returns=np.asarray(d["returns"], dtype=np.float64),
            ended=np.asarray(d["ended"], dtype=np.int8), finite=bool(d["finite"]),
            errors=None if d.get("errors") is None else np.array([np.nan if v is None else v for v in d["errors"]],
                                                                 dtype=np.float64),
        )
