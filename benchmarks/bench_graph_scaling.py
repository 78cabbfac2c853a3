"""Graph-mode sweep throughput with 1, 2 and 4 local worker pairs, and bare ping-pong pairs.

Graph mode: :class:`sutton_rl.ros.graph_backend.GraphBackend` spawns N plant/learner pairs and
runs a batch of ``runs_per_pair x N`` runs of mountain car (the paper's Figure 4 learner:
10 tilings of 9x9, α 0.5, λ 0.9, learning), each run reseeded, configured and started over
ROS as in a sweep; the rate is the batch's agent steps over its wall time (start-up of the
processes excluded, per-run reseed/configure/start and the tail of the batch included).
Reference: 1 and 2 bare ping-pong pairs (``bench_topics.py``'s roles, each pair in its own
namespace), which exchange the same messages per step and do no work; their rate is
measured from their ``trial_summary`` stream (one per 100 steps) over a window.

Configurations are interleaved over ``--repeats`` rounds; the median is printed, with the
ratio of 2 pairs to 1 (target >= 1.2).

    python benchmarks/bench_graph_scaling.py [--repeats 3] [--runs-per-pair 3] [--trials 10]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PONG_EVERY = 100  # bench_topics.PONG_SUMMARY_EVERY


def graph_rate(pairs: int, runs_per_pair: int, trials: int) -> tuple[float, int, float]:
    """``(agent steps/s, steps, wall s)`` of one batch on ``pairs`` spawned pairs."""
    from sutton_rl.ros.graph_backend import GraphBackend, GraphConfig
    from sutton_rl.sweep.plan import plan
    from sutton_rl.sweep.spec import sweep_from_dict

    sweep = sweep_from_dict({
        "name": "bench", "tasks": [{"experiment": str(ROOT / "config" / "mountain_car.yaml")}],
        "traces": ["replace"], "lambdas": [0.9], "alphas": [0.5], "runs": runs_per_pair * pairs,
        "trials": trials, "max_steps": 5000, "seed": 1996})
    (cell,) = plan(sweep)
    with GraphBackend(GraphConfig(spawn=pairs, prefix=f"/bench{pairs}_w"), log=lambda _: None) as backend:
        t0 = time.perf_counter()
        got = backend.run_batch([cell] * sweep.runs, list(range(sweep.runs)))
        wall = time.perf_counter() - t0
    steps = sum(int(o.steps.sum()) for o in got)
    return steps / wall, steps, wall


def pong_rate(pairs: int, warmup: float, window: float) -> float:
    """Aggregate steps/s of ``pairs`` bare ping-pong pairs (namespaces /pong0, /pong1, ...)."""
    import rclpy
    from std_msgs.msg import Float64MultiArray

    from sutton_rl.processes import start, stop_all
    from sutton_rl.ros.qos import TRIAL_QOS

    me = str(ROOT / "benchmarks" / "bench_topics.py")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_scaling_observer", context=ctx)
    seen: list[float] = []
    for k in range(pairs):
        node.create_subscription(Float64MultiArray, f"/pong{k}/trial_summary",
                                 lambda m: seen.append(time.monotonic()), TRIAL_QOS)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    procs = [start([sys.executable, me, "--role", role, "--ros-args", "-r", f"__ns:=/pong{k}"], os.devnull)
             for k in range(pairs) for role in ("pong-plant", "pong-agent")]
    try:
        deadline = time.monotonic() + 60
        while len(seen) < pairs and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
        if len(seen) < pairs:
            raise RuntimeError("the ping-pong pairs did not start within 60 s")
        t_start = time.monotonic() + warmup
        t_end = t_start + window
        while time.monotonic() < t_end + 0.3:
            ex.spin_once(timeout_sec=0.05)
        inside = [t for t in seen if t_start <= t <= t_end]
        return len(inside) * PONG_EVERY / window
    finally:
        stop_all(procs, grace=10.0)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--pairs", default="1,2,4", help="graph-mode pair counts (default 1,2,4)")
    ap.add_argument("--pong", default="1,2", help="ping-pong pair counts (default 1,2)")
    ap.add_argument("--runs-per-pair", type=int, default=3)
    ap.add_argument("--trials", type=int, default=10, help="trials per run (default 10)")
    ap.add_argument("--warmup", type=float, default=2.0, help="ping-pong: seconds after the first summary")
    ap.add_argument("--window", type=float, default=4.0, help="ping-pong: measurement window (s)")
    args = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(60 + os.getpid() % 40))
    if not os.environ.get("AMENT_PREFIX_PATH") and (Path(sys.prefix) / "share" / "ament_index").is_dir():
        os.environ["AMENT_PREFIX_PATH"] = sys.prefix
    graph_n = [int(x) for x in args.pairs.split(",") if x]
    pong_n = [int(x) for x in args.pong.split(",") if x]
    rates: dict[str, list[float]] = {}
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start", flush=True)
    for i in range(args.repeats):
        for n in graph_n:
            rate, steps, wall = graph_rate(n, args.runs_per_pair, args.trials)
            rates.setdefault(f"graph {n}", []).append(rate)
            print(f"  round {i + 1}/{args.repeats} graph mode, {n} pairs: {rate:8.0f} agent-steps/s "
                  f"({steps} steps in {wall:.1f} s)", flush=True)
        for n in pong_n:
            rate = pong_rate(n, args.warmup, args.window)
            rates.setdefault(f"pong {n}", []).append(rate)
            print(f"  round {i + 1}/{args.repeats} ping-pong, {n} pairs:  {rate:8.0f} steps/s", flush=True)
    med = {k: statistics.median(v) for k, v in rates.items()}
    print(f"medians over {args.repeats} rounds ({os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} now):")
    for k, v in med.items():
        base = med.get(f"{k.split()[0]} 1")
        print(f"  {k + ' pair' + ('s' if not k.endswith(' 1') else ''):<16} {v:8.0f} steps/s"
              + (f"  ({v / base:.2f} x 1 pair)" if base else ""))
    if "graph 1" in med and "graph 2" in med:
        print(f"graph mode, 2 pairs / 1 pair: {med['graph 2'] / med['graph 1']:.2f} (target >= 1.20)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
