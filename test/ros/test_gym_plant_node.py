"""The Gymnasium plant node (sutton_rl/ros/gym_plant.py) in-process, against a test-side driver.

The node and the driver share a private rclpy context (conftest's ``ros_context``), each
test in a namespace of its own. The trajectories are checked against the environment
driven directly (:class:`sutton_rl_env.gym.SeededEnv`, the same seeding), the status codes
against Gymnasium's ``terminated``/``truncated``.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from plant_driver import Driver

pytestmark = pytest.mark.requires_ros

gymnasium = pytest.importorskip("gymnasium")

_namespaces = itertools.count()


class OffsetActions(gymnasium.Env):
    """A 1-D walk on [-1, 1] with actions Discrete(3, start=-1): the contract's a is the env's a - 1."""

    def __init__(self) -> None:
        self.observation_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), dtype=np.float64)
        self.action_space = gymnasium.spaces.Discrete(3, start=-1)
        self.x = 0.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.5, 0.5))
        return np.array([self.x]), {}

    def step(self, action):
        assert action in (-1, 0, 1), action
        self.x = float(np.clip(self.x + 0.25 * action, -1.0, 1.0))
        return np.array([self.x]), -1.0, self.x >= 1.0, False, {}


if "test/OffsetActions-v0" not in gymnasium.registry:
    gymnasium.register("test/OffsetActions-v0", entry_point=OffsetActions)


@pytest.fixture
def gym_pair(ros_context: object) -> Iterator[Callable[..., tuple[object, Driver]]]:
    """``gym_pair(**params)`` -> (Gymnasium plant node, connected driver), in a fresh namespace."""
    from rclpy.parameter import Parameter

    from sutton_rl.ros.gym_plant import GymPlantNode

    made: list[tuple[object, Driver]] = []

    def make(**params: object) -> tuple[object, Driver]:
        ns = f"/gym_plant_test_{os.getpid()}_{next(_namespaces)}"
        overrides = [Parameter(name, value=value) for name, value in params.items()]
        plant = GymPlantNode(context=ros_context, namespace=ns, parameter_overrides=overrides)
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


def _pump(obs: np.ndarray) -> int:
    """Mountain car's energy-pumping policy: push the way the car moves (reaches the goal in ~100 steps)."""
    return 2 if obs[1] >= 0.0 else 0


def test_lockstep_trials_are_the_environments_with_terminated_1_and_truncated_2(gym_pair) -> None:
    from sutton_rl_env.gym import SeededEnv

    seed = 5
    plant, drv = gym_pair(gymnasium_id="MountainCar-v0", seed=seed)
    ref = SeededEnv("MountainCar-v0", seed=seed)
    x = np.zeros(2)
    policy = np.random.default_rng(0)
    for trial, pumping in enumerate((True, False)):
        k = drv.reset()
        assert k == trial
        ref.reset(x)
        s = drv.states[(k, 0)]
        assert s[:4] == (k, 0, 0, -1) and np.array_equal(s[4:], x)
        t = 0
        while True:
            a = _pump(x) if pumping else int(policy.integers(3))
            s = drv.step(k, t, a)
            r, terminated, truncated = ref.step(a, x)
            t += 1
            status = 1 if terminated else 2 if truncated else 0
            assert s[:4] == (k, t, status, a) and np.array_equal(s[4:], x), (k, t)
            assert drv.rewards[(k, t)] == r == -1.0
            if status:
                break
        # The pumping trial reaches the goal (terminated); the random one hits the 200-step TimeLimit.
        assert (status, t < 200) == (1, True) if pumping else (status, t) == (2, 200)
    drv.act(1, 200, 0)  # after the end: dropped, nothing published
    assert drv.spin_until(lambda: plant.dropped.get("ended", 0) == 1)
    assert (1, 201) not in drv.states
    ref.close()


@pytest.mark.slow  # trials run twice: ~2 s
def test_the_same_seed_gives_the_same_trials_and_setting_it_restarts_them(gym_pair) -> None:
    from rclpy.parameter import Parameter

    plant, drv = gym_pair(gymnasium_id="CartPole-v1", seed=3)
    starts = [drv.states[(drv.reset(), 0)][4:] for _ in range(3)]
    assert len({tuple(s) for s in starts}) == 3  # each trial its own start
    (result,) = plant.set_parameters([Parameter("seed", value=3)])
    assert result.successful
    again = [drv.states[(drv.reset(), 0)][4:] for _ in range(3)]
    assert drv.reset() == 3 and again == starts  # the trial count restarted too (then went on)
    _, other = gym_pair(gymnasium_id="CartPole-v1", seed=3)
    assert [other.states[(other.reset(), 0)][4:] for _ in range(3)] == starts  # a fresh node: the same


@pytest.mark.slow  # two plants' trials: ~2 s
def test_gymnasium_kwargs_and_a_plant_side_limit(gym_pair) -> None:
    plant, drv = gym_pair(gymnasium_id="MountainCar-v0", gymnasium_kwargs="{max_episode_steps: 4}")
    k = drv.reset()
    assert [drv.step(k, t, 1)[2] for t in range(4)] == [0, 0, 0, 2]  # the TimeLimit of the kwargs
    plant2, drv2 = gym_pair(gymnasium_id="MountainCar-v0", max_steps=2)
    k = drv2.reset()
    assert [drv2.step(k, t, 1)[2] for t in range(2)] == [0, 2]  # the node's own max_steps


