"""``sutton-rl demo``: the main job, end to end, in about a minute.

Starts three processes talking over real DDS topics (docs/TOPICS.md), on this host only:
a plant node (mountain car by default), the learner node, and the recorder node writing
every trial and every step to MCAP.  Shows progress while the learner learns, then reads
the recording back with the offline analysis and prints a summary and the figures it drew
(learning curve, learned cost-to-goal surface).  Finally it reruns the same seed in the
in-process runner and checks that it took exactly the same steps (the determinism
contract of docs/PAPER.md).

Without ROS 2 (no rclpy) it says so and runs the in-process learner only.

SIGINT (Ctrl-C), SIGTERM and SIGHUP end it in order (the processes stopped by their PIDs,
the learner first), with one line naming what was kept (the recording, the weights, the
figures, the logs written by this run) and the shell's status for that signal, 128 + its
number (130 for Ctrl-C).  If the demo itself is killed (SIGKILL), its processes get SIGTERM
from the kernel and end on their own (docs/RECORDING.md, "Stopping the demo").
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sutton_rl.core.records import END_NAMES
from sutton_rl.experiment import ExperimentConfig, find_config, load_experiment
from sutton_rl.folder_lock import FolderBusy, FolderLock
from sutton_rl.processes import Stopped, StopSignals

BARS = " ▁▂▃▄▅▆▇█"


def sparkline(values: np.ndarray, width: int = 60) -> str:
    """Log-scaled bar characters for ``values`` (averaged into ``width`` bins)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return ""
    bins = np.array_split(v, min(width, v.size))
    means = np.log10(np.maximum([b.mean() for b in bins], 1.0))
    top = max(means.max(), 1e-9)
    return "".join(BARS[1 + int(round(m / top * (len(BARS) - 2)))] for m in means)


