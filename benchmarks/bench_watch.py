"""What ``sutton-rl watch`` costs a learning pair: its steps/s with and without watch, and watch's CPU.

A mountain-car pair (plant and learner processes, lock-step, ``max_steps`` 200 so trials are
short, ``snapshot_every`` 10 so the value images flow too) learns on a ROS domain of its own.
Windows of ``--window`` s alternate without and with a ``sutton-rl watch`` process following the
pair's trial-level channels (``learning_curve``, both value images, ``trial_summary``; no per-step
channels) and a Foxglove WebSocket client subscribed to all of them (the order swaps every
round).  The pair's rate is the steps of the trial summaries that arrive in a window over its
length; watch's CPU is its user + system time (``/proc/<pid>/stat``) over the window, per
1,000 steps of the pair.  Each window begins ``--settle`` s after watch's client has its
channels, or after watch has ended (a participant joining or leaving costs the pair's
processes DDS discovery work that is not watch following).  Target: with / without >= 0.9.

    python benchmarks/bench_watch.py [--rounds 3] [--window 10] [--settle 3]

Every process is started through :mod:`sutton_rl.processes` and ended by its PID.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "test" / "support"))

from sutton_rl.processes import start, stop_all  # noqa: E402
from sutton_rl.ros import domain  # noqa: E402
from sutton_rl.ros.watch import PAIR_TOPICS  # noqa: E402

CLI = [sys.executable, "-m", "sutton_rl.apps.cli"]
TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK  # utime, stime


class Steps:
    """Steps of the pair's trial summaries, counted as they arrive (an rclpy node in its own thread)."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float64MultiArray

        from sutton_rl.ros.qos import TRIAL_QOS

        self.total = 0
        self._lock = threading.Lock()
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("bench_steps", context=self.ctx)
        self.node.create_subscription(Float64MultiArray, "/trial_summary", self._on, TRIAL_QOS)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on(self, msg) -> None:
        with self._lock:
            self.total += int(msg.data[2])

    def _spin(self) -> None:
        while not self._stop:
            self.ex.spin_once(timeout_sec=0.1)

    def count(self) -> int:
        with self._lock:
            return self.total

    def close(self) -> None:
        import rclpy

        self._stop = True
        self.thread.join(5)
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--window", type=float, default=10.0)
    ap.add_argument("--settle", type=float, default=3.0,
                    help="seconds between watch's start (or end) and a window")
    ap.add_argument("--port", type=int, default=18765)
    args = ap.parse_args()
    from foxglove_client import FoxgloveClient

    out = Path(tempfile.mkdtemp(prefix="bench_watch_"))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rates: dict[str, list[float]] = {"without": [], "with": []}
    cpu_per_k: list[float] = []
    with domain.reserve() as d:
        penv = {**env, "ROS_DOMAIN_ID": str(d.domain)}
        pair = [start(CLI + ["plant", "--ros-args", "-p", "task:=mountain_car", "-p", "seed:=7"],
                      out / "plant.log", env=penv, cwd=ROOT),
                start(CLI + ["learner", "--ros-args", "-p", "config_file:=mountain_car.yaml", "-p", "trials:=1000000",
                             "-p", "max_steps:=200", "-p", "snapshot_every:=10", "-p", "seed:=7"],
                      out / "learner.log", env=penv, cwd=ROOT)]
        steps = Steps(d.domain)
        watch = None
        try:
            time.sleep(8.0)  # discovery, compilation, the first trials
            for r in range(args.rounds):
                for mode in (("without", "with") if r % 2 == 0 else ("with", "without")):
                    watch = client = None
                    if mode == "with":
                        watch = start(CLI + ["watch", "--ros-args", "-p", f"port:={args.port}",
                                             "-p", "namespaces:=[/]"], out / f"watch{r}.log", env=penv, cwd=ROOT)
                        end = time.monotonic() + 60.0  # a loaded machine starts a process slowly
                        while True:
                            assert watch.poll() is None, (out / f"watch{r}.log").read_text()
                            client = FoxgloveClient(args.port)
                            time.sleep(1.0)
                            if client.topics() >= {f"/{t}" for t in PAIR_TOPICS}:
                                break
                            client.close()
                            assert time.monotonic() < end, (client.topics(), client.errors)
                    time.sleep(args.settle)
                    c0, s0, t0 = (cpu_s(watch.pid) if watch else 0.0), steps.count(), time.monotonic()
                    time.sleep(args.window)
                    c1, s1, t1 = (cpu_s(watch.pid) if watch else 0.0), steps.count(), time.monotonic()
                    rate = (s1 - s0) / (t1 - t0)
                    rates[mode].append(rate)
                    line = f"round {r} {mode:>7} watch: {rate:,.0f} steps/s"
                    if watch:
                        got = {t: len(client.got(t)) for t in sorted(client.topics())}
                        cpu_per_k.append(1000.0 * (c1 - c0) / max(s1 - s0, 1) * 1000.0)
                        line += f"; watch CPU {c1 - c0:.2f} s ({cpu_per_k[-1]:.2f} ms per 1,000 steps); client got {got}"
                        client.close()
                        stop_all([watch], grace=10.0)
                        watch = None
                    print(line, flush=True)
        finally:
            steps.close()
            stop_all(pair + ([watch] if watch is not None else []), grace=10.0)
    with_, without = statistics.median(rates["with"]), statistics.median(rates["without"])
    print(f"median: without watch {without:,.0f} steps/s, with watch {with_:,.0f} steps/s, "
          f"ratio {with_ / without:.3f} (target >= 0.9); watch CPU median {statistics.median(cpu_per_k):.2f} ms "
          f"per 1,000 steps; {os.cpu_count()} cores; load average {open('/proc/loadavg').read().split()[0]}")
    return 0 if with_ / without >= 0.9 else 1


if __name__ == "__main__":
    sys.exit(main())
