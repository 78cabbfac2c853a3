"""``sutton-rl analyze … --html FILE``: one self-contained HTML report of recordings and sweeps.

The figures are the ones ``analyze`` draws (:mod:`sutton_rl.results.plots`), inlined as SVG
(their ids made unique per figure, so several live in one page); the tables are the sweep
table, best α per trace and λ, and the comparison with the paper's Figure 7 ranges
(:mod:`sutton_rl.results.paper`, package data); then each recording's configuration and seeds,
and the text summary.  No script, no external URL: the page opens offline in any browser.
"""

from __future__ import annotations

import html
import json
import math
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path

from sutton_rl import __version__
from sutton_rl.files import atomic_write_text
from sutton_rl.mcap.reader import Log
from sutton_rl.results.curves import SweepRow, best_alpha, learning_curves, task_title
from sutton_rl.results.paper import figure7
from sutton_rl.results.plots import draw_value_surfaces, plot_best_alpha, plot_learning_curves, plot_sweep

_STYLE = """body{font-family:sans-serif;margin:2em;max-width:1100px;color:#222}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:2px 8px;text-align:right}
th{background:#eee}td.l,th.l{text-align:left}figure{margin:1em 0}svg{max-width:100%;height:auto}
pre{background:#f6f6f6;padding:1em;overflow-x:auto;font-size:85%}"""

_ID = re.compile(r'\bid="([^"]+)"')
_METADATA = re.compile(r"<metadata>.*?</metadata>\s*", re.S)


def inline_svg(text: str, prefix: str) -> str:
    """An SVG file's ``<svg>`` element for an HTML page: no XML prolog or metadata, every id prefixed."""
    start = text.find("<svg")
    if start < 0:
        raise ValueError("not an SVG file (no <svg element)")
    # The RDF <metadata> block names URLs (creator, licence): a report refers to nothing outside itself.
    body = _METADATA.sub("", text[start:])
    for ident in set(_ID.findall(body)):
        new = f"{prefix}-{ident}"
        body = body.replace(f'id="{ident}"', f'id="{new}"').replace(f"#{ident})", f"#{new})")
        body = body.replace(f'href="#{ident}"', f'href="#{new}"')
    return body


