"""One learner per namespace (issue 18): a learner that sees another serving start_run refuses its run.

Two learners on one plant both reset it and step it: both runs lose trials, and the only
hint used to be a reset mismatch.  In one private context the graph lists every node at
once, so the wait for a listed learner to leave (25 s in the product, for a killed one's
DDS lease) is shortened here; test/dds/test_one_learner_process.py runs the real wait across
processes.
"""

from __future__ import annotations

import time

import pytest

pytestmark = pytest.mark.requires_ros

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402

from sutton_rl.ros import discovery  # noqa: E402
from sutton_rl.ros.learner import LearnerNode, Phase  # noqa: E402
from sutton_rl.ros.plant import PlantNode  # noqa: E402

WAIT_S = 1.5


def _params(**kw) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in kw.items()]


@pytest.fixture
def ctx(monkeypatch):
    monkeypatch.setattr(discovery, "OTHER_LEARNER_WAIT_S", WAIT_S)
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


def _spin(executor, cond, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        executor.spin_once(timeout_sec=0.05)


def _rig(ctx, ns: str, learners: list[dict]):
    from rclpy.executors import SingleThreadedExecutor

    plant = PlantNode(context=ctx, namespace=ns, parameter_overrides=_params(task="mountain_car", max_steps=20))
    nodes = [LearnerNode(context=ctx, namespace=ns, node_name=kw.pop("node_name", "learner"),
                         parameter_overrides=_params(config_file="mountain_car.yaml", trials=3, **kw))
             for kw in learners]
    executor = SingleThreadedExecutor(context=ctx)
    for n in (plant, *nodes):
        executor.add_node(n)
    return plant, nodes, executor


def _close(executor, nodes) -> None:
    executor.shutdown()
    for n in nodes:
        n.destroy_node()


@pytest.mark.slow  # waits for the other learner
def test_two_learners_of_one_name_in_one_namespace_both_refuse_their_run(ctx) -> None:
    plant, (a, b), executor = _rig(ctx, "/one_a", [{}, {}])
    try:
        _spin(executor, lambda: a.refused_runs and b.refused_runs)
        for n in (a, b):
            assert n.phase is Phase.IDLE and n.runs_done == 0 and n.learner is None
        assert plant.core.trial == -1, "a refused run must not reset the plant"
        ok, why = a.start_run()  # asked again while the other is still there: refused again
        assert ok
        _spin(executor, lambda: a.refused_runs == 2)
    finally:
        _close(executor, [plant, a, b])


@pytest.mark.slow  # waits for the other learner
def test_another_node_serving_start_run_is_named_and_the_override_runs(ctx) -> None:
    plant, (a, b), executor = _rig(ctx, "/one_b", [{"allow_other_learners": True}, {"node_name": "learner2"}])
    try:
        _spin(executor, lambda: a.runs_done == 1 and b.refused_runs == 1)
        assert a.refused_runs == 0 and plant.core.trial == 2
        from sutton_rl.ros.discovery import other_learners

        assert other_learners(b) == ["/one_b/learner"]
        assert other_learners(a) == ["/one_b/learner2"]
    finally:
        _close(executor, [plant, a, b])


@pytest.mark.slow  # waits for the other learner
def test_a_learner_that_leaves_within_the_wait_lets_the_run_go_on(ctx) -> None:
    plant, (a, b), executor = _rig(ctx, "/one_c", [{}, {"autostart": False, "node_name": "learner2"}])
    try:
        _spin(executor, lambda: a._others.since is not None)
        executor.remove_node(b)
        b.destroy_node()
        _spin(executor, lambda: a.runs_done == 1)
        assert a.refused_runs == 0 and plant.core.trial == 2
    finally:
        _close(executor, [plant, a])
