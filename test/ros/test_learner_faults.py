"""The learner node against a faulty environment (issue 10): each fault either costs nothing or fails the run.

A plant node with one injected fault (``test/support/faulty_plants.py``) runs on its own
executor thread (a slow ``reset`` blocks it, as it would a real plant), the learner and an
observer on another, all in one private context.  The learner's trials are compared with
the runner's for the same seed: a fault that costs nothing leaves them bit-identical; one
that changes the plant's streams (a retried reset draws another start state) must show
as an aborted trial, so that a sweep discards the run and runs it again.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

pytestmark = pytest.mark.requires_ros

rclpy = pytest.importorskip("rclpy")

from faulty_plants import FaultyPlant  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from sutton_rl.contract import DISCOVERY_SETTLE_S, END_ABORTED, STEP_QOS, writer_ids_text  # noqa: E402
from sutton_rl.ros.learner import LearnerNode, Phase  # noqa: E402
from sutton_rl.ros.qos import TRIAL_QOS, profile  # noqa: E402
from sutton_rl.runner import run  # noqa: E402


def _params(**kw) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in kw.items()]


class Rig:
    """Plant (own executor thread) + learner + observer (the test's executor), one private context."""

    def __init__(self, ns: str, plant: dict, learner: dict) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.experimental import EventsExecutor

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.plant = FaultyPlant(context=self.ctx, namespace=ns, parameter_overrides=_params(**plant))
        self._plant_exec = SingleThreadedExecutor(context=self.ctx)
        self._plant_exec.add_node(self.plant)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin_plant, daemon=True)
        self._thread.start()
        self.executor = EventsExecutor(context=self.ctx)
        self.observer = rclpy.create_node("observer", namespace=ns, context=self.ctx)
        self.summaries: list[list[float]] = []
        self.observer.create_subscription(Float64MultiArray, "trial_summary",
                                          lambda m: self.summaries.append(list(m.data)), TRIAL_QOS)
        self.executor.add_node(self.observer)
        self.learner = LearnerNode(context=self.ctx, namespace=ns, parameter_overrides=_params(**learner))
        self.executor.add_node(self.learner)

    def _spin_plant(self) -> None:
        while not self._stop.is_set() and self.ctx.ok():
            self._plant_exec.spin_once(timeout_sec=0.05)

    def spin_until(self, cond, timeout: float = 120.0) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                raise AssertionError(f"timed out after {timeout} s; summaries {self.summaries}")
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.executor.shutdown()
        self._plant_exec.shutdown()
        for node in (self.learner, self.observer, self.plant):
            node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def rig(request):
    made: list[Rig] = []

    def make(plant: dict, learner: dict) -> Rig:
        made.append(Rig(f"/lf_{request.node.name.split('[')[0][5:30]}_{len(made)}", plant, learner))
        return made[-1]

    yield make
    for r in made:
        r.close()


SEED, TRIALS = 21, 6


def _runner(learner: LearnerNode, trials: int = TRIALS):
    return run(learner.config.task, learner.config.agent, trials, [SEED])


def _columns(summaries: list[list[float]]) -> tuple[list[int], list[float], list[int]]:
    got = sorted(summaries, key=lambda s: s[1])
    return [int(s[2]) for s in got], [s[3] for s in got], [int(s[4]) for s in got]


@pytest.mark.slow  # waits out a fault's timeout
def test_a_lost_action_costs_a_resend_not_a_trial(rig):
    r = rig({"task": "mountain_car", "seed": SEED, "lose_action": 150},
            {"seed": SEED, "trials": TRIALS, "max_steps": 2000, "plant_timeout": 3.0})
    r.spin_until(lambda: len(r.summaries) == TRIALS)
    assert r.plant.injected == ["lose_action"]
    res = _runner(r.learner)
    steps, rets, ends = _columns(r.summaries)
    assert (steps, rets, ends) == (res.steps[0].tolist(), res.returns[0].tolist(), res.ended[0].tolist())
    assert r.learner.resends >= 1


