"""Golden sweep results: a change to the compiled core leaves every number as it was, bit for bit.

``test/golden/<sweep>/results.csv`` and ``best_alpha.csv`` were written by ``sutton-rl sweep
config/sweep_<sweep>.yaml --no-record`` (fast mode) from the code of commit 7adfb39, before
the core was made faster (docs/BENCHMARKS.md, "The step kernel's cost").  The files hold
every cell's mean and standard error at full precision, so a changed random draw, a
reordered sum or a different divergence step shows.  ``sweep_small`` runs here (a few
seconds); the two Figure 6 sweeps (128 M agent-steps, about a minute on 2 cores) only with
``SUTTON_RL_SLOW_TESTS=1``::

    SUTTON_RL_SLOW_TESTS=1 .venv/bin/python -m pytest -q test/unit/test_golden.py
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "test" / "golden"
FILES = ("results.csv", "best_alpha.csv")
SLOW = pytest.mark.skipif(os.environ.get("SUTTON_RL_SLOW_TESTS") != "1",
                          reason="a Figure 6 sweep takes about a minute: set SUTTON_RL_SLOW_TESTS=1")


def _sweep(name: str, out: Path) -> None:
    cmd = [sys.executable, "-m", "sutton_rl.apps.cli", "sweep", f"config/sweep_{name}.yaml", "--out", str(out),
           "--fresh", "--no-record", "--no-figures", "--quiet"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-2000:]


@pytest.mark.slow  # a sweep in a process of its own: make test runs it, test-fast does not
@pytest.mark.parametrize("name", ["small", pytest.param("figure6_mountain_car", marks=SLOW),
                                  pytest.param("figure6_puddle_world", marks=SLOW)])
def test_sweep_results_equal_the_golden_files(name: str, tmp_path: Path) -> None:
    golden = GOLDEN / f"sweep_{name}" if name == "small" else GOLDEN / name
    _sweep(name, tmp_path)
    for f in FILES:
        got, want = (tmp_path / f).read_bytes(), (golden / f).read_bytes()
        assert got == want, f"{f} of sweep_{name} differs from {golden / f}: the core's results changed"


def test_golden_files_are_whole() -> None:
    """Every golden file has its header and one row per cell (a truncated copy would pass nothing)."""
    for d, cells in (("sweep_small", 16), ("figure6_mountain_car", 234), ("figure6_puddle_world", 198)):
        rows = (GOLDEN / d / "results.csv").read_text(encoding="utf-8").splitlines()
        assert rows[0].startswith("key,task,trace,lam,alpha") and len(rows) == cells + 1, d
        assert (GOLDEN / d / "best_alpha.csv").read_text(encoding="utf-8").startswith("task,")