def _num(v: float | None, digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if math.isinf(v):
        return "diverged"
    return f"{v:.{3 if abs(v) < 10 else digits}f}"


def _table(head: Sequence[str], rows: Sequence[Sequence[object]], left: int = 1) -> str:
    cls = [' class="l"' if i < left else "" for i in range(len(head))]
    out = ["<table><tr>" + "".join(f"<th{c}>{html.escape(h)}</th>" for c, h in zip(cls, head)) + "</tr>"]
    for r in rows:
        out.append("<tr>" + "".join(f"<td{c}>{html.escape(str(v))}</td>" for c, v in zip(cls, r)) + "</tr>")
    return "\n".join(out) + "</table>"


def paper_comparison(table: Sequence[SweepRow]) -> list[list[str]]:
    """Per task of the paper's Figure 7 with a best α here: ours (range over trace and λ) against the paper's."""
    rows = []
    paper = figure7()
    by_task: dict[str, list[float]] = {}
    for b in best_alpha(table):
        if b.alpha is not None and math.isfinite(b.mean):
            by_task.setdefault(b.task, []).append(b.mean)
    for task, means in sorted(by_task.items()):
        p = paper.get(task)
        if p is None:
            continue
        lo, hi = min(means), max(means)
        ratio = (lo + hi) / (p.low + p.high)
        rows.append([task_title(task), p.unit, f"{_num(lo)}–{_num(hi)}", f"{p.low:g}–{p.high:g}",
                     f"×{ratio:.2f}"])
    return rows


def _figures(logs: Sequence[Log], table: Sequence[SweepRow], grid: int, per_task: int) -> list[tuple[str, str]]:
    """``(caption, svg)`` of every figure ``analyze`` draws for these inputs."""
    with tempfile.TemporaryDirectory(prefix="sutton_rl-report-") as tmp:
        out = Path(tmp)
        written: list[Path] = []
        if logs:
            written += plot_learning_curves(learning_curves(logs), out)
        written += plot_sweep(table, out)
        written += plot_best_alpha(best_alpha(table), out, table)
        if logs:
            written += draw_value_surfaces(logs, table, out, grid=grid, per_task=per_task)[0]
        svgs = [p for p in written if p.suffix == ".svg"]
        return [(p.stem.replace("_", " "), inline_svg(p.read_text(encoding="utf-8"), f"f{i}"))
                for i, p in enumerate(svgs)]


def _configuration(logs: Sequence[Log]) -> str:
    parts = []
    for log in logs:
        runs = sorted(log.run_meta)
        seeds = [log.run_meta[r].get("seed") for r in runs]
        run_seeds = next((log.run_meta[r]["run_seeds"] for r in runs if "run_seeds" in log.run_meta[r]), None)
        agent = json.dumps(log.agent(runs[0] if runs else None), indent=1, sort_keys=True)
        parts.append(f"<h3>{html.escape(str(log.path.name))}</h3>"
                     + _table(["task", "label", "runs", "trials", "seeds"],
                              [[log.task, log.label, len(runs) or "n/a", log.n_trials,
                                json.dumps(run_seeds if run_seeds is not None else seeds)]], left=2)
                     + f"<pre>{html.escape(agent)}</pre>")
    return "\n".join(parts)


def build_report(logs: Sequence[Log], table: Sequence[SweepRow], summary: str, *, title: str = "sutton_rl report",
                 sources: Sequence[str] = (), grid: int = 50, per_task: int = 6) -> str:
    """The report's HTML text (see the module docstring)."""
    figs = _figures(logs, table, grid, per_task)
    sweep_rows = [[task_title(r.group.task), r.label, r.metric, r.first_n, r.runs, _num(r.mean), _num(r.se),
                   r.capped, r.diverged] for r in table]
    best = [[task_title(b.task), b.trace, f"{b.lam:g}", "none" if b.alpha is None else f"{b.alpha:g}",
             _num(b.mean), _num(b.sem)] for b in best_alpha(table)]
    cmp_rows = paper_comparison(table)
    body = [f"<h1>{html.escape(title)}</h1>",
            f"<p>sutton_rl {html.escape(__version__)}; {len(logs)} recording(s), {len(table)} sweep cell(s).</p>"]
    if sources:
        body.append("<p>Sources: " + ", ".join(f"<code>{html.escape(s)}</code>" for s in sources) + "</p>")
    body.append("<h2>Figures</h2>")
    body += [f"<figure>{svg}<figcaption>{html.escape(cap)}</figcaption></figure>" for cap, svg in figs]
    if sweep_rows:
        body += ["<h2>Sweep table</h2>", _table(["task", "cell", "measure", "first N", "runs", "mean", "s.e.",
                                                 "capped", "diverged runs"], sweep_rows, left=3)]
    if best:
        body += ["<h2>Best α per trace and λ</h2>", _table(["task", "trace", "λ", "best α", "mean", "s.e."], best, 2)]
    if cmp_rows:
        body += ["<h2>Against the paper (Figure 7)</h2>",
                 "<p>The paper prints no table: its range is the one its axis spans (package data "
                 "<code>sutton_rl/results/paper.json</code>); ours is the range over trace kinds and λ "
                 "at the best α.</p>",
                 _table(["task", "measure", "ours", "paper", "ours / paper (mid-range)"], cmp_rows)]
    if logs:
        body += ["<h2>Configuration and seeds</h2>", _configuration(logs)]
    body += ["<h2>Summary</h2>", f"<pre>{html.escape(summary)}</pre>"]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>\n"
            + "\n".join(body) + "\n</body></html>\n")


def write_report(path: str | Path, text: str) -> Path:
    """Write the report atomically (temp file, fsync, rename); ``OSError`` names the file."""
    atomic_write_text(path, text, "HTML report")
    return Path(path)