@pytest.mark.slow  # waits out a fault's timeout
def test_a_lost_reply_is_published_again_on_the_resend(rig):
    r = rig({"task": "mountain_car", "seed": SEED, "lose_reply": 150},
            {"seed": SEED, "trials": TRIALS, "max_steps": 2000, "plant_timeout": 3.0})
    r.spin_until(lambda: len(r.summaries) == TRIALS)
    assert r.plant.injected == ["lose_reply"] and r.plant.republished >= 1
    res = _runner(r.learner)
    assert _columns(r.summaries) == (res.steps[0].tolist(), res.returns[0].tolist(), res.ended[0].tolist())


@pytest.mark.slow  # waits out a fault's timeout
def test_a_retried_reset_fails_the_trial_it_was_for(rig):
    """Reset call 2 answered after 1.2 s, plant_timeout 0.7 s: the learner calls again, the
    plant answers both (two start states drawn); the run no longer matches its seed, and the
    trial shows it as aborted (a sweep discards the run and runs it again)."""
    r = rig({"task": "mountain_car", "seed": SEED, "delay_reset": 2, "delay_s": 1.2},
            {"seed": SEED, "trials": TRIALS, "max_steps": 2000, "plant_timeout": 0.7})
    r.spin_until(lambda: len(r.summaries) == TRIALS and r.learner.phase is Phase.IDLE)
    assert r.plant.injected == ["delay_reset"]
    res = _runner(r.learner)
    steps, rets, ends = _columns(r.summaries)
    assert steps[:2] == res.steps[0][:2].tolist() and ends[:2] == res.ended[0][:2].tolist()  # before the fault
    assert ends[2] == END_ABORTED and steps[2] == 0, (steps, ends)  # the trial the retried reset was for
    assert r.learner.failed_resets == 1


@pytest.mark.slow  # waits out a fault's timeout
def test_a_flood_of_malformed_start_states_hijacks_nothing(rig):
    """[999, 0] at 200 Hz on state: dropped before it is acted on; the run is the runner's, at its rate."""
    r = rig({"task": "mountain_car", "seed": SEED},
            {"seed": SEED, "trials": 30, "max_steps": 400, "plant_timeout": 2.0})
    rogue = rclpy.create_node("rogue", namespace=r.learner.get_namespace(), context=r.ctx)
    pub = rogue.create_publisher(Float64MultiArray, "state", profile(STEP_QOS))
    r.executor.add_node(rogue)
    bad = Float64MultiArray(data=[999.0, 0.0])
    rogue.create_timer(0.005, lambda: pub.publish(bad))
    t0 = time.monotonic()
    try:
        r.spin_until(lambda: len(r.summaries) == 30, 120.0)
    finally:
        r.executor.remove_node(rogue)
        rogue.destroy_node()
    wall = time.monotonic() - t0
    res = _runner(r.learner, 30)
    steps, rets, ends = _columns(r.summaries)
    assert (steps, rets, ends) == (res.steps[0].tolist(), res.returns[0].tolist(), res.ended[0].tolist())
    assert END_ABORTED not in ends
    # 30 trials of at most 400 steps: seconds, not 30 plant_timeouts (57 -> 0.7 trials/s was measured).
    assert wall < 30 * 2.0 / 2, wall
    assert np.sum(steps) > 0


