"""The numbers behind the figures, from recorded runs: learning curves, the sweep table, best α,
value surfaces and the text summary.

Everything here works on :class:`~sutton_rl.mcap.reader.Log` objects (or on the sweep's
:class:`~sutton_rl.results.model.CellResult` for Figures 6 and 7) and returns plain data; the
matplotlib figures are drawn by :mod:`sutton_rl.results.plots`.  Best α is the sweep's one
rule (:func:`sutton_rl.results.model.best_alphas`), so the figures and ``results.csv`` agree.
"""

from __future__ import annotations

import json
import math
import warnings
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sutton_rl.core.records import ABORTED, DIVERGED, END_NAMES, GOAL, TRUNCATED
from sutton_rl.mcap.reader import Log, LogError, Trials
from sutton_rl.results.model import BestAlpha, CellResult, best_alphas
from sutton_rl.results.value import cost_grid

# ============================================================================= runs and groups


@dataclass(frozen=True, order=True)
class GroupKey:
    """A configuration cell: task, trace kind, λ, α, and every other setting (``rest``)."""

    task: str
    trace: str
    lam: float
    alpha: float
    rest: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class Run:
    """One run's trials, wherever they were read from (rotated parts are merged)."""

    group: GroupKey
    namespace: str
    run: int
    trials: Trials
    max_steps: int | None
    announced_trials: int | None  # trials per run the recording's metadata announces
    sources: tuple[Path, ...]
    # a trial ended diverged, or its last weight snapshot holds inf/NaN (results.model.run_diverged)
    diverged: bool = False
    #: A prediction task's RMS value error after each trial (aligned with ``trials``), from the
    #: weight snapshots taken after it (NaN where there is none); ``None`` for a control task.
    errors: np.ndarray | None = None


def group_key(task: str, agent: Mapping[str, Any], max_steps: int | None) -> GroupKey:
    """The configuration cell of a run: its task, agent settings (JSON form) and step limit."""
    rest = {k: v for k, v in agent.items() if k not in ("alpha", "lambda", "trace")}
    rest["max_steps"] = max_steps
    return GroupKey(
        task,
        str(agent.get("trace", "?")),
        float(agent.get("lambda", math.nan)),
        float(agent.get("alpha", math.nan)),
        tuple(sorted((k, json.dumps(v, sort_keys=True)) for k, v in rest.items())),
    )


def collect_runs(logs: Sequence[Log]) -> list[Run]:
    """Every run of every log, grouped by configuration; parts of one run in several files merged.

    A run is identified by its group, the recording's label and seed, its namespace and
    its run index, so the rotated parts of one recording join up while distinct
    recordings of the same cell stay distinct runs.
    """
    parts: dict[tuple, list[tuple[Log, Trials, int | None]]] = defaultdict(list)
    announced: dict[tuple, int | None] = {}
    for log in logs:
        for (ns, run), trials in log.trials.items():
            ms = log.max_steps(run)
            g = group_key(log.task, log.agent(run), ms)
            key = (g, log.label, log.meta.get("seed"), ns, run)
            parts[key].append((log, trials, ms))
            ep = log.run_meta.get(run, {}).get("trials", log.meta.get("trials"))
            announced[key] = ep if isinstance(ep, int) else announced.get(key)
    runs = []
    for key, items in parts.items():
        g, _label, _seed, ns, run = key
        if len(items) == 1:
            trials = items[0][1]
        else:
            seen: dict[int, tuple[int, float, int]] = {}
            for _, t, _ in items:
                for i, s, r, e in zip(t.trial.tolist(), t.steps.tolist(), t.returns.tolist(), t.end.tolist()):
                    seen.setdefault(i, (s, r, e))
            idx = np.array(sorted(seen), dtype=np.int64)
            trials = Trials(idx, np.array([seen[i][0] for i in idx], dtype=np.int64),
                            np.array([seen[i][1] for i in idx]), np.array([seen[i][2] for i in idx], dtype=np.int8))
        snaps = [s for s in (it[0].last_weights(ns, run) for it in items) if s is not None]
        last = max(snaps, key=lambda s: s.trial) if snaps else None
        runs.append(Run(g, ns, run, trials, items[0][2], announced.get(key),
                        tuple(dict.fromkeys(it[0].path for it in items)),
                        bool((trials.end == DIVERGED).any())
                        or (last is not None and not bool(np.isfinite(last.weights).all())),
                        _value_errors([it[0] for it in items], ns, run, trials)))
    runs.sort(key=lambda r: (r.group, r.sources[0], r.namespace, r.run))
    return runs


