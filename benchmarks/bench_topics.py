"""Lock-step rate over DDS: plant node + learner node against a bare ping-pong.

Both run as two separate processes on this machine and exchange the same messages per
step on the same topics with the same types (``action`` Int64MultiArray one way,
``reward`` then ``state`` Float64MultiArray the other way) and QoS.  The ping-pong does no
work; the plant/learner pair simulates mountain car and learns it (Sarsa(λ), the paper's
Figure 4 settings).  Runs are interleaved (ping-pong, pair, ping-pong, …) and each rate
is measured over the same window from the ``trial_summary`` stream (the ping-pong
publishes one summary per 100 steps), after a warm-up.  Prints the median of the runs and
the ratio, the figure docs/BENCHMARKS.md quotes (target: pair >= 0.8 x ping-pong).  A third
variant runs the pair with the recorder node recording every step and trial to MCAP
(target: at most 20 % slower than the unrecorded pair: recorded / unrecorded >= 0.8).
Each run also prints the CPU each process used over the window, in cores (the recorder first).

    python benchmarks/bench_topics.py [--repeats 5] [--window 4]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

# Roles of the bare ping-pong, run as subprocesses of this file.
PONG_SUMMARY_EVERY = 100


def _pong_plant() -> None:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Float64MultiArray, Int64MultiArray

    from sutton_rl.ros.main import spin_until_stopped
    from sutton_rl.ros.qos import STEP_QOS

    rclpy.init()
    node = rclpy.create_node("pong_plant")
    state = Float64MultiArray(data=[0.0, 0.0, 0.0, 1.0, -0.5, 0.0])
    reward = Float64MultiArray(data=[0.0, 0.0, -1.0])
    sp = node.create_publisher(Float64MultiArray, "state", STEP_QOS)
    rp = node.create_publisher(Float64MultiArray, "reward", STEP_QOS)

    def on_action(msg: Int64MultiArray) -> None:
        k, t, a = msg.data
        reward.data[1] = t + 1
        rp.publish(reward)
        state.data[1] = t + 1
        sp.publish(state)

    node.create_subscription(Int64MultiArray, "action", on_action, STEP_QOS)
    ex = EventsExecutor()
    ex.add_node(node)
    spin_until_stopped(node, ex)


def _pong_agent() -> None:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Float64MultiArray, Int64MultiArray

    from sutton_rl.ros.main import spin_until_stopped
    from sutton_rl.ros.qos import STEP_QOS, TRIAL_QOS

    rclpy.init()
    node = rclpy.create_node("pong_agent")
    ap = node.create_publisher(Int64MultiArray, "action", STEP_QOS)
    summ = node.create_publisher(Float64MultiArray, "trial_summary", TRIAL_QOS)
    action = Int64MultiArray(data=[0, 0, 1])
    got = {"reward": -1, "n": 0}

    def on_reward(msg: Float64MultiArray) -> None:
        got["reward"] = msg.data[1]

    def on_state(msg: Float64MultiArray) -> None:
        t = int(msg.data[1])
        action.data[1] = t
        ap.publish(action)
        got["n"] += 1
        if got["n"] % PONG_SUMMARY_EVERY == 0:
            summ.publish(Float64MultiArray(data=[0.0, 0.0, float(PONG_SUMMARY_EVERY), 0.0, 1.0]))

    node.create_subscription(Float64MultiArray, "reward", on_reward, STEP_QOS)
    node.create_subscription(Float64MultiArray, "state", on_state, STEP_QOS)

    def kick() -> None:
        if ap.get_subscription_count() > 0 and got["n"] == 0:
            ap.publish(action)

    node.create_timer(0.5, kick)  # start (and restart, should the first message be lost)
    ex = EventsExecutor()
    ex.add_node(node)
    spin_until_stopped(node, ex)


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system, all threads) a process has used so far (Linux /proc; 0 elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _measure(commands: list[list[str]], warmup: float, window: float) -> tuple[float, list[float]]:
    """Start ``commands``; return steps/s from trial_summary over ``window`` after ``warmup``, and
    each command's CPU use over the same window (cores: CPU seconds per second)."""
    import rclpy
    from std_msgs.msg import Float64MultiArray

    from sutton_rl.processes import start, stop_all
    from sutton_rl.ros.qos import TRIAL_QOS

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_observer", context=ctx)
    seen: list[tuple[float, float]] = []
    node.create_subscription(
        Float64MultiArray, "trial_summary", lambda m: seen.append((time.monotonic(), m.data[2])), TRIAL_QOS
    )
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    procs = [start(c, os.devnull) for c in commands]
    try:
        deadline = time.monotonic() + 60
        while not seen and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
        if not seen:
            raise RuntimeError(f"no trial_summary within 60 s from {commands}")
        t_start = time.monotonic() + warmup
        t_end = t_start + window
        while time.monotonic() < t_start:
            ex.spin_once(timeout_sec=0.05)
        cpu0, c0 = [_cpu_s(p.pid) for p in procs], time.monotonic()
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        cpu = [(_cpu_s(p.pid) - a) / (time.monotonic() - c0) for p, a in zip(procs, cpu0)]
        while time.monotonic() < t_end + 0.5:
            ex.spin_once(timeout_sec=0.05)
        inside = [(t, s) for t, s in seen if t_start <= t <= t_end]
        if len(inside) < 2:
            raise RuntimeError("too few trial summaries in the window: trials too long for it (raise --window)")
        steps = sum(s for _, s in inside[1:])
        return steps / (inside[-1][0] - inside[0][0]), cpu
    finally:
        stop_all(procs, grace=10.0)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--role", choices=["pong-plant", "pong-agent"], help=argparse.SUPPRESS)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--warmup", type=float, default=3.0, help="seconds after the first summary (default 3)")
    ap.add_argument("--window", type=float, default=4.0, help="measurement window in seconds (default 4)")
    argv = sys.argv[1:]
    # A role may be started in a namespace (`--role pong-agent --ros-args -r __ns:=/p0`, used by
    # bench_graph_scaling.py): rclpy.init() reads the ROS arguments from sys.argv itself.
    args = ap.parse_args(argv[: argv.index("--ros-args")] if "--ros-args" in argv else argv)
    if args.role == "pong-plant":
        _pong_plant()
        return 0
    if args.role == "pong-agent":
        _pong_agent()
        return 0
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(60 + os.getpid() % 40))
    py = sys.executable
    me = os.path.abspath(__file__)
    pong = [[py, me, "--role", "pong-plant"], [py, me, "--role", "pong-agent"]]
    pair = [
        [py, "-m", "sutton_rl.apps.cli", "plant", "--ros-args", "-p", "task:=mountain_car", "-p", "seed:=1"],
        [py, "-m", "sutton_rl.apps.cli", "learner", "--ros-args", "-p", "trials:=0", "-p", "seed:=1"],
    ]
    rec_dir = tempfile.mkdtemp(prefix="bench_topics_")
    recorder = [py, "-m", "sutton_rl.apps.cli", "record", "--ros-args", "-p", f"directory:={rec_dir}", "-p", "label:=bench"]
    trials_only = recorder + ["-p", "topics:=[trial_summary, trial_trajectory, weights]"]
    variants = {"ping-pong": pong, "plant+learner": pair, "recorded": [recorder, *pair],
                "trials-recorded": [trials_only, *pair]}
    rates: dict[str, list[float]] = {name: [] for name in variants}
    try:
        for i in range(args.repeats):
            for name, cmds in variants.items():
                rate, cpu = _measure(cmds, args.warmup, args.window)
                rates[name].append(rate)
                # The recorder is the first command of its variants: what it costs the pair is mostly its CPU.
                cores = " ".join(f"{c:.2f}" for c in cpu)
                print(f"  run {i + 1}/{args.repeats} {name:<14} {rate:8.0f} steps/s  (cores used: {cores})", flush=True)
        size = sum(p.stat().st_size for p in Path(rec_dir).glob("*.mcap"))
    finally:
        shutil.rmtree(rec_dir, ignore_errors=True)
    med = {k: statistics.median(v) for k, v in rates.items()}
    print(f"ping-pong (bare, no work)              median {med['ping-pong']:8.0f} steps/s")
    print(f"plant + learner (mountain car)         median {med['plant+learner']:8.0f} steps/s")
    print(f"plant + learner + recorder node        median {med['recorded']:8.0f} steps/s")
    print(f"plant + learner + recorder, trials only median {med['trials-recorded']:8.0f} steps/s")
    print(f"ratio plant+learner / ping-pong:       {med['plant+learner'] / med['ping-pong']:.2f} (target >= 0.80)")
    print(f"recording cost: recorded / unrecorded: {med['recorded'] / med['plant+learner']:.2f} "
          f"(target >= 0.80); {size / 1e6:.1f} MB of MCAP written")
    print(f"recording only the trial topics:       {med['trials-recorded'] / med['plant+learner']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
