"""The HTML report (``sutton-rl analyze … --html FILE``): self-contained, every figure an inline SVG that
parses, no external reference, a size bound; rendered by headless Chromium (skipped with the reason where
there is none); the paper's numbers are package data and docs/REPLICATION.md and docs/PAPER.md agree with them."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import replace
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from sutton_rl.apps.analyze import main as analyze
from sutton_rl.experiment import load_experiment
from sutton_rl.results.paper import figure7
from sutton_rl.results.report import inline_svg
from sutton_rl.runner import run

ROOT = Path(__file__).resolve().parents[2]
#: A report of a small sweep is a few MB at most (measured: see the test); far more means a figure went wrong.
MAX_BYTES = 8_000_000


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """A recorded 2 λ × 2 α mountain-car sweep (runner, 2 runs × 6 trials per cell) and its HTML report."""
    from sutton_rl.mcap.metadata import experiment_metadata
    from sutton_rl.mcap.recording import Recording

    d = tmp_path_factory.mktemp("report")
    exp = load_experiment(ROOT / "config" / "mountain_car.yaml", "figure6")
    task = replace(exp.task, max_steps=1000)
    seeds = exp.run_seeds()[:2]
    for lam in (0.0, 0.9):
        for alpha in (0.3, 0.9):
            agent = replace(exp.agent, lam=lam, alpha=alpha)
            meta = experiment_metadata(task, agent, 6, exp.seed, seeds, mode="inprocess", label="cell")
            with Recording(d / "logs", f"cell_{lam}_{alpha}", meta) as rec:
                run(task, [agent] * 2, 6, seeds, recorder=rec)
    out = d / "report.html"
    assert analyze([str(d / "logs"), "--html", str(out)]) == 0
    return out, seeds


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.refs: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        for k, v in attrs:
            if k in ("src", "href", "xlink:href", "action", "srcset") and v and not v.startswith(("#", "data:")):
                self.refs.append(f"{tag} {k}={v}")


@pytest.mark.slow  # the module's report of recorded cells: ~5 s
def test_the_report_is_self_contained_html_with_parsing_svg_figures(report):
    path, seeds = report
    text = path.read_text(encoding="utf-8")
    assert 10_000 < len(text.encode()) < MAX_BYTES
    page = _Page()
    page.feed(text)
    page.close()
    assert page.tags[0] == "html" and "script" not in page.tags and "img" not in page.tags and "link" not in page.tags
    assert page.refs == []
    # No URL but the XML namespaces' names; no CSS url() but a fragment.
    urls = set(re.findall(r"https?://[^\s\"'<>)]+", text))
    assert urls <= {"http://www.w3.org/2000/svg", "http://www.w3.org/1999/xlink"}, urls
    assert all(u.startswith("#") for u in re.findall(r"url\(([^)]*)\)", text))
    svgs = re.findall(r"<svg\b.*?</svg>", text, flags=re.S)
    # curves, sweep, best alpha, one value surface per cell (4)
    assert len(svgs) >= 7 and len(svgs) == text.count("<figure>")
    ids: list[str] = []
    for svg in svgs:
        root = ET.fromstring(svg)
        assert root.tag.endswith("svg") and len(list(root.iter())) > 50
        ids += [e.get("id") for e in root.iter() if e.get("id")]
    assert len(ids) == len(set(ids)), "ids must be unique across the page's figures"
    for h in ("Sweep table", "Best α per trace and λ", "Against the paper (Figure 7)", "Configuration and seeds"):
        assert f"<h2>{h}</h2>" in text
    assert json.dumps(list(seeds)) in text  # the run seeds
    assert "550–700" in text  # the paper's mountain-car range, from package data


def test_inline_svg_prefixes_ids_and_their_references():
    svg = '<?xml version="1.0"?><svg xmlns="http://www.w3.org/2000/svg"><defs><path id="a"/></defs>' \
          '<use href="#a"/><g clip-path="url(#a)"/></svg>'
    out = inline_svg(svg, "f3")
    assert out.startswith("<svg") and 'id="f3-a"' in out and 'href="#f3-a"' in out and "url(#f3-a)" in out
    with pytest.raises(ValueError):
        inline_svg("<html/>", "x")


def test_analyze_needs_an_output():
    assert analyze(["nothing.mcap"]) == 2


def test_replication_and_paper_docs_state_the_packaged_numbers():
    """The paper's Figure 7 ranges are package data; the two documents say the same numbers."""
    paper = figure7()
    assert set(paper) == {"mountain_car", "puddle_world", "random_walk", "cart_pole"}
    rep = (ROOT / "docs" / "REPLICATION.md").read_text(encoding="utf-8")
    doc = re.sub(r"\s+", " ", (ROOT / "docs" / "PAPER.md").read_text(encoding="utf-8"))
    for task in ("mountain_car", "puddle_world"):
        p = paper[task]
        assert f"about {p.low:g}–{p.high:g}" in rep, task
        assert f"between about {p.low:g} and {p.high:g}" in doc, task
    for task in ("random_walk", "cart_pole"):
        p = paper[task]
        assert f"between about {p.low:g} and {p.high:g}" in doc, task


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


@pytest.mark.slow  # the module's report of recorded cells: ~5 s
def test_the_report_renders_in_headless_chromium(report, tmp_path):
    browser = _chromium()
    if browser is None:
        pytest.skip("no chromium on PATH (CI installs Debian's: apt-get install -y chromium)")
    path, _ = report
    shot = tmp_path / "shot.png"
    proc = subprocess.run(
        [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run",
         f"--user-data-dir={tmp_path / 'profile'}", "--enable-logging=stderr", "--v=0",
         "--window-size=1200,2400", f"--screenshot={shot}", path.as_uri()],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    console = [ln for ln in proc.stderr.splitlines() if "CONSOLE" in ln or "Uncaught" in ln]
    assert console == [], console
    from matplotlib.image import imread

    img = imread(shot)
    assert img.shape[0] >= 2000 and img.shape[1] >= 1000
    gray = img[..., :3].mean(axis=2)
    dark = (gray < 0.5).mean()
    assert 0.005 < dark < 0.5, f"{dark:.4f} of the screenshot is dark: blank or broken"
    assert np.unique((gray * 255).astype(int)).size > 20  # figures, not one flat colour