def _value_errors(logs: Sequence[Log], ns: str, run: int, trials: Trials) -> np.ndarray | None:
    """A prediction task's RMS value error after each trial, from the snapshots taken after it.

    The recordings do not carry the error (the topic contract has no field for it); a
    snapshot after every trial (``snapshot_every: 1``) gives it back exactly as the runner
    computed it: the same weights against the plant's true values.  ``None`` for a control task.
    """
    try:
        from sutton_rl.core.config import ConfigError
        from sutton_rl.core.prediction import rms_error_of_weights
        from sutton_rl.core.tiles import TileCoder
        from sutton_rl.experiment import agent_for_task
        from sutton_rl_env.registry import PLANTS
    except ImportError:  # the plant package is absent: no true values to compare with
        return None
    log = logs[0]
    spec = PLANTS.get(log.task)
    if spec is None or spec.true_values is None:
        return None
    try:
        agent = agent_for_task(log.agent(run), log.task)
    except (ConfigError, TypeError):
        return None
    coder = TileCoder(agent.tiles)
    task_cfg = log.run_meta.get(run, {}).get("task_config") or log.meta.get("task_config") or {}
    plant = task_cfg.get("plant") if isinstance(task_cfg, Mapping) else None
    try:
        states, targets = spec.true_values(spec.config_cls(**(plant or {})))
    except (TypeError, ValueError):  # overrides this version's plant does not know
        return None
    by_trial = {}
    for lg in logs:
        for s in lg.weights:
            if s.namespace == ns and s.run == run and s.weights.shape[0] == coder.size:
                by_trial[s.trial] = rms_error_of_weights(s.weights, coder, states, targets, agent.value == "mean")
    return np.array([by_trial.get(int(k) + 1, math.nan) for k in trials.trial], dtype=np.float64)


def runs_by_group(runs: Sequence[Run]) -> tuple[dict[GroupKey, list[Run]], dict[GroupKey, str]]:
    """The runs of each group (in order) and the groups' labels (:func:`group_labels`)."""
    by_group: dict[GroupKey, list[Run]] = defaultdict(list)
    for r in runs:
        by_group[r.group].append(r)
    return by_group, group_labels(by_group)


def group_labels(groups: Iterable[GroupKey]) -> dict[GroupKey, str]:
    """Short labels, e.g. ``replace λ=0.9 α=0.5``, plus any setting that varies between groups of one task."""
    groups = sorted(set(groups))
    out = {}
    for task in sorted({g.task for g in groups}):
        mine = [g for g in groups if g.task == task]
        values: dict[str, set[str]] = defaultdict(set)
        for g in mine:
            for k, v in g.rest:
                values[k].add(v)
        varying = {k for k, v in values.items() if len(v) > 1}
        for g in mine:
            extra = [f"{k}={v}" for k, v in g.rest if k in varying and k != "tiles"]
            if "tiles" in varying:  # a layout is too long to print: number the distinct ones
                extra.append(f"tiles#{sorted(values['tiles']).index(dict(g.rest)['tiles']) + 1}")
            out[g] = " ".join([f"{g.trace} λ={g.lam:g} α={g.alpha:g}", *extra])
    return out


# ============================================================================= metrics


@dataclass(frozen=True)
class Metric:
    """What a trial's performance is: a name, an axis label and how to compute it from trials."""

    name: str
    axis: str
    of: Callable[[Run], np.ndarray]


def _errors_of(r: Run) -> np.ndarray:
    return r.errors if r.errors is not None else np.full(len(r.trials), math.nan)


