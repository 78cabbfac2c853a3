"""The real programs refuse bad input in one line, exit 2 (issue 10, part 6).

The in-process cases are in test/ros/test_refusals.py; these run ``sutton-rl`` as a user
would, so the exit status and stderr are the process's own (no pytest capture between).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.requires_ros

ROOT = Path(__file__).resolve().parents[2]
SECRET = "root:x:0:0:do-not-print-me"


def _run(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "sutton_rl.apps.cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=180, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize(("args", "want"), [
    (("learner", "--ros-args", "-p", "lambda:=2.0"), "sutton-rl learner: lambda = 2.0 is invalid: a number in [0, 1]"),
    (("learner", "--ros-args", "-p", "alpha:=nan"), "sutton-rl learner: alpha = nan is invalid: a number in (0, 100]"),
    (("plant", "--ros-args", "-p", "seed:=-5"), "sutton-rl plant: seed = -5 is invalid: an integer in [0, "),
], ids=["lambda", "alpha-nan", "plant-seed"])
def test_a_bad_parameter_is_one_line_exit_2(args, want):
    res = _run(*args)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and lines[0].startswith(want), res.stderr


def test_a_sweep_file_with_a_syntax_error_is_one_line_with_file_and_line(tmp_path):
    bad = tmp_path / "sweep.yaml"
    bad.write_text(f"name: x\n# {SECRET}\ntasks: [{{experiment: mountain_car.yaml\n")
    res = _run("sweep", str(bad), "--out", str(tmp_path / "out"), "--quiet")
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and f"{bad}:4:1: YAML syntax error" in lines[0], res.stderr
    assert SECRET not in res.stderr + res.stdout
