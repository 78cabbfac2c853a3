"""The batched runner's CPU cost in this tree and in a baseline commit, alternated in one run.

Usage (from the repository root)::

    .venv/bin/python benchmarks/bench_tree_ab.py                  # this tree against 7adfb39
    .venv/bin/python benchmarks/bench_tree_ab.py --base HEAD~1 --repeats 8
    .venv/bin/python benchmarks/bench_tree_ab.py --base-tree /tmp/before   # an exported tree

The baseline commit is exported with ``git archive`` into a temporary folder (removed at
the end).  Each repetition runs one child process per tree, in alternating order
(``PYTHONPATH`` = the tree, its own numba cache folder, one numba thread unless
``--threads``) on the workload of ``benchmarks/bench_core.py``'s runner line: mountain
car, 10 tilings of 9×9, α 0.5, λ 0.9, replacing traces (``config/mountain_car.yaml``),
60 runs × 100 trials, after a warm-up call that loads the compiled code (each tree is
compiled once, untimed, before the repetitions).  A child reports the CPU seconds it
spent in the runs (``time.process_time``: every thread of the child) per million
agent-steps, and the steps it took (the same in both trees when the change keeps the
results).  CPU time alternated in one run is robust to other jobs on a shared machine;
the median ratio is the figure, the load average (``os.getloadavg``) is printed with it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BASE = "7adfb39"

#: The child: bench_core.py's runner workload, timed in CPU seconds of this process.
CHILD = r"""
import sys, time
from sutton_rl.experiment import load_experiment
from sutton_rl.runner import run
runs, trials, threads = (int(v) for v in sys.argv[1:4])
exp = load_experiment("config/mountain_car.yaml")
run(exp.task, exp.agent, 2, [0, 1], threads=threads)  # load the compiled code
t0 = time.process_time()
res = run(exp.task, exp.agent, trials, list(range(runs)), threads=threads)
t1 = time.process_time()
print((t1 - t0) / (res.total_steps / 1e6), res.total_steps)
"""


def export_tree(commit: str, into: Path) -> Path:
    """``git archive`` of ``commit`` (of this repository) unpacked into ``into``."""
    archive = into / "tree.tar"
    with open(archive, "wb") as fh:
        subprocess.run(["git", "-C", str(ROOT), "archive", commit], stdout=fh, check=True)
    tree = into / "tree"
    tree.mkdir()
    with tarfile.open(archive) as tar:
        tar.extractall(tree, filter="data")
    archive.unlink()
    return tree


def measure(tree: Path, cache: Path, runs: int, trials: int, threads: int) -> tuple[float, int]:
    """One child run in ``tree``: (CPU s per M agent-steps, agent steps)."""
    env = dict(os.environ, PYTHONPATH=str(tree), SUTTON_RL_CACHE_DIR=str(cache), NUMBA_NUM_THREADS=str(threads))
    env.pop("NUMBA_CACHE_DIR", None)
    env.pop("_SUTTON_RL_NUMBA_CACHE", None)
    out = subprocess.run([sys.executable, "-c", CHILD, str(runs), str(trials), str(threads)], cwd=tree, env=env,
                         capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"bench_tree_ab: the child in {tree} failed: {out.stderr.strip().splitlines()[-1:]}")
    cost, steps = out.stdout.split()[-2:]
    return float(cost), int(steps)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = p.add_mutually_exclusive_group()
    g.add_argument("--base", default=DEFAULT_BASE, help=f"baseline commit, exported by git archive (default {DEFAULT_BASE})")
    g.add_argument("--base-tree", type=Path, help="a baseline source tree already on disk instead")
    p.add_argument("--tree", type=Path, default=ROOT, help="the tree measured against it (default: this one)")
    p.add_argument("--repeats", type=int, default=6, help="alternated repetitions (default 6)")
    p.add_argument("--runs", type=int, default=60)
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--threads", type=int, default=1, help="numba threads per child (default 1)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_tree_ab-") as tmp:
        tmp_path = Path(tmp)
        base = args.base_tree.resolve() if args.base_tree else export_tree(args.base, tmp_path)
        new = args.tree.resolve()
        trees = {"base": base, "new": new}
        caches = {k: tmp_path / f"cache-{k}" for k in trees}
        for k, tree in trees.items():  # compile each tree once, untimed
            measure(tree, caches[k], 1, 1, args.threads)
        cost: dict[str, list[float]] = {"base": [], "new": []}
        steps: dict[str, set[int]] = {"base": set(), "new": set()}
        for rep in range(args.repeats):
            order = ("base", "new") if rep % 2 == 0 else ("new", "base")
            for k in order:
                c, s = measure(trees[k], caches[k], args.runs, args.trials, args.threads)
                cost[k].append(c)
                steps[k].add(s)
    label = args.base_tree or args.base
    ratios = [b / n for b, n in zip(cost["base"], cost["new"])]
    for k, name in (("base", f"base ({label})"), ("new", f"new ({new})")):
        print(f"{name}: median {statistics.median(cost[k]):.4f}, min {min(cost[k]):.4f} CPU-s per M agent-steps "
              f"over {args.repeats}; steps {sorted(steps[k])}")
    print(f"speed-up base / new: median of medians {statistics.median(cost['base']) / statistics.median(cost['new']):.3f}, "
          f"median of paired ratios {statistics.median(ratios):.3f} (pairs {', '.join(f'{r:.2f}' for r in ratios)}); "
          f"same steps: {steps['base'] == steps['new']}")
    print(f"load average at the end: {', '.join(f'{v:.1f}' for v in os.getloadavg())} ({os.cpu_count()} CPUs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
