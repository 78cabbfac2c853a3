"""The topic adapter's file and trial core without ROS: message paths over a fields dict, refusals, rewards."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from sutton_rl.adapter import AdapterCore, RewardFunctionError, read_field, write_field
from sutton_rl.adapter_config import adapter_from_dict
from sutton_rl.core.config import ConfigError

FIELDS = {  # what get_fields_and_field_types() gives for these types
    "sensor_msgs/msg/JointState": {"header": "std_msgs/Header", "name": "sequence<string>",
                                   "position": "sequence<double>", "velocity": "sequence<double>"},
    "std_msgs/msg/Header": {"stamp": "builtin_interfaces/Time", "frame_id": "string"},
    "builtin_interfaces/msg/Time": {"sec": "int32", "nanosec": "uint32"},
    "geometry_msgs/msg/Twist": {"linear": "geometry_msgs/Vector3", "angular": "geometry_msgs/Vector3"},
    "geometry_msgs/msg/Vector3": {"x": "double", "y": "double", "z": "double"},
    "geometry_msgs/msg/PoseWithCovariance": {"covariance": "double[36]"},
    "std_srvs/srv/Empty": {},
}
BASE = {
    "mode": "lockstep",
    "topics": {"joint_states": {"type": "sensor_msgs/msg/JointState"}, "cmd_vel": {"type": "geometry_msgs/msg/Twist"}},
    "observation": ["joint_states.position[0]", "joint_states.velocity[0]"],
    "action": {"cmd_vel.linear.x": [-1.0, 0.0, 1.0]},
    "goal": {"low": [0.5, float("-inf")], "high": [float("inf"), float("inf")]},
    "reset": {"service": "reset_simulation", "type": "std_srvs/srv/Empty"},
}


def _config(**changes):
    return adapter_from_dict({**BASE, **changes}, FIELDS.get)


def test_the_stand_in_file_resolves():
    c = _config()
    assert (c.obs_dim, c.n_actions, c.command_topics, c.observed_topics) == (2, 3, ("cmd_vel",), ("joint_states",))
    assert c.observation[0].segments == (("position", 0),) and c.observation[0].leaf == "double"
    assert c.action[0][0].segments == (("linear", None), ("x", None))


@pytest.mark.parametrize("changes, words", [
    ({"observation": ["joint_states.positon[0]"]}, "has no field 'positon' (did you mean 'position'?)"),
    ({"observation": ["joint_states.position"]}, "index it, e.g. position[0]"),
    ({"observation": ["joint_states.header.frame_id"]}, "ends at a string, not a number"),
    ({"observation": ["joint_state.position[0]"]}, "is not in topics (did you mean joint_states?)"),
    ({"topics": {**BASE["topics"], "joint_states": {"type": "sensor_msgz/msg/JointState"}}}, "an installed message type"),
    ({"reward": {"function": "no_such_package.rewards:f"}}, "cannot import no_such_package.rewards"),
    ({"reward": {"function": "math:no_such_function"}}, "math has no function 'no_such_function'"),
    ({"action": {"cmd_vel.linear.x": [-1.0, 1.0], "cmd_vel.angular.z": [0.0]}}, "as many values in each list"),
    ({"reset": {"service": "reset", "type": "std_srvs/srv/Empty"}}, "not `reset`"),
    ({"modee": "lockstep"}, "unknown key (did you mean mode?)"),
])
def test_a_bad_file_is_refused_in_one_line(changes, words):
    with pytest.raises(ConfigError) as err:
        _config(**changes)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_fixed_arrays_are_indexed_within_their_length():
    topics = {"pose": {"type": "geometry_msgs/msg/PoseWithCovariance"}, "cmd_vel": {"type": "geometry_msgs/msg/Twist"}}
    assert _config(topics=topics, observation=["pose.covariance[35]"], goal=None).observation[0].leaf == "double"
    with pytest.raises(ConfigError, match=r"an index in \[0, 35\]"):
        _config(topics=topics, observation=["pose.covariance[36]"], goal=None)


def test_fields_are_read_and_written_through_the_paths():
    c = _config()
    msg = SimpleNamespace(position=[0.25], velocity=[-0.01])
    assert [read_field(msg, p) for p in c.observation] == [0.25, -0.01]
    cmd = SimpleNamespace(linear=SimpleNamespace(x=0.0))
    write_field(cmd, c.action[0][0], c.action[0][1][2])
    assert cmd.linear.x == 1.0


def test_the_core_ends_a_trial_in_the_goal_and_a_raising_function_is_one_line():
    core = AdapterCore(_config())
    core.observe([-0.5, 0.0])
    assert core.reset() == 0
    core.observe([0.4, 0.01])
    core.advance(2)
    assert core.running and list(core.reward_buf) == [0, 1, -1.0]
    core.observe([0.5, 0.01])
    core.advance(2)
    assert not core.running and core.state_buf[2] == 1  # terminated in the goal box

    def bad(obs, action, step):
        raise ValueError("boom\nsecond line")

    c = _config(reward={"function": "math:floor"}, goal=None)
    core = AdapterCore(c.__class__(**{**c.__dict__, "reward": c.reward.__class__(0.0, "x:bad", bad)}))
    core.observe([0.0, 0.0])
    core.reset()
    with pytest.raises(RewardFunctionError, match="reward function x:bad raised ValueError: boom$"):
        core.advance(0)
