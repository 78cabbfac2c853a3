"""Simulated time (issue 20): a lock-step plant's ``clock``, a recorder stamping by it, and liveness on wall time.

* A lock-step plant with ``clock_dt`` publishes ``rosgraph_msgs/Clock`` on ``clock``, one
  ``clock_dt`` a step, monotonic across trials; a recorder with ``use_sim_time:=true`` (and
  ``-r /clock:=clock``) stamps each message with it: its log times advance by ``clock_dt`` a
  step, within one ``clock_dt`` of the plant's simulated time.
* A learner with ``use_sim_time:=true`` whose plant (and with it the clock) stops mid-trial
  still aborts the trial after ``plant_timeout`` of wall time: its watchdog runs on a steady
  clock (on a ROS-time timer a stalled clock stopped it, and the dead plant was never noticed).
* A real-time plant with ``use_sim_time:=true`` paces ``rate_hz`` by the ROS clock: against a
  ``/clock`` at half of real time it steps at half the wall rate.
"""

from __future__ import annotations

import threading
import time

import pytest

pytestmark = pytest.mark.requires_ros

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402
from recordings import _read_all  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from sutton_rl.contract import END_ABORTED  # noqa: E402
from sutton_rl.ros.learner import LearnerNode, Phase  # noqa: E402
from sutton_rl.ros.plant import PlantNode  # noqa: E402
from sutton_rl.ros.qos import STEP_QOS, TRIAL_QOS  # noqa: E402

SIM = ["--ros-args", "-r", "/clock:=clock"]
DT = 0.01


def _params(**kw) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in kw.items()]


