"""Plant and learner as separate processes over real DDS (isolated domain, localhost).

Every process is started here with ``python -m sutton_rl.apps.cli ...`` (what ``sutton-rl`` and
``ros2 run sutton_rl ...`` run) and ended by its PID; the test observes the graph with a
node of its own in a private context.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.requires_ros

rclpy = pytest.importorskip("rclpy")

from std_msgs.msg import Float64MultiArray  # noqa: E402

from sutton_rl.experiment import find_config, load_experiment  # noqa: E402
from sutton_rl.learner import load_weights  # noqa: E402
from sutton_rl.processes import Child, start, stop_all  # noqa: E402
from sutton_rl.ros.qos import LATCHED_QOS, TRIAL_QOS  # noqa: E402
from sutton_rl.runner import run  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "sutton_rl.apps.cli"]


class Procs:
    """Processes of one test (:mod:`sutton_rl.processes`: own session, log file, ended by PID)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: dict[str, Child] = {}

    def start(self, name: str, cmd: list[str]) -> Child:
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.procs[name] = start(cmd, self.tmp / f"{name}.log", env=env, cwd=ROOT)
        return self.procs[name]

    def stop(self, name: str, sig: int = signal.SIGINT) -> int:
        return self.procs.pop(name).stop(grace=15.0, sig=sig)

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()

    def close(self) -> None:
        stop_all(self.procs.values(), grace=0.0, sig=signal.SIGKILL)
        self.procs.clear()


class Observer:
    """A node in a private context collecting trial summaries and weight snapshots."""

    def __init__(self) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("test_observer", context=self.ctx)
        self.summaries: list[list[float]] = []
        self.weights: list[np.ndarray] = []
        self.trajectories: list[np.ndarray] = []
        self.node.create_subscription(
            Float64MultiArray, "trial_trajectory", lambda m: self.trajectories.append(np.array(m.data)), TRIAL_QOS
        )
        self.node.create_subscription(
            Float64MultiArray, "trial_summary", lambda m: self.summaries.append(list(m.data)), TRIAL_QOS
        )
        self.node.create_subscription(
            Float64MultiArray, "weights", lambda m: self.weights.append(np.array(m.data)), LATCHED_QOS
        )
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def spin_until(self, cond, timeout: float, procs: Procs | None = None) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                logs = "\n".join(f"--- {n}\n{procs.log(n)[-2000:]}" for n in procs.procs) if procs else ""
                raise AssertionError(f"timed out after {timeout} s; {len(self.summaries)} summaries\n{logs}")
            self.executor.spin_once(timeout_sec=0.05)

    def wait_for_learner(self, procs: Procs) -> None:
        """Block until the learner's trial topics are matched here (volatile QoS: no history)."""
        subs = [s for s in self.node.subscriptions if s.topic_name.endswith(("trial_summary", "trial_trajectory"))]
        self.spin_until(lambda: all(s.get_publisher_count() > 0 for s in subs), 30, procs)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    yield p
    p.close()


@pytest.fixture
def observer():
    o = Observer()
    yield o
    o.close()


def _plant(seed: int, task: str = "mountain_car", *extra: str) -> list[str]:
    return CLI + ["plant", "--ros-args", "-p", f"task:={task}", "-p", f"seed:={seed}", *extra]


def _learner(seed: int, trials: int, *extra: str) -> list[str]:
    cfg = str(find_config("mountain_car.yaml"))
    return CLI + [
        "learner", "--ros-args", "-p", f"config_file:={cfg}", "-p", f"seed:={seed}", "-p", f"trials:={trials}", *extra
    ]


def test_learns_over_topics_with_the_runners_exact_steps(procs, observer, tmp_path):
    seed, trials = 2024, 30
    weights = tmp_path / "w.npz"
    procs.start("learner", _learner(seed, trials, "-p", "exit_on_done:=true", "-p", f"weights_out:={weights}"))
    observer.wait_for_learner(procs)
    procs.start("plant", _plant(seed))
    observer.spin_until(lambda: len(observer.summaries) == trials, 60, procs)
    assert procs.procs["learner"].wait(timeout=30) == 0
    exp = load_experiment(find_config("mountain_car.yaml"))
    res = run(exp.task, exp.agent, trials, [seed], return_weights=True)
    steps = np.array(observer.summaries)[:, 2].astype(int)
    assert steps.tolist() == res.steps[0].tolist(), "lock-step over DDS must equal the in-process runner"
    assert steps[:3].mean() > 2 * steps[-10:].mean(), f"steps per trial should fall clearly: {steps.tolist()}"
    np.testing.assert_array_equal(load_weights(str(weights), res.weights[0].shape), res.weights[0])
    assert "Traceback" not in procs.log("plant") + procs.log("learner")


