"""The recorder's cost to one learning pair, alternated on that pair (not a fresh pair per variant).

A mountain-car pair (plant and learner processes, lock-step, ``max_steps`` 300) learns on a
ROS domain of its own for the whole run; windows of ``--window`` s alternate (the order
reversed every round) between no recorder, this tree's ``sutton-rl record`` of every contract
topic, one of a topic nobody publishes (what a third DDS process costs alone), a listener that
takes every per-step message as the recorder does and records none (what their delivery to a
third process and rclpy's take cost: the floor of any recorder process) and, with
``--other TREE``, another tree's recorder of every contract topic (e.g. ``git archive fac9f84``
unpacked somewhere). Each recorder is started ``--settle`` s before its window. The pair's
rate is the steps of the trial summaries that arrive in a window over its length; each
recorder's CPU is read from ``/proc/<pid>/stat``. Prints the medians and their ratios to
no recorder (issue 22's target for this tree's full recorder: >= 0.8); exits 0 either way.

    python benchmarks/bench_recorder_ab.py [--rounds 4] [--window 6] [--other /tmp/oldtree]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_watch import CLI, Steps, cpu_s  # noqa: E402

from sutton_rl import contract  # noqa: E402
from sutton_rl.processes import start, stop_all  # noqa: E402
from sutton_rl.ros import domain  # noqa: E402

LISTENER = "takes the per-step topics, records none"
EVERY = "[" + ", ".join(contract.STEP_TOPICS + contract.TRIAL_TOPICS + contract.VIEW_TOPICS) + "]"


def _listener() -> None:
    """The listener role: the recorder's raw, polled subscriptions of the per-step topics, taken and dropped."""
    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.executors import SingleThreadedExecutor

    from sutton_rl.ros import qos
    from sutton_rl.ros.main import spin_until_stopped
    from sutton_rl.ros.recorder import POLL_PERIOD, _message_class, _Polled

    rclpy.init()
    node = rclpy.create_node("bench_listener")
    polled = _Polled()
    subs = [node.create_subscription(_message_class(contract.TOPICS[t].type), t, lambda *_: None,
                                     qos.recorder_profile(t), raw=True, callback_group=polled)
            for t in contract.STEP_TOPICS]

    def poll() -> None:
        for sub in subs:
            with sub.handle:
                while sub.handle.take_message(sub.msg_type, True) is not None:
                    pass

    node.create_timer(POLL_PERIOD, poll, clock=Clock(clock_type=ClockType.STEADY_TIME))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spin_until_stopped(node, executor)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--window", type=float, default=6.0)
    ap.add_argument("--settle", type=float, default=4.0, help="seconds between a recorder's start and its window")
    ap.add_argument("--other", type=Path, help="another tree whose recorder to measure too")
    ap.add_argument("--role", choices=["listener"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "listener":
        _listener()
        return 0
    variants: dict[str, tuple[Path, str] | None] = {
        "no recorder": None, "every topic": (ROOT, EVERY), "a topic nobody publishes": (ROOT, "[nothing_here]"),
        LISTENER: (ROOT, "")}
    if args.other is not None:
        variants[f"every topic, {args.other}"] = (args.other.resolve(), EVERY)
    out = Path(tempfile.mkdtemp(prefix="bench_recorder_ab_"))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rates: dict[str, list[float]] = {k: [] for k in variants}
    cores: dict[str, list[float]] = {k: [] for k in variants}
    with domain.reserve() as d:
        penv = {**env, "ROS_DOMAIN_ID": str(d.domain)}
        pair = [start(CLI + ["plant", "--ros-args", "-p", "task:=mountain_car", "-p", "seed:=1"],
                      out / "plant.log", env=penv, cwd=ROOT),
                start(CLI + ["learner", "--ros-args", "-p", "trials:=0", "-p", "seed:=1", "-p", "max_steps:=300"],
                      out / "learner.log", env=penv, cwd=ROOT)]
        steps = Steps(d.domain)
        try:
            time.sleep(8.0)  # discovery, compilation, the first trials
            for r in range(args.rounds):
                order = list(variants.items())
                for k, (name, spec) in enumerate(order if r % 2 == 0 else order[::-1]):
                    rec = None
                    if spec is not None:
                        tree, topics = spec
                        cmd = ([sys.executable, __file__, "--role", "listener"] if name == LISTENER else CLI + [
                            "record", "--ros-args", "-p", f"directory:={out}/rec_{r}_{k}", "-p", f"topics:={topics}"])
                        rec = start(cmd, out / f"rec_{r}_{k}.log", env={**penv, "PYTHONPATH": str(tree)}, cwd=tree)
                        time.sleep(args.settle)
                    c0, s0, t0 = (cpu_s(rec.pid) if rec else 0.0), steps.count(), time.monotonic()
                    time.sleep(args.window)
                    c1, s1, t1 = (cpu_s(rec.pid) if rec else 0.0), steps.count(), time.monotonic()
                    if rec is not None:
                        stop_all([rec], grace=10.0)
                    rates[name].append((s1 - s0) / (t1 - t0))
                    cores[name].append((c1 - c0) / (t1 - t0))
                    print(f"round {r} {name:>40}: {rates[name][-1]:7,.0f} steps/s, recorder {cores[name][-1]:.2f} "
                          "of a core", flush=True)
        finally:
            steps.close()
            stop_all(pair, grace=10.0)
    base = statistics.median(rates["no recorder"])
    for name in variants:
        med = statistics.median(rates[name])
        print(f"{name:>40}: median {med:7,.0f} steps/s, ratio {med / base:.2f}, recorder "
              f"{statistics.median(cores[name]):.2f} of a core")
    print(f"{os.cpu_count()} cores; load average {open('/proc/loadavg').read().split()[0]}")
    return 0  # a report: make bench runs every benchmark (bench_topics.py does the same)


if __name__ == "__main__":
    sys.exit(main())