@pytest.mark.slow  # waits out a fault's timeout
def test_a_run_whose_lease_lapses_is_stopped_and_the_lease_is_the_runs(rig):
    """A manager's heartbeat on ``lease`` keeps the run; when it stops, the learner stops the run."""
    from std_msgs.msg import String

    r = rig({"task": "mountain_car", "seed": SEED},
            {"seed": SEED, "trials": 100000, "max_steps": 2000, "plant_timeout": 3.0, "lease_timeout": 1.0})
    manager = rclpy.create_node("manager", namespace=r.learner.get_namespace(), context=r.ctx)
    pub = manager.create_publisher(String, "lease", profile(STEP_QOS))
    beat = manager.create_timer(0.2, lambda: pub.publish(String(data="manager")))
    r.executor.add_node(manager)
    try:
        r.spin_until(lambda: len(r.summaries) >= 3)  # seconds of running with the lease renewed
        assert r.learner.phase in (Phase.RUNNING, Phase.WAIT_RESET)
        beat.cancel()  # the manager is gone
        t0 = time.monotonic()
        r.spin_until(lambda: r.learner.phase is Phase.IDLE, 30.0)
        assert 0.8 < time.monotonic() - t0 < 10.0
    finally:
        r.executor.remove_node(manager)
        manager.destroy_node()
    r.spin_until(lambda: r.summaries and int(r.summaries[-1][4]) == END_ABORTED, 10.0)  # the trial in progress
    assert r.learner.get_parameter("lease_timeout").value == 0.0  # a later run by hand has no lease


class _TimedPlant(FaultyPlant):
    """A plant that notes when each ``reset`` call reached it."""

    def __init__(self, **kwargs) -> None:
        self.reset_at: list[float] = []
        super().__init__(**kwargs)

    def _on_reset(self, request, response):
        self.reset_at.append(time.monotonic())
        return super()._on_reset(request, response)


