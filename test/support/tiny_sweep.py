"""A tiny fast-mode sweep run into a folder (seconds), for the watch tests."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

#: One task, one trace, 2 lambdas x 2 alphas, 2 runs of 3 trials: 8 journal lines.
SWEEP = """\
name: tiny
tasks:
  - {{experiment: {exp}, variant: figure6}}
traces: [replace]
lambdas: [0.0, 0.9]
alphas: [0.5, 1.0]
runs: 2
trials: 3
first_n: 3
max_steps: 400
seed: 11
batch_runs: 2
record: false
"""


def run_tiny_sweep(tmp: Path) -> Path:
    """Run the tiny sweep into ``tmp/out`` (fast mode, no recording, no figures); the folder."""
    from sutton_rl.ros.experiment_manager import main

    spec = tmp / "tiny.yaml"
    spec.write_text(SWEEP.format(exp=ROOT / "config" / "mountain_car.yaml"), encoding="utf-8")
    out = tmp / "out"
    rc = main([str(spec), "--out", str(out), "--quiet", "--no-figures", "--no-record"])
    assert rc == 0, rc
    return out