def test_a_discrete_space_with_a_start_gets_contract_actions_shifted(gym_pair) -> None:
    plant, drv = gym_pair(gymnasium_id="test/OffsetActions-v0", seed=1)
    k = drv.reset()
    x0 = drv.states[(k, 0)][4]
    x1 = drv.step(k, 0, 2)[4]  # contract 2 = env +1
    x2 = drv.step(k, 1, 0)[4]  # contract 0 = env -1
    assert np.isclose(x1, min(x0 + 0.25, 1.0)) and np.isclose(x2, x1 - 0.25)
    drv.act(k, 2, 3)  # out of the contract's range(3)
    assert drv.spin_until(lambda: plant.dropped.get("bad_index", 0) == 1)


def test_realtime_steps_with_the_safe_action_when_the_learner_is_silent(gym_pair) -> None:
    plant, drv = gym_pair(gymnasium_id="MountainCar-v0", mode="realtime", rate_hz=50.0, action_timeout=0.2,
                          safe_action=1)
    k = drv.reset()
    assert drv.spin_until(lambda: (k, 3) in drv.states)
    drv.act(k, 0, 2)
    assert drv.spin_until(lambda: any(s[3] == 2 for s in drv.order))
    assert drv.spin_until(lambda: any(s[3] == 1 and s[1] > 3 for s in drv.order if s[1] > 0))
    applied = [int(s[3]) for s in drv.order if s[1] > 0]
    assert [a for a, _ in itertools.groupby(applied)][:3] == [1, 2, 1]


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"gymnasium_id": "Mountaincar-v0"}, r"not a registered Gymnasium environment .*close matches: MountainCar-v0"),
        ({"gymnasium_id": "MountainCarContinuous-v0"}, r"continuous action space .*supported: a Discrete"),
        ({"gymnasium_id": "FrozenLake-v1"}, r"Discrete observation space .*supported: .*Box observation"),
        ({"gymnasium_id": "CartPole-v1", "gymnasium_kwargs": "{nope: 1}"}, r"gymnasium_kwargs = \{'nope': 1\} refused"),
        ({"gymnasium_id": "CartPole-v1", "gymnasium_kwargs": "[1, 2]"}, r"gymnasium_kwargs = .* a mapping"),
        ({"gymnasium_id": "CartPole-v1", "mode": "realtime"}, r"safe_action = -1 .*real-time"),
        ({"gymnasium_id": "CartPole-v1", "safe_action": 2}, "safe_action"),
        ({"gymnasium_id": ""}, r"gymnasium_id = '' is not allowed"),
    ],
)
def test_bad_parameters_are_refused_at_start_up_in_one_line(ros_context, params: dict, match: str) -> None:
    from rclpy.exceptions import ParameterException
    from rclpy.parameter import Parameter

    from sutton_rl.ros.gym_plant import GymPlantNode

    overrides = [Parameter(name, value=value) for name, value in params.items()]
    with pytest.raises((ValueError, ParameterException), match=match) as exc:
        GymPlantNode(context=ros_context, namespace="/bad_gym_params", parameter_overrides=overrides)
    assert "\n" not in str(exc.value)


def test_the_plant_program_dispatches_on_gymnasium_id(tmp_path) -> None:
    from sutton_rl.experiment import find_config
    from sutton_rl.ros.gym_plant import wants_gymnasium

    assert wants_gymnasium(["--ros-args", "-p", "gymnasium_id:=CartPole-v1"])
    assert wants_gymnasium(["--ros-args", "--param", "plant:gymnasium_id:=CartPole-v1", "-r", "__ns:=/a"])
    assert not wants_gymnasium(["--ros-args", "-p", "task:=acrobot"])
    assert not wants_gymnasium(["--ros-args", "-p", "gymnasium_id:="])
    assert not wants_gymnasium(["-p", "gymnasium_id:=CartPole-v1"])  # not a ROS argument
    params = tmp_path / "p.yaml"
    params.write_text("plant:\n  ros__parameters:\n    gymnasium_id: Acrobot-v1\n")
    assert wants_gymnasium(["--ros-args", "--params-file", str(params)])
    assert wants_gymnasium(["--ros-args", "-p", f"config_file:={find_config('gym_cartpole.yaml')}"])
    assert not wants_gymnasium(["--ros-args", "-p", "config_file:=mountain_car.yaml"])
    assert not wants_gymnasium(["--ros-args", "-p", "config_file:=no_such_file.yaml"])  # the node reports it


def test_config_file_gives_the_environment_and_the_seed(gym_pair) -> None:
    from sutton_rl.experiment import find_config, load_experiment

    path = find_config("gym_cartpole.yaml")
    plant, drv = gym_pair(config_file=str(path))
    exp = load_experiment(path)
    assert plant.config.gymnasium_id == "CartPole-v1" and plant.config.seed == exp.seed
    assert drv.reset() == 0