def test_saved_weights_evaluate_greedily_and_stay_unchanged(procs, observer, tmp_path):
    """Train, save; then evaluate with the saved weights: greedy actions, weights unchanged."""
    from sutton_rl.core.kernel import AgentMemory
    from sutton_rl.core.rng import stream_states

    exp = load_experiment(find_config("mountain_car.yaml"))
    res = run(exp.task, exp.agent, 20, [7], return_weights=True)
    w_in = tmp_path / "trained.npz"
    from sutton_rl.learner import LearnerConfig, save_weights

    save_weights(str(w_in), res.weights[0], LearnerConfig(task=exp.task, agent=exp.agent))
    w_out = tmp_path / "after.npz"
    procs.start(
        "learner",
        _learner(99, 5, "-p", "evaluate:=true", "-p", f"weights_in:={w_in}", "-p", f"weights_out:={w_out}",
                 "-p", "exit_on_done:=true", "-p", "epsilon:=0.5"),
    )
    observer.wait_for_learner(procs)
    procs.start("plant", _plant(99))
    observer.spin_until(lambda: len(observer.summaries) == 5, 60, procs)
    assert procs.procs["learner"].wait(timeout=30) == 0
    after = load_weights(str(w_out), res.weights[0].shape)
    np.testing.assert_array_equal(after, res.weights[0])  # evaluation changed no weight
    # The node acted greedily on the loaded weights: every action it took is an argmax of
    # Q under the saved weights (checked where the argmax is unique), despite epsilon 0.5.
    mem = AgentMemory(exp.agent, 3, stream_states(0))
    mem.set_weights(res.weights[0])
    observer.spin_until(lambda: len(observer.trajectories) == 5, 10)
    checked = 0
    for traj in observer.trajectories:
        rows = traj[2:].reshape(-1, 4)
        for x, a in zip(rows[:-1, :2], rows[:-1, 2].astype(int)):
            q = mem.q_values(x)
            if (q == q.max()).sum() == 1:
                assert a == int(np.argmax(q))
                checked += 1
    assert checked > 50


def test_plant_killed_mid_trial_is_survived(procs, observer):
    seed = 31
    procs.start("learner", _learner(seed, 6, "-p", "plant_timeout:=1.0"))
    observer.wait_for_learner(procs)
    procs.start("plant", _plant(seed))
    observer.spin_until(lambda: len(observer.summaries) >= 2, 60, procs)
    time.sleep(0.05)
    procs.stop("plant", signal.SIGKILL)
    # The trial in progress is aborted. Summaries of trials that ended before the kill may
    # still be on their way to the observer (a loaded machine once delivered a goal first).
    observer.spin_until(lambda: any(int(s[4]) == 3 for s in observer.summaries), 15, procs)
    ends = [int(s[4]) for s in observer.summaries]
    k = ends.index(3)
    assert all(e in (1, 2) for e in ends[:k]), ends
    procs.start("plant", _plant(seed))  # the restarted plant counts trials from 0 again
    observer.spin_until(lambda: len(observer.summaries) == 6, 90, procs)
    trials = [int(s[1]) for s in observer.summaries]
    assert trials == list(range(6))
    assert [int(s[4]) for s in observer.summaries].count(3) == 1, "one trial aborted: the one the kill cut"
    assert all(int(s[4]) in (1, 2) for s in observer.summaries[k + 1:])
    assert procs.procs["learner"].poll() is None, "the learner keeps running"
    assert "aborted" in procs.log("learner")


def test_contract_plant_written_from_the_table_alone(procs, observer):
    """test/support/contract_plant.py imports nothing from the project; the learner learns on it unchanged."""
    procs.start("learner", _learner(5, 25, "-p", "max_steps:=3000"))
    observer.wait_for_learner(procs)
    procs.start("plant", [sys.executable, str(ROOT / "test" / "support" / "contract_plant.py")])
    observer.spin_until(lambda: len(observer.summaries) == 25, 90, procs)
    steps = np.array(observer.summaries)[:, 2]
    assert all(int(s[4]) in (1, 2) for s in observer.summaries)
    assert steps[:3].mean() > 1.5 * steps[-5:].mean(), f"learning on the contract plant: {steps.tolist()}"


