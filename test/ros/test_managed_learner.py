"""The managed learner (issue 20): every lifecycle transition, in-process, and a paused run equal to an unpaused one.

A :class:`~sutton_rl.ros.learner_lifecycle.ManagedLearnerNode` and a lock-step plant node share
one private context; the transitions are triggered as ``ros2 lifecycle set`` would have the
node do them (test/dds/test_managed_learner_process.py calls ``~/change_state`` from another process).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

pytestmark = pytest.mark.requires_ros

rclpy = pytest.importorskip("rclpy")

from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from sutton_rl.core.config import ConfigError  # noqa: E402
from sutton_rl.ros.learner import LearnerNode, Phase  # noqa: E402
from sutton_rl.ros.learner_lifecycle import ManagedLearnerNode  # noqa: E402
from sutton_rl.ros.plant import PlantNode  # noqa: E402
from sutton_rl.ros.qos import TRIAL_QOS  # noqa: E402
from sutton_rl.runner import run  # noqa: E402

SEED, TRIALS = 5, 6


def _params(**kw) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in kw.items()]


class Rig:
    def __init__(self, ns: str, **learner) -> None:
        from rclpy.experimental import EventsExecutor

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.executor = EventsExecutor(context=self.ctx)
        self.plant = PlantNode(context=self.ctx, namespace=ns, parameter_overrides=_params(task="mountain_car",
                                                                                           seed=SEED))
        self.observer = rclpy.create_node("observer", namespace=ns, context=self.ctx)
        self.summaries: list[list[float]] = []
        self.observer.create_subscription(Float64MultiArray, "trial_summary",
                                          lambda m: self.summaries.append(list(m.data)), TRIAL_QOS)
        params = dict(managed=True, seed=SEED, trials=TRIALS, max_steps=2000) | learner
        self.learner = ManagedLearnerNode(context=self.ctx, namespace=ns, parameter_overrides=_params(**params))
        for n in (self.plant, self.observer, self.learner):
            self.executor.add_node(n)

    def spin_until(self, cond, timeout: float = 60.0) -> None:
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end, f"timed out; summaries {self.summaries}"
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        self.executor.shutdown()
        for n in (self.learner, self.observer, self.plant):
            n.destroy_node()
        rclpy.shutdown(context=self.ctx)


def _columns(summaries):
    got = sorted(summaries, key=lambda s: s[1])
    return [int(s[2]) for s in got], [s[3] for s in got], [int(s[4]) for s in got]


@pytest.mark.slow  # a run through every transition: ~6 s
def test_every_transition_and_a_paused_run_equals_the_unpaused_one(tmp_path) -> None:
    weights = tmp_path / "w.npz"
    r = Rig("/managed_a", weights_out=str(weights))
    learner = r.learner
    try:
        assert learner.lifecycle_state() == "unconfigured" and learner.phase is Phase.IDLE
        ok, why = learner.start_run()
        assert not ok and "managed and unconfigured" in why and "ros2 lifecycle set /managed_a/learner activate" in why
        r.spin_for(1.5)  # autostart does not start a run before activate
        assert r.summaries == [] and r.plant.core.trial == -1

        assert learner.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert learner.lifecycle_state() == "inactive" and learner._prepared is not None
        assert not learner.start_run()[0]  # configured is not active

        assert learner.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert learner.lifecycle_state() == "active" and learner.phase is not Phase.IDLE
        r.spin_until(lambda: len(r.summaries) >= 2)

        assert learner.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert learner.lifecycle_state() == "inactive" and learner.paused
        n, step = len(r.summaries), learner.learner.step
        r.spin_for(3.0)  # longer than plant_timeout's resend interval: a paused learner is silent, the plant waits
        assert len(r.summaries) == n and learner.learner.step == step and learner.resends == 0

        assert learner.trigger_activate() == TransitionCallbackReturn.SUCCESS
        r.spin_until(lambda: learner.runs_done == 1 and len(r.summaries) == TRIALS)
        res = run(learner.config.task, learner.config.agent, TRIALS, [SEED])
        assert _columns(r.summaries) == (res.steps[0].tolist(), res.returns[0].tolist(), res.ended[0].tolist())
        assert weights.is_file()

        # A second run while active: start_run works as on the plain learner; then pause it and clean up.
        weights.unlink()
        assert learner.start_run()[0]
        r.spin_until(lambda: len(r.summaries) >= TRIALS + 1)
        assert learner.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert learner.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        assert learner.lifecycle_state() == "unconfigured" and learner.phase is Phase.IDLE
        assert learner.learner is None and learner._prepared is None and weights.is_file()
        assert r.summaries[-1][4] == 0 or learner.runs_done == 2  # the paused trial reported aborted (0)

        assert learner.trigger_shutdown() == TransitionCallbackReturn.SUCCESS
        assert learner.lifecycle_state() == "finalized" and learner.finished
    finally:
        r.close()


def test_shutdown_of_an_active_run_saves_weights_out_and_configure_refuses_a_bad_value(tmp_path) -> None:
    weights = tmp_path / "w.npz"
    r = Rig("/managed_b", weights_out=str(weights), trials=0)
    learner = r.learner
    try:
        learner.set_parameters(_params(weights_in=str(tmp_path / "missing.npz")))
        assert learner.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert learner.lifecycle_state() == "unconfigured"
        learner.set_parameters(_params(weights_in=""))
        assert learner.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert learner.trigger_activate() == TransitionCallbackReturn.SUCCESS
        r.spin_until(lambda: len(r.summaries) >= 1)
        assert learner.trigger_shutdown() == TransitionCallbackReturn.SUCCESS
        assert learner.finished and learner.phase is Phase.IDLE
        with np.load(weights) as data:
            assert data["weights"].any()
    finally:
        r.close()


def test_the_plain_learner_refuses_managed_true() -> None:
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(ConfigError, match="managed = true is not allowed for LearnerNode"):
            LearnerNode(context=ctx, namespace="/managed_c", parameter_overrides=_params(managed=True))
    finally:
        rclpy.shutdown(context=ctx)
