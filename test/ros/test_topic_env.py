"""TopicEnv and TopicVectorEnv (sutton_rl/ros/topic_env.py) against plant nodes in this process.

The plants (the project's :class:`~sutton_rl.ros.plant.PlantNode`, and small test plants
that break one rule each) run in the module's private rclpy context, each spun by a thread
of its own; the environments use their own private context, as a user's would, so every
message crosses DDS between two participants.
"""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

pytestmark = pytest.mark.requires_ros

_ns = itertools.count()

#: A short timeout for the fault tests; the others use the env's default.
SHORT = 1.5


def _namespace() -> str:
    return f"/topic_env_{os.getpid()}_{next(_ns)}"


class _Spinner:
    """Spin some nodes in a thread of their own (a plant runs beside the env, as another process would)."""

    def __init__(self, context: object, nodes: list) -> None:
        from rclpy.executors import SingleThreadedExecutor

        self.nodes = nodes
        self.executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            self.executor.add_node(node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=1.0)
        for node in self.nodes:
            node.destroy_node()


@pytest.fixture
def spin(ros_context: object) -> Iterator[Callable[..., object]]:
    """``spin(node)`` runs ``node`` in a thread until the test ends; returns the node."""
    spinners: list[_Spinner] = []

    def start(node: object) -> object:
        spinners.append(_Spinner(ros_context, [node]))
        return node

    try:
        yield start
    finally:
        for s in spinners:
            s.close()


