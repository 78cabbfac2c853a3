"""The paper's figures as matplotlib figures (PNG and SVG), each with a CSV of the numbers behind it.

* :func:`plot_learning_curves`: steps (or cost) per trial, mean over runs with a ±1
  standard-error band and the median dashed, per configuration group (Figure 5);
* :func:`plot_sweep`: performance over the first N trials against α, one curve per λ, one
  panel per trace kind (Figure 6);
* :func:`plot_best_alpha`: the performance at the best α against λ (Figure 7), the rows of
  the sweep's result model (:class:`~sutton_rl.results.model.BestAlpha`, same columns as the
  sweep's ``best_alpha.csv``);
* :func:`plot_value_surface` / :func:`draw_value_surfaces`: the learned cost-to-goal
  ``-max_a Q(s, a)`` as a 3-D surface and a heat map (Figures 3 and 4).

The numbers come from :mod:`sutton_rl.results.curves`.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import re
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from sutton_rl.files import atomic_open
from sutton_rl.mcap.reader import Log
from sutton_rl.results.curves import (
    METRICS,
    TRACE_TITLES,
    Curve,
    CurveSet,
    GroupKey,
    SweepRow,
    ValueSurface,
    group_key,
    plural,
    span,
    task_title,
    value_surface,
)
from sutton_rl.results.model import BestAlpha


def _write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "a figure's numbers", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in rows:
            w.writerow(["" if isinstance(v, float) and math.isnan(v) else (f"{v:.10g}" if isinstance(v, float) else v)
                        for v in row])
    return path


def _save(fig: Figure, out: Path, stem: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "svg"):
        p = out / f"{stem}.{ext}"
        # Large multi-panel figures get fewer dots per inch: the same pixels, a smaller file.
        dpi = (150 if fig.get_figwidth() <= 9 else 110) if ext == "png" else None
        with atomic_open(p, "a figure", "wb") as fh:  # a full disk leaves the previous figure
            fig.savefig(fh, format=ext, dpi=dpi)
        paths.append(p)
    return paths


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "_", text).strip("_")


#: Above this many curves a task's learning curves are split into panels by (trace, λ).
MAX_CURVES_PER_PANEL = 8


def plot_learning_curves(data: Sequence[CurveSet], out: str | Path, log_y: bool = False) -> list[Path]:
    """One figure per task (PNG, SVG) and its CSV; returns the paths written.

    Up to :data:`MAX_CURVES_PER_PANEL` groups share one panel (mean, ±1 s.e. band, median
    dashed); more are split into panels per (trace, λ), coloured by α the same way in
    every panel, without the medians (they are in the CSV).
    """
    out = Path(out)
    written = []
    for cs in data:
        stem = f"learning_curves_{cs.task}"
        rows = []
        for c in cs.curves:
            for j, t in enumerate(c.trial):
                rows.append([cs.task, c.group.trace, c.group.lam, c.group.alpha, c.label, int(t), int(c.stats["n"][j]),
                             float(c.stats["mean"][j]), float(c.stats["se"][j]), float(c.stats["median"][j]),
                             float(c.stats["q25"][j]), float(c.stats["q75"][j]), int(c.truncated[j]),
                             int(c.aborted[j]), float(c.typical[j])])
        header = ["task", "trace", "lambda", "alpha", "group", "trial", "runs", f"mean_{cs.metric.name}",
                  "se", "median", "q25", "q75", "truncated_runs", "aborted_runs", "typical_run"]
        written.append(_write_csv(out / f"{stem}.csv", header, rows))
        single = len(cs.curves) <= MAX_CURVES_PER_PANEL
        if single:
            panels: list[tuple[str | None, list[Curve]] | None] = [(None, list(cs.curves))]
            colors = dict(zip((c.group for c in cs.curves), _colors(len(cs.curves))))
        else:
            by_panel: dict[tuple[str, float], list[Curve]] = defaultdict(list)
            for c in cs.curves:
                by_panel[(c.group.trace, c.group.lam)].append(c)
            order = _trace_order(k[0] for k in by_panel)
            keys = sorted(by_panel, key=lambda k: (order.index(k[0]), k[1]))
            # Each trace kind starts a new row of panels, λ increasing along the rows.
            per_trace = max(sum(1 for k in keys if k[0] == t) for t in order)
            nc = min(4, per_trace)
            panels = []
            for t in order:
                row = [(f"{TRACE_TITLES.get(t, t)}, λ={k[1]:g}", by_panel[k]) for k in keys if k[0] == t]
                panels += row + [None] * (-len(row) % nc)
            alphas = sorted({c.group.alpha for c in cs.curves})
            acol = dict(zip(alphas, _colors(len(alphas))))
            colors = {c.group: acol[c.group.alpha] for c in cs.curves}
        if single:
            nc = 1
        nr = -(-len(panels) // nc)
        inside = len(cs.curves) <= 3  # a longer legend goes beside the panel, off the data
        size = (6.4 if inside else 8.6, 4.4) if single else (3.3 * nc + 1.4, 2.6 * nr + 0.9)
        fig = Figure(figsize=size, layout="constrained")
        axes = fig.subplots(nr, nc, squeeze=False, sharex=True, sharey=True).ravel()
        for ax, panel in zip(axes, panels):
            if panel is None:
                ax.set_visible(False)
                continue
            title, curves = panel
            for c in curves:
                st, col = c.stats, colors[c.group]
                lab = f"{c.label} ({plural(c.runs, 'run')})" if single else f"α={c.group.alpha:g}"
                ax.plot(c.trial, st["mean"], color=col, lw=1.5 if single else 1.1, label=lab)
                ax.fill_between(c.trial, st["mean"] - st["se"], st["mean"] + st["se"], color=col, alpha=0.2, lw=0)
                if single:
                    ax.plot(c.trial, st["median"], color=col, lw=0.9, ls="--")
                if len(cs.curves) == 1:  # Figure 5 shows one typical run beside the median
                    ax.plot(c.trial, c.typical, color="0.45", lw=0.6, alpha=0.8, zorder=1,
                            label=f"one typical run (run {c.typical_run})")
            if title:
                ax.set_title(title, fontsize=9)
            if log_y:
                _log_axis(ax)
            ax.grid(True, which="major", alpha=0.3)
            ax.tick_params(labelsize=8)
            ax.xaxis.set_tick_params(labelbottom=True)
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        for ax in axes[len(panels):]:
            ax.set_visible(False)
        for i, ax in enumerate(axes[: len(panels)]):
            below = i + nc
            if below >= len(panels) or panels[below] is None:
                ax.set_xlabel("trial", fontsize=9)
            if i % nc == 0:
                ax.set_ylabel(cs.metric.axis + (" (log scale)" if log_y else ""), fontsize=9)
        if single and inside:
            axes[0].legend(fontsize=8, loc="best")
        elif single:
            fig.legend(*axes[0].get_legend_handles_labels(), loc="outside right center", fontsize=8)
        if single:
            how = "solid: mean over runs, band: ±1 standard error of the mean, dashed: median"
        else:
            handles = [Line2D([], [], color=acol[a], lw=1.5) for a in alphas]
            fig.legend(handles, [f"α={a:g}" for a in alphas], loc="outside right center", fontsize=8,
                       title=f"{max(c.runs for c in cs.curves)} runs each" if len({c.runs for c in cs.curves}) == 1
                       else None, title_fontsize=8)
            how = "line: mean over runs, band: ±1 standard error of the mean (medians in the CSV)"
        fig.suptitle(f"{task_title(cs.task)}: {cs.metric.axis}\n{how}", fontsize=10)
        written += _save(fig, out, stem)
    return written


def _log_axis(ax: Any) -> None:
    """Log-scale y with plain tick labels at 1, 2, 5 × 10^k (steps read better than powers of ten)."""
    from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

    ax.set_yscale("log")
    ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    fmt = ScalarFormatter()
    fmt.set_scientific(False)
    ax.yaxis.set_major_formatter(fmt)
    ax.yaxis.set_minor_formatter(NullFormatter())


def _colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    if n <= 10:
        return [colormaps["tab10"](i) for i in range(n)]
    return [colormaps["viridis"](x) for x in np.linspace(0.0, 0.9, n)]


# ============================================================================= Figure 6


_SWEEP_HEADER = ["task", "trace", "lambda", "alpha", "group", "metric", "first_n", "runs", "mean", "se",
                 "trials_used", "capped_trials", "aborted_trials", "incomplete_runs", "max_steps"]


def _sweep_csv_row(r: SweepRow) -> list[Any]:
    return [r.group.task, r.group.trace, r.group.lam, r.group.alpha, r.label, r.metric, r.first_n, r.runs, r.mean,
            r.se, r.trials, r.capped, r.aborted, r.incomplete_runs, "" if r.max_steps is None else r.max_steps]


def _trace_order(traces: Iterable[str]) -> list[str]:
    known = list(TRACE_TITLES)
    return sorted(set(traces), key=lambda t: (known.index(t) if t in known else len(known), t))


def plot_sweep(table: Sequence[SweepRow], out: str | Path, log_y: bool = False,
               ymax: float | Mapping[str, float] | None = None) -> list[Path]:
    """Figure 6: per task, performance against α, one curve per λ, one panel per trace kind.

    A point whose cell had trials cut off at the step cap is drawn hollow: its value is a
    lower bound on the true mean.  With ``ymax`` the axis stops there (as the paper's
    figure does) and a point above it is drawn as a triangle on the top edge; a mapping
    gives the top per task.  A task swept over a single α gets its CSV but no figure.
    """
    out = Path(out)
    written = []
    for task in sorted({r.group.task for r in table}):
        rows = [r for r in table if r.group.task == task]
        top = _top(ymax, task)
        stem = f"sweep_{task}"
        written.append(_write_csv(out / f"{stem}.csv", _SWEEP_HEADER, map(_sweep_csv_row, rows)))
        if len({r.group.alpha for r in rows}) < 2:
            continue  # a single α: the CSV holds the numbers, there is no curve to draw
        traces = _trace_order(r.group.trace for r in rows)
        fig = Figure(figsize=(4.6 * len(traces) + 0.8, 4.4), layout="constrained")
        axes = fig.subplots(1, len(traces), squeeze=False, sharey=True)[0]
        lams = sorted({r.group.lam for r in rows})
        colors = dict(zip(lams, _colors(len(lams))))
        any_capped = any_off = False
        for ax, trace in zip(axes, traces):
            for lam in lams:
                cell = sorted((r for r in rows if r.group.trace == trace and r.group.lam == lam and r.runs),
                              key=lambda r: r.group.alpha)
                if not cell:
                    continue
                x = np.array([r.group.alpha for r in cell])
                y = np.array([r.mean for r in cell])
                e = np.array([0.0 if math.isnan(r.se) else r.se for r in cell])
                col = colors[lam]
                ax.errorbar(x, y, yerr=e, color=col, lw=1.4, capsize=2.5, label=f"λ={lam:g}")
                capped = np.array([r.capped > 0 for r in cell])
                off = y > top if top is not None else np.zeros(len(y), dtype=bool)
                shown = ~off
                ax.plot(x[shown & ~capped], y[shown & ~capped], ls="none", marker="o", ms=4.5, color=col)
                ax.plot(x[shown & capped], y[shown & capped], ls="none", marker="o", ms=5, mfc="white", mec=col,
                        mew=1.3)
                any_capped |= bool((shown & capped).any())
                if off.any():
                    any_off = True
                    ax.plot(x[off], np.full(off.sum(), top), ls="none", marker="^", ms=6, color=col, clip_on=False)
            ax.set_title(TRACE_TITLES.get(trace, trace), fontsize=10)
            ax.set_xlabel("α (step size per state)")
            ax.grid(True, alpha=0.3)
            if log_y:
                _log_axis(ax)
        if top is not None:
            _clip_axis(axes[0], [(r.mean, r.se) for r in rows if r.runs], top)
        n_first = sorted({r.first_n for r in rows})
        n_runs = sorted({r.runs for r in rows if r.runs})
        axes[0].set_ylabel(f"{METRICS[rows[0].metric].axis},\nmean over first {span(n_first)} trials"
                           f" and {span(n_runs)} runs")
        handles, labels = axes[0].get_legend_handles_labels()
        for ax in axes[1:]:
            h, lab = ax.get_legend_handles_labels()
            for hh, ll in zip(h, lab):
                if ll not in labels:
                    handles.append(hh)
                    labels.append(ll)
        if any_capped:
            handles.append(Line2D([], [], ls="none", marker="o", ms=5, mfc="white", mec="black"))
            labels.append("hollow: some trials\nhit the step cap")
        if any_off:
            handles.append(Line2D([], [], ls="none", marker="^", ms=6, color="black"))
            labels.append(f"above {top:g} (off scale)")
        fig.legend(handles, labels, loc="outside right center", fontsize=8)
        fig.suptitle(f"{task_title(task)}: performance against α\n(error bars: ±1 standard error over runs)",
                     fontsize=10)
        written += _save(fig, out, stem)
    return written


def _top(ymax: float | Mapping[str, float] | None, task: str) -> float | None:
    """The y-axis top for ``task``: one number for all tasks, or a per-task mapping."""
    if isinstance(ymax, Mapping):
        return ymax.get(task)
    return ymax


def _clip_axis(ax: Any, points: Iterable[tuple[float, float]], top: float) -> None:
    """Set the y range to end at ``top``, starting a little below the lowest shown point."""
    lows = [m - (0.0 if math.isnan(e) else e) for m, e in points if math.isfinite(m) and m <= top]
    bottom = min(lows, default=0.0)
    ax.set_ylim(bottom - 0.05 * (top - bottom), top)


# ============================================================================= Figure 7


#: The panels of the paper's Figure 7, in its order (left to right, top to bottom).
PAPER_FIGURE7 = ("mountain_car", "random_walk", "puddle_world", "cart_pole")


def _paper_order(task: str) -> tuple[int, str]:
    return (PAPER_FIGURE7.index(task) if task in PAPER_FIGURE7 else len(PAPER_FIGURE7), task)


def plot_best_alpha(best: Sequence[BestAlpha], out: str | Path, table: Sequence[SweepRow] = (),
                    ymax: float | Mapping[str, float] | None = None) -> list[Path]:
    """Figure 7: performance at the best α against λ, one curve per trace kind, one panel per task.

    The paper's four tasks (mountain car, random walk, puddle world, cart-pole) are drawn
    as its 2 × 2 grid, in its order; up to three tasks side by side.

    ``best`` are rows of the sweep's result model (:func:`sutton_rl.results.model.best_alphas`
    or :func:`sutton_rl.results.curves.best_alpha`); ``best_alpha.csv`` has its columns.  A
    λ where no α has a result (``alpha`` None) is in the CSV, not in the figure.  A lower,
    smaller panel shows which α was best at each λ.  ``ymax`` (one number, or one per task)
    stops the upper panel's axis there; points above sit on its top edge as triangles.
    """
    out = Path(out)
    metric_of = {r.group.task: r.metric for r in table}
    first_of = {r.group.task: r.first_n for r in table}
    columns = [f.name for f in dataclasses.fields(BestAlpha)]
    written = [_write_csv(out / "best_alpha.csv", columns, ([getattr(b, c) for c in columns] for b in best))]
    best = [b for b in best if b.alpha is not None]
    tasks = sorted({b.task for b in best}, key=_paper_order)
    if not tasks:
        return written
    # Up to three tasks side by side; four (the paper's Figure 7) as its 2 x 2 grid, each
    # task a panel with the best-α strip under it.
    ncols = len(tasks) if len(tasks) <= 3 else 2
    nrows = -(-len(tasks) // ncols)
    fig = Figure(figsize=(4.8 * ncols + 0.4, 5.6 * nrows), layout="constrained")
    grid = fig.subplots(2 * nrows, ncols, squeeze=False, gridspec_kw={"height_ratios": [3, 1.2] * nrows})
    for k in range(len(tasks), nrows * ncols):  # an odd task count leaves a cell empty
        grid[2 * (k // ncols)][k % ncols].set_visible(False)
        grid[2 * (k // ncols) + 1][k % ncols].set_visible(False)
    for i, task in enumerate(tasks):
        ax, ax_a = grid[2 * (i // ncols)][i % ncols], grid[2 * (i // ncols) + 1][i % ncols]
        ax_a.sharex(ax)
        top = _top(ymax, task)
        off_scale = False
        for k, trace in enumerate(_trace_order(b.trace for b in best if b.task == task)):
            pts = sorted((b for b in best if b.task == task and b.trace == trace), key=lambda b: b.lam)
            x = np.array([b.lam for b in pts])
            y = np.array([b.mean for b in pts])
            e = np.array([0.0 if math.isnan(b.sem) else b.sem for b in pts])
            color = _colors(10)[k]
            name = TRACE_TITLES.get(trace, trace)
            ax.errorbar(x, y, yerr=e, color=color, marker="o", ms=4, lw=1.5, capsize=2.5, label=name)
            if top is not None and (y > top).any():
                off_scale = True
                ax.plot(x[y > top], np.full((y > top).sum(), top), ls="none", marker="^", ms=6, color=color,
                        clip_on=False)
            ax_a.plot(x, [b.alpha for b in pts], color=color, marker="o", ms=4, lw=1.0, label=name)
        m = METRICS[metric_of.get(task, next(b.measure for b in best if b.task == task))]
        nf = first_of.get(task)
        ax.set_ylabel(f"{m.axis} at the best α" + (f",\nmean over the first {plural(nf, 'trial')}" if nf else ""),
                      fontsize=9)
        ax.set_title(task_title(task), fontsize=10)
        ax.grid(True, alpha=0.3)
        if top is not None:
            _clip_axis(ax, [(b.mean, b.sem) for b in best if b.task == task], top)
        handles, labels = ax.get_legend_handles_labels()
        if off_scale:
            handles.append(Line2D([], [], ls="none", marker="^", ms=6, color="black"))
            labels.append(f"above {top:g} (off scale)")
        ax.legend(handles, labels, fontsize=8)
        ax_a.set_ylabel("best α", fontsize=9)
        ax_a.set_xlabel("λ")
        ax_a.grid(True, alpha=0.3)
        ax_a.tick_params(labelsize=8)
    fig.suptitle("Performance at the best α for each λ\n(error bars: ±1 standard error over runs)", fontsize=10)
    written += _save(fig, out, "best_alpha")
    return written


# ============================================================================= Figures 3, 4


def plot_value_surface(surface: ValueSurface, out: str | Path, stem: str | None = None) -> list[Path]:
    """Figures 3/4: a 3-D surface and a heat map of the cost-to-goal, plus the grid as CSV."""
    out = Path(out)
    s = surface
    stem = stem or f"value_{_slug(s.task + '_' + s.label)}_run{s.run}"
    out.mkdir(parents=True, exist_ok=True)
    gx, gy = np.meshgrid(s.xs, s.ys)
    written = [_write_csv(out / f"{stem}.csv", [s.names[0], s.names[1], "cost_to_goal"],
                          ([float(a), float(b), float(c)] for a, b, c in zip(gx.ravel(), gy.ravel(), s.cost.ravel())))]
    fig = Figure(figsize=(11.5, 4.8), layout="constrained")
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    # Rasterised: a vector SVG of thousands of facets is slow to write and to view.
    ax3.plot_surface(gx, gy, s.cost, cmap="viridis", linewidth=0.15, edgecolor=(0, 0, 0, 0.35), rstride=1,
                     cstride=1, antialiased=False, rasterized=True)
    ax3.set_xlabel(s.names[0], fontsize=8)
    ax3.set_ylabel(s.names[1], fontsize=8)
    ax3.set_zlabel("cost to goal", fontsize=8)
    ax3.tick_params(labelsize=7)
    ax3.view_init(elev=32, azim=-125)
    ax2 = fig.add_subplot(1, 2, 2)
    dx, dy = (s.xs[1] - s.xs[0]) / 2, (s.ys[1] - s.ys[0]) / 2
    mesh = ax2.imshow(s.cost, origin="lower", aspect="equal" if s.equal_aspect else "auto", cmap="viridis",
                      interpolation="nearest", extent=(s.xs[0] - dx, s.xs[-1] + dx, s.ys[0] - dy, s.ys[-1] + dy))
    fig.colorbar(mesh, ax=ax2, label=r"cost to goal  $-\mathrm{max}_a\,Q(s, a)$")
    ax2.set_xlabel(s.names[0])
    ax2.set_ylabel(s.names[1])
    fixed = ""
    if s.fixed:
        fixed = "\nslice at " + ", ".join(f"{name} = {v:g}" for name, v in s.fixed.items())
    fig.suptitle(f"{task_title(s.task)} ({s.label}): learned cost-to-goal $-\\mathrm{{max}}_a\\,Q(s, a)$ "
                 f"after {s.trial} trials, run {s.run}{fixed}", fontsize=10)
    written += _save(fig, out, stem)
    return written


def draw_value_surfaces(logs: Sequence[Log], table: Sequence[SweepRow], out: str | Path, *, run: int | None = None,
                        grid: int = 50, per_task: int = 6) -> tuple[list[Path], list[str]]:
    """Value surfaces of up to ``per_task`` groups per task, the best cells (lowest sweep mean) first.

    Each group's surface comes from the first log and run (or ``run``) holding a snapshot of
    it.  Returns the paths written and notes on what was left out.
    """
    out = Path(out)
    where: dict[GroupKey, tuple[Log, int]] = {}
    for log in logs:
        for r in sorted({s.run for s in log.weights}):
            if run is not None and r != run:
                continue
            where.setdefault(group_key(log.task, log.agent(r), log.max_steps(r)), (log, r))
    if not where:
        return [], ["value surface not drawn: no log has a weight snapshot" + (f" of run {run}" if run is not None
                                                                              else "")]
    score = {r.group: (r.mean if math.isfinite(r.mean) else math.inf) for r in table}
    written: list[Path] = []
    notes: list[str] = []
    for task in sorted({g.task for g in where}):
        groups = sorted((g for g in where if g.task == task), key=lambda g: (score.get(g, math.inf), g))
        for g in groups[:per_task]:
            log, r = where[g]
            surf = value_surface(log, run=r, grid=grid)
            stem = f"value_{_slug(f'{g.task}_{g.trace}_lambda{g.lam:g}_alpha{g.alpha:g}')}_run{surf.run}"
            written += plot_value_surface(surf, out, stem)
        if len(groups) > per_task:
            notes.append(f"value surfaces of {task_title(task)}: {per_task} of {len(groups)} groups drawn (the lowest "
                         "mean over the first trials first; --max-surfaces to change)")
    return written, notes


