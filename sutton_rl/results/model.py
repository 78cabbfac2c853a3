"""The one result model of a sweep: per-cell results, best α per (task, trace, λ), the tables.

Used by the sweep (``results.csv``, ``best_alpha.csv``, ``results.json``) and by the figures,
so both apply one rule for the best α and its edge flag.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sutton_rl import __version__
from sutton_rl.core.records import DIVERGED, GOAL, TRUNCATED
from sutton_rl.files import atomic_open, atomic_write_text
from sutton_rl.sweep.execute import SweepRun
from sutton_rl.sweep.plan import Cell, RunOutcome
from sutton_rl.sweep.spec import CAPPED_POLICIES, ERROR_MEASURES, MEASURES, SweepConfig, SweepError
from sutton_rl_env.registry import PLANTS

# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class CellResult:
    """A cell's measure (mean over runs of each run's mean over trials 1..first_n) and counts.

    ``sem`` is the standard error over runs; ``capped`` counts the capped trials among the
    measured ones (``capped_all`` among all trials); ``diverged`` the runs that diverged
    (:func:`run_diverged`).  ``curve`` is the mean measure per trial over runs.

    **The measure of a diverged run**: the kernel ends a run at the first non-finite TD
    error or weight (end code ``diverged``), so its trials from there on have no value; each
    counts as ``+inf`` (worse than any finite value).  A run that diverged within the
    measured trials makes the cell's ``mean`` ``inf`` (``sem`` NaN; in ``results.json``
    null); one that diverged later leaves the mean finite.  Either way the cell's status
    is ``diverged`` and it is never chosen as a best α.
    """

    key: str
    task: str
    trace: str
    lam: float
    alpha: float
    measure: str
    first_n: int
    runs: int
    mean: float
    sem: float
    capped: int
    capped_all: int
    measured_trials: int
    diverged: int
    goal_trials: int
    curve: tuple[float, ...] = field(repr=False, default=())

    @property
    def status(self) -> str:
        """``ok``, ``diverged`` (some run diverged, or the mean is not finite) or ``incomplete`` (no runs)."""
        if self.runs == 0 or not math.isfinite(self.mean):
            return "incomplete" if self.runs == 0 else "diverged"
        return "diverged" if self.diverged else "ok"


def run_diverged(outcome: RunOutcome) -> bool:
    """The kernel's verdict on a run: a trial ended ``diverged``, or (a journal line of a
    plant outside the kernel) its final weights hold inf or NaN."""
    return bool((np.asarray(outcome.ended) == DIVERGED).any()) or not outcome.finite


def summarise(cells: Sequence[Cell], outcomes: Mapping[tuple[str, int], RunOutcome], runs: int) -> list[CellResult]:
    """One :class:`CellResult` per cell from the completed runs (diverged trials: see :class:`CellResult`)."""
    out = []
    for c in cells:
        got = [outcomes[(c.key, i)] for i in range(runs) if (c.key, i) in outcomes]
        if got:
            steps = np.stack([o.steps for o in got])
            rets = np.stack([o.returns for o in got])
            ended = np.stack([o.ended for o in got])
            errors = None
            if c.measure in ERROR_MEASURES:
                if any(o.errors is None for o in got):
                    raise SweepError(f"{c.key}: measure {c.measure} needs the value errors of each trial, which "
                                     "the in-process runner computes (sutton-rl sweep without --graph); these runs "
                                     "have none")
                errors = np.stack([o.errors for o in got])
            vals = MEASURES[c.measure](steps, rets, errors)
            vals[ended == DIVERGED] = math.inf
            with np.errstate(invalid="ignore"):  # inf - inf in the spread of a diverged cell: NaN, as meant
                per_run = vals[:, : c.first_n].mean(axis=1)
                mean = float(per_run.mean())
                sem = float(per_run.std(ddof=1) / math.sqrt(len(got))) if len(got) > 1 else float("nan")
                curve = tuple(float(v) for v in vals.mean(axis=0))
            # A continuing task's trial is a block ended by the step limit: not a cap hit.
            cut = ended == TRUNCATED if not PLANTS[c.exp.task.name].continuing else np.zeros_like(ended, dtype=bool)
            capped = int(cut[:, : c.first_n].sum())
            capped_all = int(cut.sum())
            goals = int((ended == GOAL).sum())
            diverged = sum(run_diverged(o) for o in got)
        else:
            mean = sem = float("nan")
            capped = capped_all = goals = diverged = 0
            curve = ()
        out.append(CellResult(c.key, c.task, c.trace, c.lam, c.alpha, c.measure, c.first_n, len(got), mean, sem,
                              capped, capped_all, len(got) * c.first_n, diverged, goals, curve))
    return out


@dataclass(frozen=True)
class BestAlpha:
    """The best α at one λ for one task and trace kind (lowest measure among non-diverged cells).

    ``alpha`` is None when every α at this λ diverged; ``at_edge`` flags a best α at the end
    of the swept range (the optimum may lie beyond it).
    """

    task: str
    trace: str
    lam: float
    alpha: float | None
    mean: float
    sem: float
    capped: int
    measured_trials: int
    measure: str
    n_alphas: int
    diverged_alphas: int
    at_edge: bool


def best_alphas(results: Sequence[CellResult]) -> list[BestAlpha]:
    """The best-α table: one row per task, trace and λ, in the order the cells come."""
    groups: dict[tuple[str, str, float], list[CellResult]] = {}
    for r in results:
        groups.setdefault((r.task, r.trace, r.lam), []).append(r)
    rows = []
    for (task, trace, lam), rs in groups.items():
        ok = [r for r in rs if r.status == "ok"]
        n_div = sum(r.status == "diverged" for r in rs)
        alphas = sorted(r.alpha for r in rs)
        if ok:
            b = min(ok, key=lambda r: (r.mean, r.alpha))
            edge = len(alphas) > 1 and b.alpha in (alphas[0], alphas[-1]) and not (
                b.alpha == alphas[-1] and n_div > 0)  # the next α up diverged: not an open edge
            rows.append(BestAlpha(task, trace, lam, b.alpha, b.mean, b.sem, b.capped, b.measured_trials, b.measure,
                                  len(rs), n_div, edge))
        else:
            rows.append(BestAlpha(task, trace, lam, None, float("nan"), float("nan"), 0, 0, rs[0].measure,
                                  len(rs), n_div, False))
    return rows


def format_best_table(rows: Sequence[BestAlpha]) -> str:
    """The best-α table as text: one line per task, trace and λ."""
    head = (f"{'task':<14} {'trace':<10} {'lambda':>6} {'best α':>7} {'measure ± s.e.':>20} "
            f"{'capped':>13} {'diverged α':>10}")
    lines = [head, "-" * len(head)]
    for r in rows:
        if r.alpha is None:
            val, a, cap = "all diverged", "-", "-"
        else:
            digits = 3 if abs(r.mean) < 10 else 1  # an RMS error of 0.25 is not "0.3"
            val = f"{r.mean:.{digits}f} ± {r.sem:.{digits}f} {r.measure}"
            a = f"{r.alpha:g}" + ("*" if r.at_edge else "")
            cap = f"{r.capped}/{r.measured_trials}"
        lines.append(f"{r.task:<14} {r.trace:<10} {r.lam:>6g} {a:>7} {val:>20} {cap:>13} "
                     f"{r.diverged_alphas:>4}/{r.n_alphas:<5}")
    lines.append("(* best α at the end of the swept range; capped = capped trials among the measured ones)")
    return "\n".join(lines)


def _clean(x: Any) -> Any:
    # JSON has no NaN/inf: write null.
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def write_results(directory: str | Path, sweep: SweepConfig, results: Sequence[CellResult],
                  best: Sequence[BestAlpha], run_info: SweepRun | None = None) -> dict[str, Path]:
    """Write ``results.csv`` (one row per cell), ``best_alpha.csv`` and ``results.json``.

    Each atomically (:mod:`sutton_rl.files`): a full disk raises :class:`~sutton_rl.files.WriteFailed`
    (one line) and leaves that file as it was.
    """
    import csv

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    cols = ["key", "task", "trace", "lam", "alpha", "measure", "first_n", "runs", "mean", "sem", "capped",
            "capped_all", "measured_trials", "diverged", "goal_trials"]
    paths = {"results_csv": d / "results.csv", "best_csv": d / "best_alpha.csv", "results_json": d / "results.json"}
    with atomic_open(paths["results_csv"], "the sweep's results", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols + ["status"])
        for r in results:
            w.writerow([getattr(r, k) for k in cols] + [r.status])
    bcols = [f.name for f in dataclasses.fields(BestAlpha)]
    with atomic_open(paths["best_csv"], "the sweep's best alphas", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(bcols)
        for b in best:
            w.writerow([getattr(b, k) for k in bcols])
    doc: dict[str, Any] = {
        "format": "sutton_rl-sweep-results/1",
        "sweep": sweep.name,
        "source": sweep.source,
        "description": sweep.description,
        "version": __version__,
        "runs": sweep.runs,
        "seed": sweep.seed,
        "capped": {"policy": sweep.capped, "meaning": CAPPED_POLICIES[sweep.capped]},
        "tasks": [{"label": t.label, "experiment": t.experiment, "variant": t.variant, "trials": t.trials,
                   "first_n": t.first_n, "measure": t.measure, "max_steps": t.max_steps} for t in sweep.tasks],
        "cells": [dict(dataclasses.asdict(r), status=r.status) for r in results],
        "best_alpha": [dataclasses.asdict(b) for b in best],
    }
    if run_info is not None:
        doc["execution"] = {k: getattr(run_info, k) for k in (
            "resumed_runs", "new_runs", "discarded_runs", "stale_lines", "torn_lines", "agent_steps", "wall_s")}
    atomic_write_text(paths["results_json"], json.dumps(_clean(doc), indent=1), "the sweep's results")
    return paths


def read_results(path: str | Path) -> tuple[list[CellResult], dict[str, int | None]]:
    """The cells of a sweep's ``results.json`` (a file, or the sweep's output directory), and
    each task label's step limit; the inverse of :func:`write_results` (JSON null back to NaN).

    ``ValueError`` (one line naming the file) for anything that is not such a file.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
        if doc.get("format") != "sutton_rl-sweep-results/1":
            raise ValueError(f"format {doc.get('format')!r}")
        names = [f.name for f in dataclasses.fields(CellResult)]
        cells = [CellResult(**{k: (math.nan if c[k] is None else tuple(c[k]) if k == "curve" else c[k])
                               for k in names}) for c in doc["cells"]]
        caps = {t["label"]: t.get("max_steps") for t in doc["tasks"]}
    except FileNotFoundError:
        raise ValueError(f"{p}: no such file (a sweep's output directory holds results.json)") from None
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"{p} is not a sweep's results.json ({type(exc).__name__}: {str(exc)[:80]})") from None
    return cells, caps