@pytest.fixture
def plant(ros_context: object, spin: Callable[..., object]) -> Callable[..., tuple[str, object]]:
    """``plant(**params)`` -> (namespace, PlantNode) running in a fresh namespace."""
    from rclpy.parameter import Parameter

    from sutton_rl.ros.plant import PlantNode

    def make(**params: object) -> tuple[str, object]:
        ns = _namespace()
        node = PlantNode(context=ros_context, namespace=ns,
                         parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        return ns, spin(node)

    return make


class _TestPlant:
    """A plant of one rule broken (or none): ``seed`` kinds, a delay, junk before each state.

    ``seed``: ``"none"`` (no such parameter), ``"read_only"``, ``"string"`` or
    ``"no_services"`` (no parameter services at all); ``delay``: seconds before each step's
    reply; ``ignore_actions``: never step; ``junk``: publish these malformed states before
    each real one.
    """

    def __init__(self, context: object, ns: str, *, seed: str = "none", delay: float = 0.0,
                 ignore_actions: bool = False, junk: tuple = (), obs_dim: int = 2) -> None:
        from rcl_interfaces.msg import ParameterDescriptor
        from rclpy.node import Node
        from std_msgs.msg import Float64MultiArray, Int64MultiArray
        from std_srvs.srv import Trigger

        from sutton_rl.ros.qos import STEP_QOS

        self.node = Node("test_plant", namespace=ns, context=context,
                         start_parameter_services=seed != "no_services")
        if seed == "read_only":
            self.node.declare_parameter("seed", 0, ParameterDescriptor(read_only=True))
        elif seed == "string":
            self.node.declare_parameter("seed", "zero")
        self._msg = Float64MultiArray
        self.delay, self.ignore, self.junk, self.obs_dim = delay, ignore_actions, junk, obs_dim
        self.trial, self.step = -1, 0
        self.pub_state = self.node.create_publisher(Float64MultiArray, "state", STEP_QOS)
        self.pub_reward = self.node.create_publisher(Float64MultiArray, "reward", STEP_QOS)
        self.node.create_subscription(Int64MultiArray, "action", self._on_action, STEP_QOS)
        self.node.create_service(Trigger, "reset", self._on_reset)

    def _state(self, status: int, applied: int) -> None:
        for data in self.junk:
            self.pub_state.publish(self._msg(data=[float(v) for v in data]))
        x = [0.1 * self.trial + 0.01 * self.step] * self.obs_dim
        self.pub_state.publish(self._msg(data=[float(self.trial), float(self.step), float(status), float(applied), *x]))

    def _on_reset(self, request: object, response: object) -> object:
        self.trial += 1
        self.step = 0
        self._state(0, -1)
        response.success, response.message = True, f"trial={self.trial}"
        return response

    def _on_action(self, msg: object) -> None:
        k, t, a = msg.data
        if self.ignore or k != self.trial or t != self.step:
            return
        if self.delay:
            time.sleep(self.delay)
        self.step += 1
        self.pub_reward.publish(self._msg(data=[float(k), float(self.step), -1.0]))
        self._state(1 if self.step >= 3 else 0, int(a))


@pytest.fixture
def test_plant(ros_context: object, spin: Callable[..., object]) -> Callable[..., tuple[str, _TestPlant]]:
    def make(**kwargs: object) -> tuple[str, _TestPlant]:
        ns = _namespace()
        p = _TestPlant(ros_context, ns, **kwargs)
        spin(p.node)
        return ns, p

    return make


def _box(dim: int = 2) -> object:
    from gymnasium import spaces

    return spaces.Box(-np.ones(dim), np.ones(dim), dtype=np.float64)


# -- TopicEnv on the project's plant ------------------------------------------------------


def test_check_env_passes_against_a_running_plant_node(plant) -> None:
    import warnings

    from gymnasium.utils.env_checker import check_env

    from sutton_rl.ros.topic_env import TopicEnv

    ns, _ = plant(task="mountain_car", max_steps=200)
    with TopicEnv.for_task("mountain_car", ns) as env, warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        check_env(env)
    # The only warning: an env made without gymnasium.make has no spec to test render modes with.
    assert [str(w.message) for w in seen if "render modes" not in str(w.message)] == []


@pytest.mark.parametrize("task", ["mountain_car", "acrobot"])
def test_trajectories_equal_the_registered_gymnasium_env(plant, task: str) -> None:
    """reset(seed=S), reset(), reset(seed=S) again and the same actions: the registered env's numbers, bit for bit."""
    import gymnasium

    import sutton_rl_env.gym  # noqa: F401 - registers the ids
    from sutton_rl.ros.topic_env import TopicEnv

    ids = {"mountain_car": "sutton_rl/MountainCar-v0", "acrobot": "sutton_rl/Acrobot-v0"}
    max_steps = 60
    ns, node = plant(task=task, seed=0, max_steps=max_steps)
    ref = gymnasium.make(ids[task], max_steps=max_steps).unwrapped
    rng = np.random.default_rng(5)
    with TopicEnv.for_task(task, ns) as env:
        for seed in (17, None, 17, 4):
            obs, info = env.reset(seed=seed)
            want, _ = ref.reset(seed=seed)
            assert obs.dtype == np.float64 and np.array_equal(obs, want)
            assert info == {"trial": 0 if seed is not None else 1, "step": 0, "applied_action": -1}
            ended, t = False, 0
            while not ended:
                a = int(rng.integers(3))
                got = env.step(a)
                exp = ref.step(a)
                t += 1
                assert np.array_equal(got[0], exp[0]) and got[1:4] == exp[1:4], (seed, t)
                assert got[4] == {"trial": info["trial"], "step": t, "applied_action": a}
                ended = got[2] or got[3]
            assert t <= max_steps
    assert node.dropped == {}


def test_step_after_the_end_and_bad_input_are_refused(plant) -> None:
    from sutton_rl.ros.topic_env import TopicEnv
    from sutton_rl_env.base import ResetNeeded

    ns, _ = plant(task="mountain_car", max_steps=2)
    with TopicEnv.for_task("mountain_car", ns) as env:
        with pytest.raises(ResetNeeded, match="call reset"):
            env.step(0)
        env.reset(seed=1)
        for bad in (3, -1, 1.0, True, "1"):
            with pytest.raises(ValueError, match=r"action .* is not allowed; allowed: an integer in \[0, 2\]"):
                env.step(bad)
        assert env.step(np.int64(1))[3] is False
        assert env.step(np.array(1))[3] is True  # truncated by the plant's max_steps
        with pytest.raises(ResetNeeded, match="has ended"):
            env.step(1)
        with pytest.raises(ValueError, match="seed = -1 is not allowed"):
            env.reset(seed=-1)
        with pytest.raises(ValueError, match=r"reset options \['state'\] are not supported"):
            env.reset(options={"state": [0.0, 0.0]})
        env.reset(options={})  # check_env's call
    env.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()


def test_constructor_refuses_bad_arguments_in_one_line() -> None:
    from gymnasium import spaces

    from sutton_rl.ros.topic_env import TopicEnv, TopicVectorEnv

    cases = [
        (lambda: TopicEnv("/a b", _box(), 3), r"namespace = '/a b' is not allowed"),
        (lambda: TopicEnv("/a", spaces.Discrete(3), 3), r"observation_space = .* allowed: a 1-D gymnasium.spaces.Box"),
        (lambda: TopicEnv("/a", _box(), 0), r"n_actions = 0 is not allowed"),
        (lambda: TopicEnv("/a", _box(), 3, timeout=0), r"timeout = 0 is not allowed"),
        (lambda: TopicEnv.for_task("cartpole", "/a"), r"task.name = 'cartpole' is invalid"),
        (lambda: TopicVectorEnv(["/a", "a/"], _box(), 3), r"/a given more than once"),
        (lambda: TopicVectorEnv([], _box(), 3), r"namespaces = \[\] is not allowed"),
        (lambda: TopicVectorEnv(["/a"], _box(), 3, autoreset_mode="Later"), r"autoreset_mode = 'Later' is not allowed"),
    ]
    for make, match in cases:
        with pytest.raises(ValueError, match=match) as err:
            make()
        assert "\n" not in str(err.value)


def test_from_config_reads_the_spaces_of_a_learner_config() -> None:
    from sutton_rl.ros.topic_env import TopicEnv

    with TopicEnv.from_config("config/puddle_world.yaml", "/nowhere") as env:
        assert env.observation_space.shape == (2,) and env.action_space.n == 4
        assert np.array_equal(env.observation_space.low, [0.0, 0.0])


# -- seeding ------------------------------------------------------------------------------


@pytest.mark.parametrize(("kind", "why"), [
    ("none", r"has no 'seed' parameter"),
    ("read_only", r"'seed' parameter is read-only"),
    ("string", r"'seed' parameter is not an integer"),
    ("no_services", r"offers no parameter services"),
])
def test_a_seed_is_refused_with_the_reason_where_the_plant_has_none(test_plant, kind: str, why: str) -> None:
    from sutton_rl.ros.topic_env import SeedNotSupported, TopicEnv

    ns, _ = test_plant(seed=kind)
    with TopicEnv(ns, _box(), 3, timeout=5.0) as env:
        with pytest.raises(SeedNotSupported, match=why + r".*reset\(\) without a seed"):
            env.reset(seed=3)
        obs, info = env.reset()  # unseeded works
        assert info["trial"] == 0 and obs.shape == (2,)


def test_a_seed_outside_the_plants_range_names_the_range(plant) -> None:
    from sutton_rl.ros.topic_env import SeedNotSupported, TopicEnv

    ns, _ = plant(task="puddle_world")
    with TopicEnv.for_task("puddle_world", ns) as env, pytest.raises(SeedNotSupported, match=r"outside the plant's range"):
        env.reset(seed=2**63)


# -- faults -------------------------------------------------------------------------------


def test_no_plant_times_out_naming_what_is_missing() -> None:
    from sutton_rl.ros.topic_env import PlantTimeout, TopicEnv

    ns = _namespace()
    with TopicEnv(ns, _box(), 3, timeout=0.5) as env:
        t0 = time.monotonic()
        with pytest.raises(PlantTimeout, match=rf"within 0.5 s: .*the service {ns}/reset.*ros2 node list"):
            env.reset()
        assert time.monotonic() - t0 < 5.0


@pytest.mark.slow  # seconds of lock-step or a timeout
def test_a_silent_plant_times_out_and_the_trial_needs_a_reset(test_plant) -> None:
    from sutton_rl.ros.topic_env import PlantTimeout, TopicEnv
    from sutton_rl_env.base import ResetNeeded

    ns, _ = test_plant(ignore_actions=True)
    with TopicEnv(ns, _box(), 3, timeout=SHORT) as env:
        env.reset()
        with pytest.raises(PlantTimeout, match=r"reward and state of key \(0, 1\) after action \[0, 0, 2\]"):
            env.step(2)
        with pytest.raises(ResetNeeded):
            env.step(2)
        assert env.reset()[1]["trial"] == 1


def test_malformed_states_are_dropped_with_their_reason(test_plant) -> None:
    from sutton_rl.ros.topic_env import TopicEnv

    junk = ((0.0, 0.0, 0.0, -1.0, 0.5),  # wrong length
            (0.0, 0.0, 0.0, -1.0, float("nan"), 0.0),  # not finite
            (0.0, 0.0, 7.0, -1.0, 0.5, 0.5),  # no status code
            (0.5, 0.0, 0.0, -1.0, 0.5, 0.5))  # trial not an integer
    ns, _ = test_plant(junk=junk)
    with TopicEnv(ns, _box(), 3, timeout=5.0) as env:
        obs, info = env.reset()
        assert info["trial"] == 0 and np.array_equal(obs, [0.0, 0.0])
        obs, r, term, trunc, info = env.step(1)
        assert np.array_equal(obs, [0.01, 0.01]) and r == -1.0 and not term
        for t in (2, 3):
            obs, r, term, trunc, info = env.step(0)
        assert term and not trunc and info == {"trial": 0, "step": 3, "applied_action": 0}
        counts = env.dropped
    assert {k: counts.get(k) for k in ("wrong_length", "not_finite", "bad_status", "bad_key")} == {
        "wrong_length": 4, "not_finite": 4, "bad_status": 4, "bad_key": 4}


# -- TopicVectorEnv -----------------------------------------------------------------------


def _policy(rng: np.random.Generator, obs: np.ndarray) -> np.ndarray:
    """Pump energy (mountain car), with random actions mixed in: trials both reach the goal and truncate."""
    pump = np.where(obs[:, 1] >= 0.0, 2, 0)
    return np.where(rng.random(len(obs)) < 0.3, rng.integers(0, 3, len(obs)), pump)


@pytest.mark.slow  # seconds of lock-step or a timeout
@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_vector_env_equals_gymnasium_sync_vector_env_step_for_step(plant, mode: str) -> None:
    import gymnasium
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    import sutton_rl_env.gym  # noqa: F401 - registers the ids
    from sutton_rl.ros.topic_env import TopicVectorEnv

    max_steps = 140
    ns = [plant(task="mountain_car", seed=0, max_steps=max_steps)[0] for _ in range(2)]
    ref = SyncVectorEnv([lambda: gymnasium.make("sutton_rl/MountainCar-v0", max_steps=max_steps)] * 2,
                        autoreset_mode=AutoresetMode(mode))
    rng_a, rng_b = np.random.default_rng(2), np.random.default_rng(2)
    ends = {"terminated": 0, "truncated": 0, "autoreset": 0}
    with TopicVectorEnv.for_task("mountain_car", ns, autoreset_mode=mode) as env:
        assert env.metadata["autoreset_mode"] is AutoresetMode(mode)
        assert env.single_action_space.n == 3 and env.action_space.shape == (2,)
        obs, infos = env.reset(seed=[11, 12])
        want, _ = ref.reset(seed=[11, 12])
        assert np.array_equal(obs, want) and not np.array_equal(obs[0], obs[1])
        assert list(infos["trial"]) == [0, 0]
        for t in range(700):
            a = _policy(rng_a, obs)
            assert np.array_equal(a, _policy(rng_b, want))
            obs, rew, term, trunc, infos = env.step(a)
            want, rew_w, term_w, trunc_w, infos_w = ref.step(a)
            assert np.array_equal(obs, want), t
            assert np.array_equal(rew, rew_w) and np.array_equal(term, term_w) and np.array_equal(trunc, trunc_w), t
            if mode == "SameStep" and "final_obs" in infos_w:
                for i in np.flatnonzero(infos_w["_final_obs"]):
                    assert np.array_equal(infos["final_obs"][i], infos_w["final_obs"][i])
            ends["terminated"] += int(term.sum())
            ends["truncated"] += int(trunc.sum())
            ends["autoreset"] += int((infos["step"] == 0).sum())
        assert env.dropped == [{}, {}]
    ref.close()
    # The run covered both kinds of end and the autoresets after them.
    assert ends["terminated"] >= 2 and ends["truncated"] >= 2 and ends["autoreset"] >= 4, ends


@pytest.mark.slow  # seconds of lock-step or a timeout
def test_vector_env_steps_the_plants_concurrently(test_plant) -> None:
    """Two plants that take 0.4 s per step: one vector step takes about 0.4 s, not 0.8 s."""
    from sutton_rl.ros.topic_env import TopicVectorEnv

    delay = 0.4
    ns = [test_plant(delay=delay)[0] for _ in range(2)]
    with TopicVectorEnv(ns, _box(), 3, timeout=10.0) as env:
        obs, _ = env.reset()
        took = []
        for _ in range(3):
            t0 = time.monotonic()
            obs, rew, term, trunc, infos = env.step(np.array([1, 2]))
            took.append(time.monotonic() - t0)
        assert list(infos["applied_action"]) == [1, 2] and term.all()
        obs, rew, term, trunc, infos = env.step(np.array([0, 0]))  # next-step autoreset: trial 1 starts
        assert list(infos["trial"]) == [1, 1] and list(infos["step"]) == [0, 0] and not rew.any()
    assert min(took) < 1.5 * delay, took


def test_vector_env_reset_mask_and_disabled_autoreset(test_plant) -> None:
    from sutton_rl.ros.topic_env import TopicVectorEnv
    from sutton_rl_env.base import ResetNeeded

    ns = [test_plant()[0] for _ in range(2)]
    with TopicVectorEnv(ns, _box(), 3, autoreset_mode="Disabled") as env:
        env.reset()
        for _ in range(3):
            obs, rew, term, trunc, infos = env.step(np.array([1, 1]))
        assert term.all()
        with pytest.raises(ResetNeeded, match="autoreset is disabled"):
            env.step(np.array([1, 1]))
        with pytest.raises(ValueError, match="reset_mask"):
            env.reset(options={"reset_mask": np.array([1, 0])})
        obs, infos = env.reset(options={"reset_mask": np.array([True, False])})
        assert list(infos["_trial"]) == [True, False] and infos["trial"][0] == 1
        with pytest.raises(ResetNeeded, match="autoreset is disabled"):
            env.step(np.array([1, 1]))  # plant 1 still ended
        env.reset(options={"reset_mask": np.array([False, True])})
        obs, rew, term, trunc, infos = env.step(np.array([2, 2]))
        assert list(infos["trial"]) == [1, 1] and list(infos["step"]) == [1, 1]
        with pytest.raises(ValueError, match=r"shape \(2,\)"):
            env.step(np.array([1, 1, 1]))
        with pytest.raises(ValueError, match="list of 2 seeds"):
            env.reset(seed=[1, 2, 3])
