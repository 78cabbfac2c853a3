"""Tests of the ROS 2 plant node (sutton_rl_env/plant_node.py), the contract plant and the launch files.

In-process tests run the plant node and a test-side driver (action publisher, state and
reward subscribers, reset client) in one private rclpy context, each test in a namespace
of its own. Subprocess tests start ``test/support/contract_plant.py`` and ``sutton-rl plant`` and
drive them the same way over DDS (the domain is private to the session, see conftest.py).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from plant_driver import Driver

pytestmark = pytest.mark.requires_ros

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

TASKS = ("mountain_car", "puddle_world", "acrobot")


# -- the pure config (no DDS) ----------------------------------------------------------


def test_config_defaults_and_zero_actions() -> None:
    from sutton_rl.plant import PlantNodeConfig

    c = PlantNodeConfig()
    assert (c.task, c.seed, c.mode, c.rate_hz, c.action_timeout, c.max_steps) == (
        "mountain_car", 0, "lockstep", 5.0, 0.5, 0)
    assert c.safe_action == 1  # mountain car's zero throttle
    assert PlantNodeConfig(task="acrobot").safe_action == 1  # zero torque
    assert PlantNodeConfig(task="puddle_world").safe_action == -1  # none; unused in lock-step
    assert PlantNodeConfig(task="puddle_world", mode="realtime", safe_action=3).safe_action == 3


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"task": "cartpole"}, r"PlantNodeConfig\.task = 'cartpole' .*allowed: one of"),
        ({"seed": -1}, r"PlantNodeConfig\.seed = -1 "),
        ({"mode": "fast"}, r"PlantNodeConfig\.mode = 'fast' "),
        ({"rate_hz": 0.0}, r"PlantNodeConfig\.rate_hz = 0\.0 "),
        ({"action_timeout": float("nan")}, r"PlantNodeConfig\.action_timeout = nan "),
        ({"safe_action": 3}, r"PlantNodeConfig\.safe_action = 3 .*\[-1, 2\]"),
        ({"max_steps": -5}, r"PlantNodeConfig\.max_steps = -5 "),
        ({"task": "puddle_world", "mode": "realtime"}, r"safe_action = -1 .*puddle_world.*real-time"),
        ({"plant": {"gravity": -1.0}}, r"MountainCarConfig\.gravity = -1\.0 "),
        ({"plant": {"mass": 1.0}}, r"task\.plant\.mass"),
    ],
)
def test_config_rejects_bad_values_naming_the_field(changes: dict, match: str) -> None:
    from sutton_rl.plant import PlantNodeConfig

    with pytest.raises(ValueError, match=match):
        PlantNodeConfig(**changes)


# -- in-process: plant node + test driver ----------------------------------------------


_namespaces = itertools.count()


@pytest.fixture
def pair(ros_context: object) -> Iterator[Callable[..., tuple[object, Driver]]]:
    """``pair(**params)`` -> (plant node, connected driver), in a fresh namespace."""
    from rclpy.parameter import Parameter

    from sutton_rl.ros.plant import PlantNode

    made: list[tuple[object, Driver]] = []

    def make(**params: object) -> tuple[object, Driver]:
        ns = f"/plant_test_{os.getpid()}_{next(_namespaces)}"
        overrides = [Parameter(name, value=value) for name, value in params.items()]
        plant = PlantNode(context=ros_context, namespace=ns, parameter_overrides=overrides)
        driver = Driver(ros_context, ns, (plant,))
        made.append((plant, driver))
        driver.wait_connected()
        return plant, driver

    try:
        yield make
    finally:
        for plant, driver in made:
            driver.close()
            plant.destroy_node()


def _heuristic(task: str, obs: np.ndarray) -> int:
    """A policy that reaches the goal: pump energy (mountain car), head up-right (puddle world)."""
    if task == "mountain_car":
        return 2 if obs[1] >= 0.0 else 0
    return 2 if obs[0] < obs[1] else 0


@pytest.mark.parametrize("task", ["mountain_car", "puddle_world"])
def test_lockstep_trajectories_are_bit_identical_to_the_plant_class(pair, task: str) -> None:
    from sutton_rl_env.registry import PLANTS

    seed, max_steps = 11, 200
    plant, drv = pair(task=task, seed=seed, max_steps=max_steps)
    spec = PLANTS[task]
    env = spec.plant_cls(max_steps=max_steps)
    policy = np.random.default_rng(0)
    ends = []
    for trial in range(3):
        k = drv.reset()
        assert k == trial
        obs, _ = env.reset(seed=seed if trial == 0 else None)
        s = drv.states[(k, 0)]
        assert s[:4] == (k, 0, 0, -1) and len(s) == 4 + spec.obs_dim
        assert np.array_equal(s[4:], obs)
        t = 0
        while True:
            # Trial 0 reaches the goal; trials 1, 2 wander until the plant's step limit.
            a = _heuristic(task, obs) if trial == 0 else int(policy.integers(spec.n_actions))
            s = drv.step(k, t, a)
            obs, reward, terminated, truncated, _ = env.step(a)
            t += 1
            status = 1 if terminated else 2 if truncated else 0
            assert s[:4] == (k, t, status, a)
            assert np.array_equal(s[4:], obs), (k, t)
            assert drv.rewards[(k, t)] == reward  # each state has its reward, same key
            if status:
                break
        ends.append(status)
        if trial == 0:
            # After the goal the plant ignores actions until the next reset.
            drv.act(k, t, 1)
            assert drv.spin_until(lambda: plant.dropped.get("ended", 0) == 1)
    assert ends == [1, 2, 2]
    assert all(len(s) == 4 + spec.obs_dim for s in drv.states.values())
    assert set(drv.rewards) == {key for key in drv.states if key[1] > 0}


def test_truncation_by_max_steps_then_actions_dropped_until_reset(pair) -> None:
    plant, drv = pair(task="mountain_car", seed=1, max_steps=3)
    k = drv.reset()
    statuses = [drv.step(k, t, 2)[2] for t in range(3)]
    assert statuses == [0, 0, 2]
    drv.act(k, 3, 2)
    assert drv.spin_until(lambda: plant.dropped.get("ended", 0) == 1)
    k2 = drv.reset()
    assert k2 == k + 1
    # Conclusive, not a short wait: the plant counted the action as dropped before the reset
    # (the count is read above), and its one state writer delivers in order, so a state (k, 4)
    # published for it would have arrived before the reset's (k2, 0).
    assert (k2, 0) in drv.states and (k, 4) not in drv.states and (k, 4) not in drv.rewards
    assert [s[:2] for s in drv.order] == [(k, 0), (k, 1), (k, 2), (k, 3), (k2, 0)]
    assert drv.step(k2, 0, 0)[:4] == (k2, 1, 0, 0)


def test_bad_actions_are_dropped_and_the_plant_keeps_running(pair) -> None:
    plant, drv = pair(task="puddle_world", seed=2)
    drv.act(0, 0, 1)  # before any reset
    assert drv.spin_until(lambda: plant.dropped.get("no_trial", 0) == 1)
    k = drv.reset()
    drv.act(k, 0, 4)  # index out of range
    drv.act(k, 0, -1)
    drv.act(k + 1, 0, 1)  # another trial
    drv.act(k, 1, 1)  # a step not reached
    drv.act(k, 0)  # too short
    drv.act(k, 0, 1, 0)  # too long
    assert drv.step(k, 0, 2)[:4] == (k, 1, 0, 2)  # a good action still works
    drv.act(k, 0, 1)  # stale step (another action than the one applied there: not a duplicate)
    assert drv.step(k, 1, 3)[:4] == (k, 2, 0, 3)
    assert plant.dropped == {"no_trial": 1, "bad_index": 2, "other_trial": 1, "other_step": 2, "malformed": 2}
    assert plant.republished == 0
    assert sorted(drv.states) == [(k, 0), (k, 1), (k, 2)]


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"task": "cartpole"}, "task"),
        ({"seed": -1}, "seed"),
        ({"mode": "fast"}, "mode"),
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"task": "acrobot", "safe_action": 3}, "safe_action"),
        ({"task": "puddle_world", "mode": "realtime"}, "safe_action"),
        ({"plant.gravity": -1.0}, "gravity"),
        ({"seed": "abc"}, "seed"),
    ],
)
def test_bad_parameters_are_rejected_at_start_up(ros_context, params: dict, match: str) -> None:
    from rclpy.exceptions import ParameterException
    from rclpy.parameter import Parameter

    from sutton_rl.ros.plant import PlantNode

    overrides = [Parameter(name, value=value) for name, value in params.items()]
    with pytest.raises((ValueError, ParameterException), match=match):
        PlantNode(context=ros_context, namespace="/bad_params", parameter_overrides=overrides)


def test_runtime_parameter_changes(pair) -> None:
    from rclpy.parameter import Parameter

    plant, drv = pair(task="acrobot", seed=0)
    for name, value, why in [
        ("task", "mountain_car", "read-only"),
        ("mode", "realtime", "read-only"),
        ("max_steps", -1, "range"),
        ("safe_action", 3, "range"),
        ("action_timeout", 1, "type"),
    ]:
        (result,) = plant.set_parameters([Parameter(name, value=value)])
        assert not result.successful, (name, value, why)
        assert result.reason
    assert plant.config.task == "acrobot" and plant.config.max_steps == 0
    (result,) = plant.set_parameters([Parameter("max_steps", value=2)])
    assert result.successful and plant.config.max_steps == 2
    k = drv.reset()
    assert [drv.step(k, t, 1)[2] for t in range(2)] == [0, 2]


def test_setting_the_seed_restarts_streams_and_trial_count(pair) -> None:
    """A manager reseeds the plant between runs: it then acts as a fresh plant with that seed."""
    from rclpy.parameter import Parameter

    from sutton_rl_env.registry import MountainCar

    plant, drv = pair(task="mountain_car", seed=1)
    drv.reset()
    drv.reset()
    (result,) = plant.set_parameters([Parameter("seed", value=7)])
    assert result.successful
    assert drv.reset() == 0
    obs, _ = MountainCar().reset(seed=7)
    assert np.array_equal(drv.states[(0, 0)][4:], obs)


def test_realtime_applies_the_latest_action_or_the_safe_one(pair) -> None:
    from rclpy.parameter import Parameter

    from sutton_rl_env.registry import PuddleWorld

    plant, drv = pair(task="puddle_world", seed=4, mode="realtime", rate_hz=50.0, action_timeout=0.2, safe_action=3)
    k = drv.reset()
    assert drv.spin_until(lambda: (k, 3) in drv.states)
    drv.act(k, 0, 2)  # behind the plant's step: still the latest command
    drv.act(k, 10_000, 1)  # ahead of the plant: dropped
    drv.act(k + 1, 0, 0)  # another trial: dropped
    assert drv.spin_until(lambda: any(s[3] == 2 for s in drv.order))
    first = next(int(s[1]) for s in drv.order if s[3] == 2)
    # 0.2 s after the action the plant falls back to the safe action.
    assert drv.spin_until(lambda: any(s[3] == 3 and s[1] > first for s in drv.order))
    last = max(int(s[1]) for s in drv.order)
    assert drv.spin_until(lambda: all((k, t) in drv.rewards for t in range(1, last + 1)))
    applied = [int(drv.states[(k, t)][3]) for t in range(1, last + 1)]  # every step arrived
    assert applied[0] == 3 and applied[-1] == 3
    runs = [a for a, _ in itertools.groupby(applied)]
    assert runs == [3, 2, 3]  # safe, then the latest action, then safe after the timeout
    assert 1 <= applied.count(2) <= 15  # ~0.2 s at 50 Hz (generous: the machine is shared)
    assert plant.dropped == {"ahead": 1, "other_trial": 1}
    # The applied actions are what the learner learns from: the trajectory is the class's.
    env = PuddleWorld()
    obs, _ = env.reset(seed=4)
    assert np.array_equal(drv.states[(k, 0)][4:], obs)
    for t, a in enumerate(applied, start=1):
        obs, reward, *_ = env.step(a)
        assert np.array_equal(drv.states[(k, t)][4:], obs) and drv.rewards[(k, t)] == reward
    # A real-time puddle world needs a safe action: -1 (the task's zero action) is refused.
    (result,) = plant.set_parameters([Parameter("safe_action", value=-1)])
    assert not result.successful and "safe_action" in result.reason


def test_a_duplicate_action_gets_the_steps_reply_again_and_no_step(pair) -> None:
    """Lock-step resend rule (docs/TOPICS.md): the learner lost the reply, or the plant its action."""
    import time

    plant, drv = pair(task="mountain_car", seed=6, max_steps=3)
    k = drv.reset()
    first = drv.step(k, 0, 2)
    reward = drv.rewards[(k, 1)]
    drv.order.clear()
    del drv.states[(k, 1)], drv.rewards[(k, 1)]
    time.sleep(0.06)  # past REPUBLISH_MIN_INTERVAL_S since the step
    drv.act(k, 0, 2)  # the same action again: a resend
    assert drv.spin_until(lambda: (k, 1) in drv.states and (k, 1) in drv.rewards, 10.0)
    assert drv.states[(k, 1)] == first and drv.rewards[(k, 1)] == reward  # unchanged
    assert plant.core.step == 1 and plant.republished == 1
    drv.act(k, 0, 2)  # again at once: counted, not published again within 50 ms
    assert drv.spin_until(lambda: plant.dropped.get("duplicate", 0) == 2)
    assert plant.republished == 1
    # The last step of a trial: its reply is published again after the end, too.
    drv.step(k, 1, 0)
    last = drv.step(k, 2, 0)
    assert last[2] == 2  # truncated by the plant's max_steps
    del drv.states[(k, 3)]
    time.sleep(0.06)
    drv.act(k, 2, 0)
    assert drv.spin_until(lambda: (k, 3) in drv.states, 10.0) and drv.states[(k, 3)] == last
    assert plant.core.step == 3 and plant.republished == 2


@pytest.mark.slow  # waits out the action timeout
def test_realtime_a_resent_action_does_not_keep_it_applied_past_the_timeout(pair) -> None:
    """A learner that hears nothing resends its last action; the plant falls back to the safe action anyway."""
    import time

    plant, drv = pair(task="puddle_world", seed=4, mode="realtime", rate_hz=50.0, action_timeout=0.2, safe_action=3)
    k = drv.reset()
    assert drv.spin_until(lambda: (k, 2) in drv.states)
    s = max(t for (_, t) in drv.states)
    drv.act(k, s, 2)
    sent = time.monotonic()
    while time.monotonic() - sent < 1.0:  # the same action again every 50 ms, for 1 s
        drv.spin_for(0.05)
        drv.act(k, s, 2)
    assert plant.dropped.get("duplicate", 0) >= 10
    applied = [int(st[3]) for st in drv.order if st[1] > s]
    assert 2 in applied, applied
    first = applied.index(2)
    # Back to the safe action ~0.2 s (~10 steps at 50 Hz) after the one real command, resends or not.
    assert applied[-1] == 3 and 3 in applied[first:], applied
    assert applied[first:].count(2) <= 25, applied  # generous: a shared machine