def _spin_until(executor, cond, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        executor.spin_once(timeout_sec=0.02)


@pytest.fixture
def ctx():
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


@pytest.mark.slow  # a recorded run on a clock: ~2 s
def test_a_sim_time_recording_advances_by_clock_dt_a_step(ctx, tmp_path) -> None:
    # The recorder program's executor: rclpy 7.1.6's EventsExecutor fails on a raw-subscription
    # node with use_sim_time (SystemError: null argument to internal routine, measured).
    from rclpy.executors import SingleThreadedExecutor

    from sutton_rl.ros.recorder import RecorderNode

    ns, trials = "/sim_rec", 4
    plant = PlantNode(context=ctx, namespace=ns, parameter_overrides=_params(task="mountain_car", seed=2,
                                                                            max_steps=60, clock_dt=DT))
    recorder = RecorderNode(context=ctx, namespace=ns, cli_args=SIM, parameter_overrides=_params(
        use_sim_time=True, directory=str(tmp_path), topics=["state", "trial_summary", "trial_trajectory"]))
    executor = SingleThreadedExecutor(context=ctx)
    for n in (plant, recorder):
        executor.add_node(n)
    learner = None
    try:
        _spin_until(executor, lambda: recorder.count_publishers(f"{ns}/state") >= 1
                    and plant._pub_state.get_subscription_count() >= 1)
        learner = LearnerNode(context=ctx, namespace=ns, cli_args=SIM, parameter_overrides=_params(
            use_sim_time=True, config_file="mountain_car.yaml", seed=2, trials=trials))
        executor.add_node(learner)
        _spin_until(executor, lambda: learner.runs_done == 1)
        sim_steps = plant._sim_clock.steps
        # Every state (each step's and each start state) and each trial's summary and trajectory.
        _spin_until(executor, lambda: recorder.recording.messages_written >= sim_steps + 3 * trials)
        path = recorder.recording.paths[0]
        recorder.close()
    finally:
        executor.shutdown()
        for n in (learner, recorder, plant):
            if n is not None:
                n.destroy_node()
    _, _, _, msgs = _read_all(path)
    states = [(m.log_time, [int(v) for v in d.data[:3]]) for t, _, _, m, d in msgs if t == f"{ns}/state"]
    assert len(states) == sim_steps + trials  # every step's state and every start state
    # The plant's simulated time of each state: steps so far (a start state: those before its trial).
    done, expected = 0, []
    for _, (_trial, step, _status) in states:
        done += step > 0  # a step's state comes after its clock tick; a start state at the last one's time
        expected.append(done * DT)
    log = [t / 1e9 for t, _ in states]
    off = [abs(a - b) for a, b in zip(log, expected, strict=True)]
    bad = [(i, states[i][1], log[i], expected[i]) for i in range(len(off)) if off[i] > DT + 1e-9]
    assert max(off) <= DT + 1e-9, f"{bad[:5]} log time off the plant's simulated time by up to {max(off)} s"
    assert log == sorted(log) and log[-1] == pytest.approx(sim_steps * DT, abs=DT)
    # Stepping by clock_dt, not by wall time: the run took far more simulated steps than seconds.
    assert log[-1] - log[0] >= (sim_steps - 2) * DT


@pytest.mark.slow  # seconds of (simulated) time
def test_a_stalled_clock_still_aborts_the_trial_after_plant_timeout_of_wall_time(ctx) -> None:
    from rclpy.executors import SingleThreadedExecutor

    ns = "/sim_stall"
    plant = PlantNode(context=ctx, namespace=ns, parameter_overrides=_params(task="mountain_car", clock_dt=DT))
    learner = LearnerNode(context=ctx, namespace=ns, cli_args=SIM, parameter_overrides=_params(
        use_sim_time=True, trials=0, plant_timeout=1.0))
    observer = rclpy.create_node("observer", namespace=ns, context=ctx)
    summaries: list[list[float]] = []
    observer.create_subscription(Float64MultiArray, "trial_summary", lambda m: summaries.append(list(m.data)),
                                 TRIAL_QOS)
    executor = SingleThreadedExecutor(context=ctx)
    for n in (plant, learner, observer):
        executor.add_node(n)
    try:
        _spin_until(executor, lambda: learner.phase is Phase.RUNNING and learner.learner.step > 20)
        executor.remove_node(plant)  # the plant, and the clock with it, stop mid-trial
        stalled = time.monotonic()
        _spin_until(executor, lambda: summaries and int(summaries[-1][4]) == END_ABORTED, 20.0)
        waited = time.monotonic() - stalled
        assert 1.0 <= waited < 5.0, waited
    finally:
        executor.shutdown()
        for n in (learner, observer, plant):
            n.destroy_node()


@pytest.mark.slow  # seconds of (simulated) time
def test_a_real_time_plant_follows_a_half_speed_clock(ctx) -> None:
    from rclpy.experimental import EventsExecutor  # the plant program's
    from rosgraph_msgs.msg import Clock

    ns, rate_hz, wall_s = "/sim_half", 20.0, 4.0
    feeder = rclpy.create_node("clock_feeder", context=ctx)
    clock_pub = feeder.create_publisher(Clock, "/clock", 10)
    plant = PlantNode(context=ctx, namespace=ns, parameter_overrides=_params(
        task="mountain_car", mode="realtime", rate_hz=rate_hz, use_sim_time=True, action_timeout=3600.0))
    driver = rclpy.create_node("driver", namespace=ns, context=ctx)
    states: list[float] = []
    driver.create_subscription(Float64MultiArray, "state", lambda m: states.append(time.monotonic()), STEP_QOS)
    executor = EventsExecutor(context=ctx)
    for n in (feeder, plant, driver):
        executor.add_node(n)
    stop = threading.Event()
    t0 = time.monotonic()

    def feed() -> None:  # /clock at half of real time, every 5 ms of wall time
        while not stop.is_set():
            ns_ = int((time.monotonic() - t0) * 0.5e9)
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(ns_, 1_000_000_000)
            clock_pub.publish(msg)
            time.sleep(0.005)

    thread = threading.Thread(target=feed, daemon=True)
    thread.start()
    try:
        _spin_until(executor, lambda: clock_pub.get_subscription_count() >= 1)
        plant.core.reset()  # a trial runs (the reset service's effect, without a learner)
        begin = time.monotonic()
        _spin_until(executor, lambda: time.monotonic() - begin >= wall_s, wall_s + 5)
        stepped = plant.core.step
        rate = stepped / wall_s
        assert rate == pytest.approx(rate_hz * 0.5, rel=0.2), f"{stepped} steps in {wall_s} s of wall time"
    finally:
        stop.set()
        thread.join(timeout=5)
        executor.shutdown()
        for n in (plant, driver, feeder):
            n.destroy_node()