def _print_curve(steps: np.ndarray, ended: np.ndarray, label: str) -> None:
    n = len(steps)
    print(f"\n{label}: steps per trial, {n} trials (log scale, first -> last)")
    print(f"  {sparkline(steps)}")
    q = max(1, n // 10)
    print(
        f"  first {q} trials: mean {steps[:q].mean():.0f} steps;  last {q}: mean {steps[-q:].mean():.0f} steps;  "
        + ", ".join(f"{int((ended == k).sum())} {name}" for k, name in END_NAMES.items())
    )


def _experiment(args) -> ExperimentConfig:
    return load_experiment(find_config(f"{args.task}.yaml"))


def analyse(out: Path) -> None:
    """Draw the figures from the recording and print the analysis summary."""
    from sutton_rl.apps import analyze

    rc = analyze.main([str(out / "mcap"), "--out", str(out / "figures"), "--figures", "curves,value"])
    if rc == 0:
        figs = sorted((out / "figures").glob("*.png"))
        print("figures: " + ", ".join(str(p) for p in figs))


def kept(out: Path, since: float) -> list[str]:
    """What the demo wrote into ``out`` since ``since`` (``time.time()``), named for a person."""
    def fresh(pattern: str) -> list[Path]:
        found = []
        for p in sorted(out.glob(pattern)):
            try:
                if p.is_file() and p.stat().st_mtime >= since:
                    found.append(p)
            except OSError:  # gone meanwhile
                pass
        return found

    what = []
    for pattern, one, many in (("mcap/*.mcap", "the recording", "the recordings"),
                               ("weights.npz", "the weights", "the weights"),
                               ("figures/*.png", "the figure", "the figures"),
                               ("*.log", "the log", "the logs")):
        files = fresh(pattern)
        if len(files) == 1:
            what.append(f"{one} {files[0]}")
        elif files:
            what.append(f"{many} {out / pattern} ({len(files)} files)")
    return what


#: Seconds the files' times may lag ``time.time()`` (the kernel stamps them with a coarse clock).
_CLOCK_SLACK_S = 1.0


def ended_in_order(out: Path, demo: Callable[[StopSignals], int]) -> int:
    """Run ``demo(stop)`` with SIGINT, SIGTERM and SIGHUP ending it in order (:class:`StopSignals`).

    A signal unwinds the demo (its processes are stopped in its ``finally`` blocks) and is
    answered with one line saying what was kept in ``out``, and status 128 + its number.
    """
    since = time.time() - _CLOCK_SLACK_S
    with StopSignals() as stop:
        try:
            return demo(stop)
        except Stopped as sig:
            what = kept(out, since)
            line = (f"demo: stopped by {sig.name}; kept: {'; '.join(what)}" if what
                    else f"demo: stopped by {sig.name} before it wrote anything into {out}")
            try:
                print(("\n" if sys.stdout.isatty() else "") + line, flush=True)
            except OSError:  # no terminal any more (SIGHUP): the status says it
                pass
            return sig.exit_status


def main(argv: list[str] | None = None) -> int:
    """``sutton-rl demo``."""
    ap = argparse.ArgumentParser(prog="sutton-rl demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="mountain_car", choices=["mountain_car", "puddle_world", "acrobot"])
    ap.add_argument("--trials", type=int, default=40, help="trials to learn (default 40)")
    ap.add_argument("--seed", type=int, default=1996)
    ap.add_argument("--out", default="runs/demo", help="output directory (default runs/demo)")
    ap.add_argument("--inprocess", action="store_true", help="skip ROS: in-process learner only")
    ap.add_argument("--timeout", type=float, default=600.0, help="give up after this many seconds")
    args = ap.parse_args(argv)
    if args.trials < 1:
        ap.error(f"--trials {args.trials}: at least 1")
    out = Path(args.out).resolve()
    try:  # one writer per folder: held until main returns (the kernel releases it however the demo ends)
        _folder_lock = FolderLock(out, "sutton-rl demo")
    except FolderBusy as exc:
        print(f"sutton-rl demo: {exc}", file=sys.stderr)
        return 2
    return ended_in_order(out, lambda stop: _demo(args, out, stop, _folder_lock.fileno()))


def _demo(args: argparse.Namespace, out: Path, stop: StopSignals, folder_fd: int) -> int:
    """The demo proper, once its options are checked and its folder is ours."""
    exp = _experiment(args)
    print(f"sutton_rl demo: {exp.task.name}, {args.trials} trials, seed {args.seed}, Sarsa(lambda) "
          f"alpha={exp.agent.alpha} lambda={exp.agent.lam} trace={exp.agent.trace}, "
          f"{exp.agent.tiles.n_tilings} tilings")
    from sutton_rl.runner import run

    ros = not args.inprocess
    if ros:
        try:
            from sutton_rl.ros.demo_graph import run_graph
        except ImportError:
            print("rclpy is not importable (no ROS 2 here): running the in-process learner only")
            ros = False
    t = time.perf_counter()
    res = run(exp.task, exp.agent, args.trials, [args.seed])
    t_inproc = time.perf_counter() - t
    if not ros:
        _print_curve(res.steps[0], res.ended[0], "in-process runner")
        print(f"  {res.total_steps} steps in {t_inproc:.2f} s")
        return 0
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    t = time.perf_counter()  # run_graph picks the ROS domain: one no other node on this machine uses
    # The children hold the folder's lock with us: a SIGKILLed demo's recorder still writes into it.
    steps, ended = run_graph(exp, args, out, stop, keep_fds=(folder_fd,))
    wall = time.perf_counter() - t
    _print_curve(steps, ended, "plant + learner over DDS")
    print(f"  {steps.sum()} steps in {wall:.1f} s (including process start-up)")
    same = len(steps) == args.trials and np.array_equal(steps, res.steps[0])
    verdict = "identical steps per trial" if same else "DIFFERENT steps: " + str(res.steps[0][:10])
    print(f"in-process runner, same seed: {verdict}")
    print()
    analyse(out)
    print(f"recording: {out / 'mcap'} (read it with `sutton-rl analyze {out / 'mcap'} --out DIR`)")
    return 0 if same else 1