#: The per-trial measures, by the names of the sweep's (:data:`sutton_rl.sweep.spec.MEASURES`).
METRICS: dict[str, Metric] = {
    "steps": Metric("steps", "steps per trial", lambda r: r.trials.steps.astype(np.float64)),
    # Puddle world's cost counts the puddle penalties as well as the steps: cost = -return.
    "cost": Metric("cost", "cost per trial (−return)", lambda r: -r.trials.returns),
    # The random walk's: recomputed from the weight snapshots after each trial (see _value_errors).
    "rms_error": Metric("rms_error", "RMS error of the values", _errors_of),
    # Cart-pole's: a failure gives -1, every other step 0.
    "failures_per_100k": Metric("failures_per_100k", "failures per 100,000 steps",
                                lambda r: -r.trials.returns * 1e5 / np.maximum(r.trials.steps, 1)),
}
#: The paper's measure per task (Figures 5, 6 and 7).
TASK_METRIC: dict[str, str] = {"mountain_car": "steps", "acrobot": "steps", "puddle_world": "cost",
                               "random_walk": "rms_error", "cart_pole": "failures_per_100k"}
#: Trials averaged over in the paper's Figures 6 and 7, per task; other tasks: every trial.
FIRST_N: dict[str, int] = {"mountain_car": 20, "puddle_world": 40, "random_walk": 10, "cart_pole": 1}
TASK_TITLES: dict[str, str] = {"mountain_car": "Mountain car", "puddle_world": "Puddle world", "acrobot": "Acrobot",
                               "random_walk": "Random walk", "cart_pole": "Cart and pole"}
TRACE_TITLES: dict[str, str] = {
    "accumulate": "accumulating traces", "replace": "replacing traces", "true_online": "true online traces",
}


def metric_for(task: str, metric: str | None = None) -> Metric:
    """The metric named ``metric``, or the paper's one for ``task`` (``None`` or ``"auto"``)."""
    name = TASK_METRIC.get(task, "steps") if metric in (None, "auto") else metric
    if name not in METRICS:
        raise ValueError(f"metric = {metric!r}; allowed: auto, {', '.join(METRICS)}")
    return METRICS[name]


def task_title(task: str) -> str:
    """The task's name in the figures (``Mountain car``)."""
    return TASK_TITLES.get(task, task)


