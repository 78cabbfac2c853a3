"""``sutton-rl analyze``: read recorded runs (MCAP), draw the paper's Figures 3-7.

``sutton-rl analyze LOGS... --out DIR`` reads recordings in the layout of docs/RECORDING.md
(files, or directories searched recursively for ``*.mcap``; a sweep's output folder, or its
``recordings/``, is read as its journal lists it: the recordings of its cells, every other
file named as left out) and writes, each as PNG and SVG
with a CSV of the numbers behind it:

* ``curves``: steps (or cost) per trial against the trial number, mean over runs with a
  ±1 standard-error band and the median dashed, one curve per configuration group
  (task, trace, λ, α), optionally on a log scale (the paper's Figure 5);
* ``sweep``: performance averaged over the first N trials and all runs against α, one
  curve per λ, one panel per trace kind, with ±1 standard-error bars (Figure 6);
* ``best_alpha``: the performance at the best α against λ, one curve per trace kind
  (Figure 7);
* ``value``: the learned cost-to-goal surface ``-max_a Q(s, a)`` from the last weight
  snapshot, as a 3-D surface and a heat map (Figures 3 and 4; for the acrobot the
  (θ1, θ2) slice at zero velocities);

and a text summary (``summary.txt``, also printed), which for a graph recording says, per run,
how many per-step messages (``state``, ``reward``, ``action``) the file holds against those its
trial summaries imply, counted from the file's messages, and names the trials that lack some
(:mod:`sutton_rl.mcap.completeness`; where the recorder's own count at close differs, both).

``--results DIR...`` adds the cells of finished sweeps (their ``results.json``) to the
sweep and best-α figures, for sweeps run without recording (``--no-record``: the gap
sweeps, cart-pole's 100,000-step trials): ``sutton-rl analyze --results
runs/figure6_mountain_car runs/figure7_random_walk runs/figure6_puddle_world
runs/figure7_cart_pole --figures best_alpha --out DIR`` draws the paper's four-panel Figure 7.

The logs are read by :mod:`sutton_rl.mcap.reader` (unreadable files, and files of another
contract version, are reported in one line each and skipped); the numbers come from
:mod:`sutton_rl.results.curves`, the figures from :mod:`sutton_rl.results.plots`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from sutton_rl.files import WriteFailed, atomic_write_text, describe_failure
from sutton_rl.mcap.reader import Log, LogError, load_logs
from sutton_rl.results.curves import METRICS, SweepRow, best_alpha, learning_curves, summarize, sweep_row, sweep_table
from sutton_rl.results.model import read_results
from sutton_rl.results.plots import draw_value_surfaces, plot_best_alpha, plot_learning_curves, plot_sweep
from sutton_rl.sweep.folder import folder_recordings, sweep_root
from sutton_rl.sweep.spec import SweepError

#: Exit status when a figure, a CSV or the summary could not be written (as a node's, docs/TOPICS.md).
EXIT_NOT_WRITTEN = 3
#: The figures the CLI can draw, in the order it draws them.
FIGURES = ("curves", "sweep", "best_alpha", "value")


def _figures(text: str) -> list[str]:
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in FIGURES]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"{text!r}: a comma-separated list of {', '.join(FIGURES)}")
    return names


def _ymax_spec(text: str) -> float | dict[str, float]:
    try:
        if "=" not in text:
            return float(text)
        out = {}
        for part in text.split(","):
            task, _, value = part.partition("=")
            out[task.strip()] = float(value)
        return out
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: a number, or TASK=NUMBER pairs separated by commas") from None


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: an integer >= 1")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sutton-rl analyze",
        description="Read sutton_rl MCAP recordings and draw the paper's figures (PNG + SVG, with the numbers "
                    "behind each as CSV) and a text summary into --out.",
        epilog="Figures: curves = steps/cost per trial (mean ± 1 s.e. band, median dashed; Figure 5); "
               "sweep = mean over the first N trials against alpha, per lambda and trace kind (Figure 6); "
               "best_alpha = performance at the best alpha against lambda (Figure 7); value = learned "
               "cost-to-goal -max_a Q from the last weight snapshot (Figures 3, 4). Unreadable files are "
               "reported and skipped; the exit status is 1 when no file could be read, 3 when an output could "
               "not be written (one line: the file, the free bytes; the previous file is kept).",
    )
    p.add_argument("logs", nargs="*", metavar="LOG", help=".mcap files or directories (searched recursively)")
    p.add_argument("--results", nargs="+", default=[], type=Path, metavar="DIR",
                   help="sweep output directories (or their results.json) whose cells join the sweep and best-alpha "
                        "figures, e.g. sweeps run with --no-record")
    p.add_argument("--out", type=Path, metavar="DIR", help="directory for the figures, CSVs, summary (needed "
                                                           "unless --html is given)")
    p.add_argument("--html", type=Path, metavar="FILE",
                   help="also write one self-contained HTML report (figures as inline SVG, the tables, the "
                        "configuration and seeds, the comparison with the paper), atomically")
    p.add_argument("--first", type=_positive, default=None, metavar="N",
                   help="trials averaged in the sweep (default per task: mountain car 20, puddle world 40, "
                        "others all)")
    p.add_argument("--log-y", action="store_true", help="log-scale y axis for the learning curves")
    p.add_argument("--ymax", type=_ymax_spec, default=None, metavar="Y|TASK=Y,...",
                   help="top of the y axis of the sweep and best-alpha figures, for all tasks or per task "
                        "(e.g. mountain_car=700,puddle_world=300); points above are marked on the top edge "
                        "(default: every point shown)")
    p.add_argument("--figures", type=_figures, default=list(FIGURES), metavar="LIST",
                   help=f"comma-separated subset of {','.join(FIGURES)} (default: all)")
    p.add_argument("--metric", choices=["auto", *METRICS], default="auto",
                   help="per-trial measure (auto: steps for mountain car and acrobot, cost = -return for "
                        "puddle world)")
    p.add_argument("--grid", type=_positive, default=50, metavar="N", help="value-surface grid points per axis")
    p.add_argument("--run", type=int, default=None, metavar="R",
                   help="run whose weights the value surface shows (default: the lowest run with a snapshot)")
    p.add_argument("--max-surfaces", type=_positive, default=6, metavar="K",
                   help="value surfaces drawn per task at most, best groups first (default: 6)")
    return p


def completeness_lines(logs: Sequence[Log]) -> list[str]:
    """Per-step completeness of each graph recording, one line per run (none for the runner's files)."""
    lines = []
    for log in logs:
        for (ns, run), counted in log.steps.items():
            where = f"{log.path}" + (f" {ns}" if ns else "")
            lines.append(f"per-step messages: {where}: {counted.describe()}")
            mine = log.recorder_steps.get(run)
            if mine is not None and (mine.recorded, mine.implied) != (counted.recorded, counted.implied):
                lines.append(f"  the recorder counted {mine.recorded} of {mine.implied} at close")
            elif mine is None and not log.closed:
                lines.append("  (the recorder never closed this file: counted from its messages only)")
    return lines


def sweep_folder_paths(paths: Sequence[str | Path]) -> list[str | Path]:
    """``paths`` with each sweep folder (or its ``recordings/``) replaced by the recordings of its cells.

    A sweep folder is read as its journal lists it (:func:`sutton_rl.sweep.folder.folder_recordings`:
    no lock taken, nothing changed); every other ``*.mcap`` below it is named, in one line, as left out.
    """
    out: list[str | Path] = []
    for p in paths:
        root = sweep_root(p)
        if root is None:
            out.append(p)
            continue
        chosen, left, cells = folder_recordings(root)
        print(f"sutton-rl analyze: {root} is a sweep folder: reading the recordings of the {len(cells)} cells its "
              f"journal lists ({len(chosen)} files)")
        if left:
            print(f"sutton-rl analyze: left out {len(left)} files of {root} that are not recordings of those cells: "
                  + ", ".join(str(q.relative_to(root)) for q in left), file=sys.stderr)
        out += chosen
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``sutton-rl analyze``: returns 0, 1 when no log could be read, 3 when an output could not be written."""
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    if not args.logs and not args.results:
        print("sutton-rl analyze: give recordings (LOG...) or --results DIR...", file=sys.stderr)
        return 2
    if args.out is None and args.html is None:
        print("sutton-rl analyze: give --out DIR, --html FILE, or both", file=sys.stderr)
        return 2
    results: list[SweepRow] = []
    for path in args.results:
        try:
            cells, caps = read_results(path)
        except ValueError as exc:
            print(f"sutton-rl analyze: {exc}", file=sys.stderr)
            return 1
        results += [sweep_row(c, max_steps=caps.get(c.task)) for c in cells if c.runs]
    try:
        paths = sweep_folder_paths(args.logs)
    except SweepError as exc:
        print(f"sutton-rl analyze: {exc}", file=sys.stderr)
        return 1
    errors: list[LogError] = []
    logs = load_logs(paths, errors) if paths else []
    for err in errors:
        print(f"sutton-rl analyze: skipped {err}", file=sys.stderr)
    if not logs and not results:
        print("sutton-rl analyze: no readable log", file=sys.stderr)
        return 1
    try:
        return _write(args, logs, results, errors)
    except WriteFailed as exc:  # its one line names the file, the free bytes and what
        print(f"sutton-rl analyze: {exc}", file=sys.stderr)
        return EXIT_NOT_WRITTEN
    except OSError as exc:  # the --out folder itself could not be made
        print(f"sutton-rl analyze: {describe_failure(exc.filename or args.out, 'the figures', exc)}", file=sys.stderr)
        return EXIT_NOT_WRITTEN


def _write(args: argparse.Namespace, logs: list[Log], results: list[SweepRow], errors: list[LogError]) -> int:
    """The figures and summary into ``--out`` and the report into ``--html``; 0 (:class:`WriteFailed`: not written)."""
    metric = None if args.metric == "auto" else args.metric
    table = (sweep_table(logs, args.first, metric) if logs else []) + results
    text = None
    if args.out is not None:
        text = _write_figures(args, logs, results, table, errors, metric)
    if args.html is not None:
        if text is None:
            text = _summary_text(args, logs, results, errors, metric, completeness_lines(logs))
        from sutton_rl.results.report import build_report, write_report

        page = build_report(logs, table, text, sources=[str(p) for p in [*args.logs, *args.results]],
                            grid=args.grid, per_task=args.max_surfaces)
        write_report(args.html, page)
        print(f"wrote {args.html} ({len(page.encode()):,} bytes)")
    return 0


def _summary_text(args, logs, results, errors, metric, extra) -> str:
    text = (summarize(logs, args.first, metric, errors) if logs else "") + "".join(f"{e}\n" for e in extra)
    if results:
        text += f"{len(results)} sweep cells read from {len(args.results)} results file(s)\n"
    return text


def _write_figures(args, logs, results, table, errors, metric) -> str:
    """The figures, CSVs and summary.txt into ``--out``; the summary's text."""
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    extra: list[str] = []
    if "curves" in args.figures and logs:
        written += plot_learning_curves(learning_curves(logs, metric), out, log_y=args.log_y)
    if "sweep" in args.figures:
        written += plot_sweep(table, out, ymax=args.ymax)
    if "best_alpha" in args.figures:
        written += plot_best_alpha(best_alpha(table), out, table, ymax=args.ymax)
    if "value" in args.figures and logs:
        paths, notes = draw_value_surfaces(logs, table, out, run=args.run, grid=args.grid,
                                           per_task=args.max_surfaces)
        written += paths
        extra += notes
    extra += completeness_lines(logs)
    text = _summary_text(args, logs, results, errors, metric, extra)
    atomic_write_text(out / "summary.txt", text, "the summary")
    written.append(out / "summary.txt")
    print(text, end="")
    print(f"wrote {len(written)} files to {out}")
    return text


if __name__ == "__main__":
    sys.exit(main())
