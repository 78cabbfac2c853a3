"""The learner node in-process: a private rclpy Context with the plant node beside it."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytestmark = pytest.mark.requires_ros

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from sutton_rl.core.records import DIVERGED  # noqa: E402
from sutton_rl.ros.learner import LearnerNode, Phase  # noqa: E402
from sutton_rl.ros.qos import LATCHED_QOS, STEP_QOS, TRIAL_QOS  # noqa: E402
from sutton_rl.runner import run  # noqa: E402


def _params(**kw) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in kw.items()]


class Graph:
    """A private context, an executor, and the nodes a test adds; closed at the end."""

    def __init__(self) -> None:
        from rclpy.experimental import EventsExecutor

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.executor = EventsExecutor(context=self.ctx)
        self.nodes: list = []
        self.detached: list = []
        self.observer = rclpy.create_node("observer", context=self.ctx)
        self.summaries: list[list[float]] = []
        self.weights: list[np.ndarray] = []
        self.observer.create_subscription(
            Float64MultiArray, "trial_summary", lambda m: self.summaries.append(list(m.data)), TRIAL_QOS
        )
        self.observer.create_subscription(
            Float64MultiArray, "weights", lambda m: self.weights.append(np.array(m.data)), LATCHED_QOS
        )
        self.add(self.observer)

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def remove(self, node) -> None:
        self.executor.remove_node(node)
        self.nodes.remove(node)
        node.destroy_node()

    def detach(self, node) -> None:
        """Stop serving ``node`` (a plant that went silent); it is destroyed at close."""
        self.executor.remove_node(node)
        self.nodes.remove(node)
        self.detached.append(node)

    def spin_until(self, cond, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                raise AssertionError(f"timed out after {timeout} s")
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        for node in list(self.nodes):
            self.remove(node)
        self.executor.shutdown()
        for node in self.detached:
            node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def graph():
    g = Graph()
    yield g
    g.close()


def _plant(graph: Graph, **kw):
    from sutton_rl.ros.plant import PlantNode

    return graph.add(PlantNode(context=graph.ctx, parameter_overrides=_params(**kw)))


def test_learner_node_takes_the_runners_steps(graph):
    seed, trials = 11, 8
    _plant(graph, task="mountain_car", seed=seed)
    learner = graph.add(
        LearnerNode(context=graph.ctx, parameter_overrides=_params(seed=seed, trials=trials, max_steps=2000))
    )
    graph.spin_until(lambda: len(graph.summaries) == trials and graph.weights)
    res = run(learner.config.task, learner.config.agent, trials, [seed], return_weights=True)
    got = np.array(graph.summaries)
    assert got[:, 1].tolist() == list(range(trials))
    assert got[:, 2].astype(int).tolist() == res.steps[0].tolist()
    assert got[:, 3].tolist() == res.returns[0].tolist()
    assert got[:, 4].astype(int).tolist() == res.ended[0].tolist()
    w = graph.weights[-1]
    assert w[:2].tolist() == [0, trials]
    np.testing.assert_array_equal(w[2:], res.weights[0].ravel())
    assert learner.phase is Phase.IDLE


def _call(graph: Graph, name: str) -> Trigger.Response:
    client = graph.observer.create_client(Trigger, name)
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    graph.spin_until(future.done, 10.0)
    graph.observer.destroy_client(client)
    return future.result()


def test_parameters_are_checked_and_fixed_during_a_run(graph):
    _plant(graph, task="mountain_car", seed=3)
    learner = graph.add(
        LearnerNode(context=graph.ctx, parameter_overrides=_params(autostart=False, trials=1000, seed=3))
    )
    bad = learner.set_parameters([Parameter("alpha", value=-1.0)])[0]
    assert not bad.successful and "alpha" in bad.reason
    bad = learner.set_parameters([Parameter("trace", value="dutch")])[0]
    assert not bad.successful and "trace" in bad.reason
    bad = learner.set_parameters([Parameter("tilings", value="[{dims: [0, 7], intervals: [9, 9]}]")])[0]
    assert not bad.successful and "dims" in bad.reason
    ro = learner.set_parameters([Parameter("config_file", value="x.yaml")])[0]
    assert not ro.successful
    ok = learner.set_parameters([Parameter("lambda", value=0.5), Parameter("run", value=4)])[0]
    assert ok.successful
    assert _call(graph, "start_run").success
    graph.spin_until(lambda: learner.phase is Phase.RUNNING and learner.learner.step > 3)
    busy = learner.set_parameters([Parameter("alpha", value=0.2)])[0]
    assert not busy.successful and "fixed during a run" in busy.reason
    assert not _call(graph, "start_run").success  # one run at a time
    assert _call(graph, "stop_run").success
    graph.spin_until(lambda: graph.summaries)
    assert graph.summaries[-1][0] == 4 and graph.summaries[-1][4] == 3  # run 4, aborted
    assert learner.set_parameters([Parameter("alpha", value=0.2)])[0].successful
    assert learner.config.agent.lam == 0.5


def test_bad_start_up_parameter_is_an_error():
    from sutton_rl.core.config import ConfigError

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(ConfigError, match="trace"):
            LearnerNode(context=ctx, parameter_overrides=_params(trace="dutch"))
    finally:
        rclpy.shutdown(context=ctx)


@pytest.mark.slow  # waits out a fault's timeout
def test_plant_dying_aborts_the_trial_and_the_learner_carries_on(graph):
    plant = _plant(graph, task="mountain_car", seed=5)
    learner = graph.add(
        LearnerNode(context=graph.ctx, parameter_overrides=_params(seed=5, trials=4, plant_timeout=0.5, max_steps=3000))
    )
    graph.spin_until(lambda: len(graph.summaries) >= 1 and learner.learner.step > 5)
    graph.detach(plant)  # mid-trial: the plant goes silent
    t0 = time.monotonic()
    graph.spin_until(lambda: len(graph.summaries) >= 2, 10.0)
    assert graph.summaries[1][4] == 3, "the interrupted trial is reported as aborted"
    assert time.monotonic() - t0 < 3.0
    _plant(graph, task="mountain_car", seed=5)  # a restarted plant counts trials from 0 again
    graph.spin_until(lambda: len(graph.summaries) == 4, 60.0)
    ends = [int(s[4]) for s in graph.summaries]
    assert ends[1] == 3 and all(e in (1, 2) for e in ends[2:])
    assert [int(s[1]) for s in graph.summaries] == [0, 1, 2, 3]


@pytest.mark.slow  # waits out a fault's timeout
def test_bad_messages_are_dropped_and_change_nothing(graph):
    """Malformed, non-finite and out-of-limit messages at the current key, delivered (counted as
    dropped) mid-run: the run's trials and weights are exactly the runner's."""
    seed, trials = 8, 3
    _plant(graph, task="mountain_car", seed=seed)
    learner = graph.add(LearnerNode(context=graph.ctx, parameter_overrides=_params(seed=seed, trials=trials,
                                                                                   max_steps=400)))
    rogue = graph.add(rclpy.create_node("rogue", context=graph.ctx))
    sp = rogue.create_publisher(Float64MultiArray, "state", STEP_QOS)
    rp = rogue.create_publisher(Float64MultiArray, "reward", STEP_QOS)
    # Matched first: a message published before discovery is never delivered, and would prove nothing.
    graph.spin_until(lambda: learner._state_sub.get_publisher_count() == 2
                     and learner._reward_sub.get_publisher_count() == 2, 20.0)
    graph.spin_until(lambda: learner.phase is Phase.RUNNING and learner.learner.step > 2)
    k, t = learner.learner.plant_trial, learner.learner.step
    bad_states = ([k, t, 0, 1, float("nan"), 0.0], [k, t, 0, 1, 0.0], [k, t, 0, 1, float("inf"), 0.0], [k, t, 0])
    bad_rewards = ([k, t, float("inf")], [k, t, 1e308], [k, t, -2e6], [k, t])
    for data in bad_states:
        sp.publish(Float64MultiArray(data=data))
    for data in bad_rewards:
        rp.publish(Float64MultiArray(data=data))
    graph.spin_until(lambda: learner.dropped["state"] >= len(bad_states) and learner.dropped["reward"] >= len(bad_rewards),
                     20.0)
    graph.spin_until(lambda: len(graph.summaries) == trials and graph.weights, 60.0)
    res = run(learner.config.task, learner.config.agent, trials, [seed], return_weights=True)
    got = np.array(graph.summaries)
    assert got[:, 2].astype(int).tolist() == res.steps[0].tolist()
    assert got[:, 3].tolist() == res.returns[0].tolist()
    assert got[:, 4].astype(int).tolist() == res.ended[0].tolist()
    np.testing.assert_array_equal(graph.weights[-1][2:], res.weights[0].ravel())


def test_a_diverging_cell_ends_the_run_as_the_runner_does(graph):
    """Accumulating traces at a large α: the node's trials, verdict and weights are the runner's."""
    seed, trials = 0, 6
    _plant(graph, task="mountain_car", seed=seed)
    learner = graph.add(LearnerNode(context=graph.ctx, parameter_overrides=_params(
        config_file="mountain_car.yaml", variant="figure6", seed=seed, trials=trials, max_steps=5000, alpha=2.5,
        trace="accumulate", **{"lambda": 0.9})))
    res = run(learner.config.task, learner.config.agent, trials, [seed], return_weights=True)
    n = int(np.argmax(res.ended[0] == DIVERGED)) + 1
    assert (res.ended[0, n - 1:] == DIVERGED).all() and n < trials  # the runner's verdict: diverged at trial n - 1
    graph.spin_until(lambda: learner.phase is Phase.IDLE and graph.summaries and graph.weights, 120.0)
    got = np.array(graph.summaries)
    assert len(got) == n  # the run ended there: no trial after the diverged one
    assert got[:, 2].astype(int).tolist() == res.steps[0, :n].tolist()
    assert got[:, 3].tolist() == res.returns[0, :n].tolist()
    assert got[:, 4].astype(int).tolist() == res.ended[0, :n].tolist()
    w = graph.weights[-1]
    assert w[:2].tolist() == [0, n]
    np.testing.assert_array_equal(w[2:], res.weights[0].ravel())
    assert np.isfinite(w).all() and learner.runs_done == 1


def test_start_run_with_a_bad_weights_in_answers_the_reason_and_the_node_lives(graph, tmp_path):
    _plant(graph, task="mountain_car", seed=2)
    learner = graph.add(LearnerNode(context=graph.ctx, parameter_overrides=_params(autostart=False, seed=2,
                                                                                   trials=1, max_steps=50)))
    bad = {"corrupt.npz": b"PK\x03\x04 not a zip at all", "empty.npz": b""}
    for name, data in bad.items():
        (tmp_path / name).write_bytes(data)
    np.savez(tmp_path / "nan.npz", weights=np.full((learner.config.agent.tiles.table_size, 3), np.nan))
    np.savez(tmp_path / "shape.npz", weights=np.zeros((7, 3)))
    for name, why in (("corrupt.npz", "not a readable .npz"), ("empty.npz", "is empty"), ("nan.npz", "inf or NaN"),
                      ("shape.npz", "shape (7, 3)"), ("missing.npz", "does not exist")):
        path = str(tmp_path / name)
        assert learner.set_parameters([Parameter("weights_in", value=path)])[0].successful
        answer = _call(graph, "start_run")
        assert not answer.success and why in answer.message and path in answer.message, answer.message
        assert "\n" not in answer.message and learner.phase is Phase.IDLE
    assert learner.set_parameters([Parameter("weights_in", value="")])[0].successful
    assert _call(graph, "start_run").success  # the node lived through all of them
    graph.spin_until(lambda: graph.summaries and learner.phase is Phase.IDLE, 30.0)


@pytest.mark.parametrize(
    "data, dims",
    [([], 0), ([1.5], 0), ([0.0, 3.0, 1.0, 2.0, -0.5, 0.01], 0), ([1.0, 2.0, 3.0], 1)],
)
def test_float64_payload_reads_serialized_arrays(data, dims):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import MultiArrayDimension

    from sutton_rl.ros.learner_outputs import float64_payload

    msg = Float64MultiArray(data=data)
    if dims:
        msg.layout.dim = [MultiArrayDimension(label="step", size=len(data), stride=len(data))]
    got = float64_payload(serialize_message(msg))
    assert got.dtype == np.float64 and got.tolist() == data


def test_out_of_bounds_is_declared_and_checked(graph):
    learner = graph.add(LearnerNode(context=graph.ctx, parameter_overrides=_params(autostart=False)))
    d = learner.describe_parameter("out_of_bounds")
    assert d.additional_constraints == "one of clamp, drop" and "clamp" in d.description
    assert learner.get_parameter("out_of_bounds").value == "clamp"
    bad = learner.set_parameters([Parameter("out_of_bounds", value="wrap")])[0]
    assert not bad.successful and "out_of_bounds = 'wrap' is invalid: one of clamp, drop" in bad.reason
    assert learner.set_parameters([Parameter("out_of_bounds", value="drop")])[0].successful
    assert _call(graph, "start_run").success
    assert learner.config.out_of_bounds == "drop" and learner.config.to_dict()["out_of_bounds"] == "drop"