def _matrix(runs: Sequence[Run], metric: Metric, length: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(values, ends)`` as ``[run, trial]`` arrays; NaN / 0 where a trial is missing.

    A diverged trial and every trial after it (a diverged run ends there) are ``inf`` /
    ``DIVERGED``, as in the sweep's result model (:class:`sutton_rl.results.model.CellResult`).
    """
    length = length if length is not None else max((int(r.trials.trial.max()) + 1 for r in runs if len(r.trials)),
                                                   default=0)
    vals = np.full((len(runs), length), np.nan)
    ends = np.zeros((len(runs), length), dtype=np.int8)
    for i, r in enumerate(runs):
        keep = r.trials.trial < length
        vals[i, r.trials.trial[keep]] = metric.of(r)[keep]
        ends[i, r.trials.trial[keep]] = r.trials.end[keep]
        div = r.trials.trial[r.trials.end == DIVERGED]
        if len(div):
            first = int(div.min())
            vals[i, first:] = np.inf
            ends[i, first:] = DIVERGED
    return vals, ends


def _nanstats(v: np.ndarray) -> dict[str, np.ndarray]:
    """Column statistics over runs, ignoring NaN (a column with no value gives NaN)."""
    n = np.sum(~np.isnan(v), axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(v, axis=0)
        sd = np.nanstd(v, axis=0, ddof=1)
        q25, med, q75 = np.nanpercentile(v, [25, 50, 75], axis=0)
    se = np.where(n >= 2, sd / np.sqrt(np.maximum(n, 1)), np.nan)
    return {"n": n, "mean": mean, "se": se, "median": med, "q25": q25, "q75": q75}



# ============================================================================= (a) learning curves


@dataclass(frozen=True)
class Curve:
    """One group's learning curve: per-trial statistics over its runs (aborted trials excluded)."""

    group: GroupKey
    label: str
    runs: int
    trial: np.ndarray  # trial number, 1-based
    stats: Mapping[str, np.ndarray]  # n, mean, se, median, q25, q75
    truncated: np.ndarray  # runs whose trial hit the step cap, per trial
    aborted: np.ndarray  # runs whose trial was aborted (excluded), per trial
    typical_run: int  # run index of the run whose mean is closest to the median run's
    typical: np.ndarray  # that run's values


@dataclass(frozen=True)
class CurveSet:
    """The learning curves of one task (one y unit)."""

    task: str
    metric: Metric
    curves: tuple[Curve, ...]


def learning_curves(logs: Sequence[Log], metric: str | None = None) -> list[CurveSet]:
    """Per task, one :class:`Curve` per group: mean, s.e., median and quartiles over runs."""
    by_group, labels = runs_by_group(collect_runs(logs))
    out = []
    for task in sorted({g.task for g in by_group}):
        m = metric_for(task, metric)
        curves = []
        for g in sorted(k for k in by_group if k.task == task):
            vals, ends = _matrix(by_group[g], m)
            vals[ends == ABORTED] = np.nan
            st = _nanstats(vals)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                run_means = np.nanmean(vals, axis=1)
            finite = np.where(np.isfinite(run_means))[0]
            typ = int(finite[np.argmin(np.abs(run_means[finite] - np.median(run_means[finite])))]) if len(finite) else 0
            curves.append(Curve(g, labels[g], len(by_group[g]), np.arange(1, vals.shape[1] + 1), st,
                                np.sum(ends == TRUNCATED, axis=0), np.sum(ends == ABORTED, axis=0),
                                by_group[g][typ].run, vals[typ]))
        out.append(CurveSet(task, m, tuple(curves)))
    return out


# ============================================================================= (b) λ-α sweep and (c) best α


@dataclass(frozen=True)
class SweepRow:
    """One cell of a sweep: performance over the first ``first_n`` trials, mean and s.e. over runs.

    Each run contributes the mean of its non-aborted trials among the first ``first_n``;
    a truncated trial counts with its capped steps (``capped`` counts them), an aborted
    one is left out (``aborted``), and a run that lacks some of those trials (e.g. from
    an unclosed file) is left out (``incomplete_runs``).  ``capped_all``, ``goal_trials``
    and ``diverged`` (last weight snapshot not finite) count over the complete runs.
    :meth:`result` is the cell in the sweep's result model.
    """

    group: GroupKey
    label: str
    metric: str
    first_n: int
    runs: int
    mean: float
    se: float
    trials: int
    capped: int
    aborted: int
    incomplete_runs: int
    max_steps: int | None
    capped_all: int
    goal_trials: int
    diverged: int

    def result(self) -> CellResult:
        """This cell as the sweep's :class:`~sutton_rl.results.model.CellResult`."""
        g = self.group
        return CellResult(self.label, g.task, g.trace, g.lam, g.alpha, self.metric, self.first_n, self.runs, self.mean,
                          self.se, self.capped, self.capped_all, self.trials, self.diverged, self.goal_trials)


def sweep_row(result: CellResult, *, max_steps: int | None, incomplete_runs: int = 0) -> SweepRow:
    """The figures' row of a sweep cell (``results.csv``): nothing aborted, the sweep's step limit."""
    r = result
    return SweepRow(GroupKey(r.task, r.trace, r.lam, r.alpha), r.key, r.measure, r.first_n, r.runs, r.mean, r.sem,
                    r.measured_trials, r.capped, 0, incomplete_runs, max_steps, r.capped_all, r.goal_trials, r.diverged)


def default_first_n(task: str, runs: Sequence[Run]) -> int:
    """The paper's N for ``task`` (:data:`FIRST_N`), capped at the trials per run the recordings announce."""
    announced = [r.announced_trials for r in runs if r.announced_trials]
    seen = [int(r.trials.trial.max()) + 1 for r in runs if len(r.trials)]
    per_run = max(announced) if announced else max(seen, default=1)
    return min(FIRST_N.get(task, per_run), per_run)


def sweep_table(logs: Sequence[Log], first_n: int | None = None, metric: str | None = None) -> list[SweepRow]:
    """One :class:`SweepRow` per group (see :data:`FIRST_N` for the default ``first_n`` per task)."""
    by_group, labels = runs_by_group(collect_runs(logs))
    rows = []
    for g in sorted(by_group):
        m = metric_for(g.task, metric)
        n_first = first_n or default_first_n(g.task, by_group[g])
        vals, ends = _matrix(by_group[g], m, n_first)
        complete = ~np.isnan(vals).any(axis=1)
        used = ends[complete] != ABORTED
        v = np.where(used, vals[complete], np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            per_run = np.nanmean(v, axis=1) if len(v) else np.zeros(0)
        per_run = per_run[~np.isnan(per_run)]  # a run with no usable trial has none; a diverged one is inf
        k = len(per_run)
        with np.errstate(invalid="ignore"):  # inf - inf in the spread of a diverged cell: NaN, as meant
            mean = float(per_run.mean()) if k else math.nan
            se = float(per_run.std(ddof=1) / math.sqrt(k)) if k >= 2 else math.nan
        all_ends = _matrix(by_group[g], m)[1][complete]
        diverged = sum(r.diverged for r, ok in zip(by_group[g], complete) if ok)
        rows.append(SweepRow(g, labels[g], m.name, n_first, k, mean, se, int(used.sum()),
                             int((ends[complete] == TRUNCATED).sum()), int((~used).sum()), int((~complete).sum()),
                             by_group[g][0].max_steps, int((all_ends == TRUNCATED).sum()),
                             int((all_ends == GOAL).sum()), diverged))
    return rows


def best_alpha(table: Sequence[SweepRow]) -> list[BestAlpha]:
    """The best α per task, trace kind and λ (and other settings) by the sweep's rule.

    :func:`sutton_rl.results.model.best_alphas` over each group of cells that differ only
    in α; a group tried with a single α is left out (there is nothing to choose).
    """
    by_rest: dict[tuple[tuple[str, str], ...], list[SweepRow]] = defaultdict(list)
    for r in table:
        by_rest[r.group.rest].append(r)
    out = []
    for rest in sorted(by_rest):
        cells = [r.result() for r in sorted(by_rest[rest], key=lambda r: r.group)]
        out += [b for b in best_alphas(cells) if b.n_alphas > 1]
    return sorted(out, key=lambda b: (b.task, b.trace, b.lam))  # stable: settings in order within


def plural(n: int, word: str) -> str:
    """``1 run``, ``3 runs``."""
    return f"{n} {word}{'' if n == 1 else 's'}"


def span(values: Sequence[int]) -> str:
    """``5`` or ``5–10`` for the sorted values' first and last (``0`` for none)."""
    if not values:
        return "0"
    return str(values[0]) if len(values) == 1 else f"{values[0]}–{values[-1]}"


# ============================================================================= (d) value surfaces (Figures 3, 4)


# The axes per task and the grid computation live in sutton_rl.results.value (one computation
# for the figures, the learner's value_image topic and `sutton-rl watch`).
@dataclass(frozen=True)
class ValueSurface:
    """``cost[i, j] = -max_a Q(s)`` at ``s[dims] = (xs[j], ys[i])``, other dimensions at ``fixed``."""

    task: str
    label: str
    source: Path
    namespace: str
    run: int
    trial: int
    names: tuple[str, str]
    xs: np.ndarray
    ys: np.ndarray
    cost: np.ndarray
    fixed: Mapping[str, float]  # the other state variables, by name, and their value
    equal_aspect: bool = False


def value_surface(log: Log, run: int | None = None, grid: int = 50, namespace: str | None = None,
                  trial: int | None = None) -> ValueSurface:
    """The cost-to-goal ``-max_a Q(s, a)`` over a ``grid × grid`` mesh, from a weight snapshot.

    Uses the last snapshot of ``run`` (default: the lowest run with one), or the one
    taken after ``trial`` trials; Q is evaluated with the log's own tile layout.
    """
    from sutton_rl.core.config import ConfigError
    from sutton_rl.experiment import agent_for_task

    if grid < 2:
        raise ValueError(f"grid = {grid!r}: an integer >= 2")
    snaps = [s for s in log.weights if (namespace is None or s.namespace == namespace)
             and (run is None or s.run == run) and (trial is None or s.trial == trial)]
    if not snaps:
        want = ", ".join(f"{k} {v}" for k, v in (("run", run), ("trial", trial), ("namespace", namespace))
                         if v is not None)
        raise LogError(log.path, "no weight snapshot" + (f" for {want}" if want else " in the file"))
    r0 = min(s.run for s in snaps)
    snap = max((s for s in snaps if s.run == r0), key=lambda s: s.trial)
    try:
        agent = agent_for_task(log.agent(snap.run), log.task)
    except (ConfigError, TypeError) as exc:
        raise LogError(log.path, f"the agent metadata is not a valid configuration ({exc})") from None
    try:
        g = cost_grid(snap.weights, agent, log.task, grid)
    except ValueError as exc:
        raise LogError(log.path, f"the weight snapshot does not fit the tile layout of the metadata ({exc})") from None
    return ValueSurface(log.task, log.label, log.path, snap.namespace, snap.run, snap.trial,
                        g.names, g.xs, g.ys, g.cost, g.fixed, g.equal_aspect)


# ============================================================================= (e) summary


def _num(v: float, scale: float | None = None) -> str:
    """A measure for the summary: one decimal, three for small ones (an RMS error of 0.25 is not "0.2")."""
    return f"{v:.{3 if abs(v if scale is None else scale) < 10 else 1}f}"


def summarize(logs: Sequence[Log], first_n: int | None = None, metric: str | None = None,
              errors: Sequence[LogError] = (), last_n: int = 10) -> str:
    """A short text report: per group its runs, trials, mean performance, how trials ended; notes."""
    lines = []
    runs = collect_runs(logs)
    table = {r.group: r for r in sweep_table(logs, first_n, metric)} if runs else {}
    by_group, labels = runs_by_group(runs)
    lines.append(f"{len(logs)} log file(s) read, {len(errors)} unreadable; {len(runs)} runs in {len(by_group)} groups")
    for g in sorted(by_group):
        rs = by_group[g]
        m = metric_for(g.task, metric)
        n_tr = [len(r.trials) for r in rs]
        ends = np.concatenate([r.trials.end for r in rs]) if rs else np.zeros(0)
        vals, e = _matrix(rs, m)
        vals[e == ABORTED] = np.nan
        last = []
        for v in vals:
            v = v[np.isfinite(v)]
            if len(v):
                last.append(v[-last_n:].mean())
        row = table[g]
        counts = ", ".join(f"{END_NAMES[k]} {int((ends == k).sum())}" for k in (GOAL, TRUNCATED, ABORTED, DIVERGED))
        first = "n/a" if math.isnan(row.mean) else _num(row.mean) + (
            "" if math.isnan(row.se) else f" ± {_num(row.se, row.mean)} s.e.")
        lines.append(f"{task_title(g.task)} {labels[g]}: {plural(len(rs), 'run')}, {plural(sum(n_tr), 'trial')} "
                     f"({span(sorted({min(n_tr), max(n_tr)}))} per run); mean {m.name} over the first "
                     f"{row.first_n} trials {first} ({plural(row.runs, 'run')}"
                     + (f", {row.incomplete_runs} incomplete runs left out" if row.incomplete_runs else "")
                     + (f", {row.capped} capped trials counted at the cap" if row.capped else "")
                     + (f", {row.aborted} aborted trials left out" if row.aborted else "")
                     + f"); last {last_n} trials " + (_num(float(np.mean(last))) if last else "n/a")
                     + f"; ended: {counts}")
    for b in best_alpha(list(table.values())):
        if b.alpha is None:
            lines.append(f"best α {task_title(b.task)} {b.trace} λ={b.lam:g}: none (no α has a complete, "
                         "finite result)")
            continue
        edge = " (at the edge of the α grid)" if b.at_edge else ""
        lines.append(f"best α {task_title(b.task)} {b.trace} λ={b.lam:g}: α={b.alpha:g}{edge}, mean {_num(b.mean)}")
    for log in logs:
        if log.recovery:
            lines.append(f"note: {log.path}: {log.recovery}")
        for n in log.notes:
            lines.append(f"note: {log.path}: {n}")
    for err in errors:
        lines.append(f"unreadable: {err}")
    return "\n".join(lines) + "\n"