def test_learner_exits_cleanly_on_sigint_and_keeps_its_weights(procs, tmp_path):
    weights = tmp_path / "w.npz"
    proc = procs.start("learner", _learner(1, 100, "-p", f"weights_out:={weights}"))
    # No plant: it waits for one. Its run's first line comes once its signal handlers are in (a
    # fixed sleep raced a slow start on a loaded machine: SIGINT before them is a KeyboardInterrupt).
    deadline = time.monotonic() + 60
    while "run 0: " not in procs.log("learner"):
        assert time.monotonic() < deadline and proc.poll() is None, procs.log("learner")
        time.sleep(0.1)
    proc.send(signal.SIGINT)
    assert proc.wait(timeout=10) == 0, procs.log("learner")
    assert weights.exists()
    assert "Traceback" not in procs.log("learner")


def _trial_records(directory: Path) -> dict[str, list[tuple[list[float], list[tuple[str, int, int]], int]]]:
    """Decoded trial_summary / trial_trajectory / weights messages of the MCAP files in ``directory``."""
    from mcap_ros2.reader import read_ros2_messages

    out: dict[str, list] = {"/trial_summary": [], "/trial_trajectory": [], "/weights": []}
    for path in sorted(directory.glob("*.mcap")):
        for m in read_ros2_messages(str(path), topics=list(out)):
            msg = m.ros_msg
            dims = [(d.label, d.size, d.stride) for d in msg.layout.dim]
            out[m.channel.topic].append((list(msg.data), dims, msg.layout.data_offset))
    return out


def test_trial_records_are_the_same_from_the_nodes_and_the_runner(procs, observer, tmp_path):
    """The recorder node's trial-level record of a learner over DDS equals the runner's record."""
    from sutton_rl.mcap.metadata import metadata_for_experiment
    from sutton_rl.mcap.recording import Recording

    seed, trials = 606, 8
    exp = load_experiment(find_config("mountain_car.yaml"))
    graph_dir, runner_dir = tmp_path / "graph", tmp_path / "runner"
    graph_dir.mkdir()
    runner_dir.mkdir()
    from sutton_rl.ros.demo_graph import start_run, wait_for_graph

    procs.start("recorder", CLI + ["record", "--ros-args", "-p", f"directory:={graph_dir}", "-p", "label:=graph"])
    # The learner stays up after its run (no exit_on_done): its transient-local trial history
    # then reaches the recorder however late the recorder's readers are matched.  With
    # exit_on_done a loaded machine once recorded no trial at all: the 8 trials were over, and
    # the learner gone, before the recorder's reader was matched.
    procs.start("learner", _learner(seed, trials, "-p", "autostart:=false"))
    procs.start("plant", _plant(seed))
    # As the demo does: start the run only when recorder, learner, plant and observer see each other.
    wait_for_graph(observer.node, observer.executor, procs.procs, procs.tmp)
    start_run(observer.node, observer.executor)
    observer.spin_until(lambda: len(observer.summaries) == trials, 60, procs)
    # Stop the recorder only once it says it holds every trial, and the final weights (the
    # run's one weights message, published before the learner's "run 0 done").  "A second after
    # the first trial message" once recorded 4 of 8 trials with two suites on the machine.
    end = time.monotonic() + 60
    while not ("run 0 done" in procs.log("learner") and f"run 0: all {trials} trials recorded" in procs.log("recorder")
               and "first message on /weights" in procs.log("recorder")):
        assert time.monotonic() < end, procs.log("learner")[-1000:] + procs.log("recorder")[-2000:]
        time.sleep(0.2)
    procs.stop("recorder")
    assert procs.stop("learner") == 0
    with Recording(runner_dir, "runner", metadata_for_experiment(exp, mode="inprocess", label="runner")) as rec:
        run(exp.task, exp.agent, trials, [seed], recorder=rec)
    graph, inproc = _trial_records(graph_dir), _trial_records(runner_dir)
    assert len(graph["/trial_summary"]) == trials
    for topic in ("/trial_summary", "/trial_trajectory", "/weights"):
        assert graph[topic] == inproc[topic], topic