@pytest.mark.slow  # waits out a fault's timeout
def test_the_first_reset_of_a_new_plant_waits_for_discovery_to_settle():
    """A learner resets a plant only once it has been matched for DISCOVERY_SETTLE_S (a start
    state sent before the plant's writer knows the learner's reader is lost, and trial 0 with it,
    as CI measured); the same plant is reset at once on the next run, a new one waits again."""
    from rclpy.executors import SingleThreadedExecutor

    ns, trials = "/lf_settle", 3
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    observer = rclpy.create_node("observer", namespace=ns, context=ctx)
    summaries: list[list[float]] = []
    observer.create_subscription(Float64MultiArray, "trial_summary", lambda m: summaries.append(list(m.data)),
                                 TRIAL_QOS)
    learner = LearnerNode(context=ctx, namespace=ns, parameter_overrides=_params(
        seed=SEED, trials=trials, max_steps=300, plant_timeout=3.0))
    nodes = [observer, learner]

    def spin_until(cond, timeout: float = 60.0) -> None:
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end, f"timed out after {timeout} s; summaries {summaries}"
            executor.spin_once(timeout_sec=0.02)

    def new_plant() -> tuple[_TimedPlant, float]:
        plant = _TimedPlant(context=ctx, namespace=ns, parameter_overrides=_params(task="mountain_car", seed=SEED))
        nodes.append(plant)
        executor.add_node(plant)
        return plant, time.monotonic()

    try:
        for node in nodes:
            executor.add_node(node)
        spin_until(lambda: learner.phase is Phase.WAIT_PLANT)
        first, t0 = new_plant()
        spin_until(lambda: len(summaries) == trials and learner.phase is Phase.IDLE)
        assert first.reset_at[0] - t0 >= DISCOVERY_SETTLE_S
        res = _runner(learner, trials)
        assert _columns(summaries) == (res.steps[0].tolist(), res.returns[0].tolist(), res.ended[0].tolist())

        # The same plant, still matched: the next run's reset is called at once.
        assert learner.start_run()[0] and learner.phase is Phase.WAIT_RESET
        spin_until(lambda: len(summaries) == 2 * trials and learner.phase is Phase.IDLE)

        # A new plant in its place (a restart, a rebuild between runs): the learner waits again.
        old_writers = frozenset(bytes(i.endpoint_gid) for i in learner.get_publishers_info_by_topic(f"{ns}/state"))
        executor.remove_node(first)
        nodes.remove(first)
        first.destroy_node()
        second, t1 = new_plant()
        spin_until(learner._plant_found, 10.0)
        # As a sweep manager says it after a plant host's rebuild: the old plant's writers are
        # not the plant to reset; the parameter holds for this run only.
        learner.set_parameters(_params(replaced_writers=writer_ids_text(old_writers) + ",not-hex"))
        assert learner.start_run()[0] and learner.phase is Phase.WAIT_PLANT
        assert learner._settle.stale == old_writers
        spin_until(lambda: len(summaries) == 3 * trials and learner.phase is Phase.IDLE)
        assert second.reset_at[0] - t1 >= DISCOVERY_SETTLE_S
        assert learner.get_parameter("replaced_writers").value == "" and not learner._settle.stale
        assert END_ABORTED not in [int(s[4]) for s in summaries]
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_the_settle_wait_follows_writer_ids_and_is_bounded():
    """The wait ends DISCOVERY_SETTLE_S after the newest writer present came; a writer that
    leaves does not restart it; writers coming and going without end hold it MAX_SETTLES waits."""
    from types import SimpleNamespace

    from sutton_rl.ros.discovery import MAX_SETTLES

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    learner = LearnerNode(context=ctx, namespace="/lf_settle_ids", parameter_overrides=_params(autostart=False))
    graph: list[set[int]] = []
    learner.get_publishers_info_by_topic = lambda name: [SimpleNamespace(endpoint_gid=list(g.to_bytes(16, "big"))) for g in graph[-1]]
    S = DISCOVERY_SETTLE_S

    def settled(t: float, *writers: int) -> bool:
        graph.append(set(writers))
        return learner._settled(t)

    try:
        assert not settled(0.0, 1) and learner._retry_at == S
        assert not settled(0.5 * S, 1, 2)  # a second writer came: the wait runs from it
        assert learner._retry_at == 1.5 * S
        assert settled(1.5 * S, 1)  # the second went again: nothing new to wait for
        assert settled(100.0, 1)  # the same plant later (the next trial, the next run): at once
        assert not settled(101.0, 3)  # another plant in its place (restarted, rebuilt): a new wait
        assert settled(101.0 + S, 3)
        t0, n = 200.0, 100
        for i in range(n):  # a new writer at every check, without end
            if settled(t0 + i * S / 2, 1000 + i):
                break
        assert i * S / 2 == MAX_SETTLES * S, (i, MAX_SETTLES)

        # replaced_writers (a manager rebuilt the plant): the old writer, still listed here, is
        # not the plant; the wait lasts until a new one is seen, then DISCOVERY_SETTLE_S.
        assert not settled(300.0, 7) and settled(300.0 + S, 7)
        learner._settle.stale = frozenset(learner._settle.writers)  # what start_run does with replaced_writers
        assert not settled(310.0, 7) and learner._retry_at == 310.0  # looked at again at once
        assert not settled(310.0 + 2 * S, 7)
        assert not settled(310.0 + 2.5 * S, 7, 8)  # the new plant, beside the old one still listed
        assert not settled(310.0 + 3 * S, 8)
        assert settled(310.0 + 3.5 * S, 8) and learner._settle.stale == frozenset()
        learner._settle.stale = frozenset(learner._settle.writers)
        assert not settled(400.0, 8)  # a replaced plant never seen: MAX_SETTLES, then the reset
        assert not settled(400.0 + (MAX_SETTLES - 0.1) * S, 8)
        assert settled(400.0 + MAX_SETTLES * S, 8)

        # A wait a stopped run left behind does not count for the next run (else its bound,
        # long past, would let the first reset out at once).
        learner._plant_found = lambda: True
        graph.append({30})
        learner._settle.began = time.monotonic() - 100.0
        assert learner.start_run()[0] and learner.phase is Phase.WAIT_PLANT
        assert learner.stop_run()[0]
    finally:
        learner.destroy_node()
        rclpy.shutdown(context=ctx)
