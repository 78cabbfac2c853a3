"""ROS 2 plant node serving any Gymnasium environment on the topic contract.

``sutton-rl plant --ros-args -p gymnasium_id:=MountainCar-v0`` (``plant`` dispatches here
when ``gymnasium_id`` is given, or when its ``config_file`` describes a Gymnasium task)::

    sutton-rl plant --ros-args -p gymnasium_id:=CartPole-v1 -p seed:=3
    sutton-rl plant --ros-args -p gymnasium_id:=MountainCar-v0 -p gymnasium_kwargs:='"{goal_velocity: 0.01}"'
    sutton-rl plant --ros-args -p config_file:=gym_cartpole.yaml     # the learner's config: id, kwargs, seed

Any environment with a ``Discrete`` action space and a ``Box`` observation space is served
(:func:`sutton_rl_env.gym.make_env` refuses anything else in one line, and an unknown id
with its close matches). It is the plant node of :mod:`sutton_rl.ros.plant` with another
trial core: the same topics, services, lock-step and real-time modes, drop rules and
runtime parameters; only the dynamics are the environment's (:class:`GymCore`):

* ``terminated`` → status 1 (terminal), ``truncated`` (the environment's ``TimeLimit``,
  e.g. MountainCar-v0's 200 steps) → status 2; ``max_steps`` adds a plant-side limit;
* the observation, flattened, is ``x`` of ``state``; the contract's action ``a`` is the
  environment's ``start + a`` (``Discrete(n, start)``);
* ``seed`` as for our plants: trial ``k`` starts with ``env.reset(seed=n_k)``, ``n_k``
  the ``k``-th number of the run's start stream (:class:`sutton_rl_env.gym.SeededEnv`), so
  the same seed gives the same trials; setting ``seed`` restarts the streams and the trial
  count.

Parameters: ``gymnasium_id`` and ``gymnasium_kwargs`` (keyword arguments of
``gymnasium.make`` as a YAML/JSON mapping in a string: rcl reads ``-p`` values as YAML,
hence the inner quotes above), both read-only; ``config_file``/``variant`` (defaults of
both and of ``seed`` from a learner config whose ``task.interface`` has a
``gymnasium_id``); ``seed``, ``mode``, ``rate_hz``, ``action_timeout``, ``safe_action``
(no environment has a known zero action: it must be set in real-time mode), ``max_steps``
as :mod:`sutton_rl.ros.plant`.  Needs the optional extra ``pip install 'sutton_rl[gym]'``.
"""

from __future__ import annotations

import sys
from array import array
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from types import SimpleNamespace
from typing import Any

import numpy as np
import yaml
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterException

from sutton_rl.core.config import ConfigError
from sutton_rl.experiment import resolve_config
from sutton_rl.plant import TrialCore, check_run_fields
from sutton_rl.ros.main import run_node, spin_slice
from sutton_rl.ros.params import check_command_line, command_line_parameters, declare
from sutton_rl.ros.plant import PlantNode

PROG = "sutton-rl plant"
#: The parameters that make ``sutton-rl plant`` serve a Gymnasium environment.
GYM_PARAMETERS = ("gymnasium_id", "gymnasium_kwargs")
_INSTALL = "pip install 'sutton_rl[gym]'"


def _parse_kwargs(text: str) -> dict[str, Any]:
    """The ``gymnasium_kwargs`` parameter: '' or a YAML/JSON mapping; ``ValueError`` in one line."""
    if not text.strip():
        return {}
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"gymnasium_kwargs = {text!r} is not YAML/JSON: {str(exc).splitlines()[0]}") from None
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise ValueError(f"gymnasium_kwargs = {text!r} is not allowed; allowed: a mapping of keyword arguments, "
                         "e.g. '{max_episode_steps: 500}'")
    return dict(value)


@dataclass(frozen=True)
class GymPlantConfig:
    """The Gymnasium plant node's configuration (its ROS parameters), validated.

    ``n_actions`` is the environment's (read from its action space by the node); the run
    and timing fields follow the rules of :func:`sutton_rl.plant.check_run_fields`.
    """

    gymnasium_id: str
    n_actions: int
    gymnasium_kwargs: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 0
    mode: str = "lockstep"
    rate_hz: float = 5.0
    action_timeout: float = 0.5
    safe_action: int = -1
    max_steps: int = 0
    clock_dt: float = 0.0

    def __post_init__(self) -> None:
        """Validate every field; ``ValueError`` names the field, the value and what is allowed."""
        owner = type(self).__name__
        if not isinstance(self.gymnasium_id, str) or not self.gymnasium_id.strip():
            raise ValueError(f"{owner}.gymnasium_id = {self.gymnasium_id!r} is not allowed; allowed: a Gymnasium id")
        if not isinstance(self.gymnasium_kwargs, Mapping):
            raise ValueError(f"{owner}.gymnasium_kwargs = {self.gymnasium_kwargs!r} is not allowed; allowed: a mapping")
        if not isinstance(self.n_actions, int) or self.n_actions < 1:
            raise ValueError(f"{owner}.n_actions = {self.n_actions!r} is not allowed; allowed: an integer >= 1")
        checked = check_run_fields(self, self.n_actions, -1, f"gymnasium_id {self.gymnasium_id!r}")
        checked["gymnasium_kwargs"] = dict(self.gymnasium_kwargs)
        for name, value in checked.items():  # object.__setattr__ because the dataclass is frozen
            object.__setattr__(self, name, value)


class GymCore(TrialCore):
    """The trials of a Gymnasium environment (:class:`sutton_rl_env.gym.SeededEnv`), driven by actions."""

    def __init__(self, config: GymPlantConfig, env: Any, state_buf: array | None = None,
                 reward_buf: array | None = None) -> None:
        """Serve ``env`` (a :class:`~sutton_rl_env.gym.SeededEnv`, reseeded here with ``config.seed``)."""
        self.env = env
        env.reseed(config.seed)
        super().__init__(env.interface.obs_dim, env.interface.n_actions, config, state_buf, reward_buf)

    def reseed(self, seed: int) -> None:
        """Restart the streams and the trial count as a fresh plant with ``seed`` would."""
        self.env.reseed(seed)
        self._restart()

    def _draw_start(self, x: np.ndarray) -> None:
        self.env.reset(x)

    def _apply(self, action: int, x: np.ndarray) -> tuple[float, bool, bool]:
        return self.env.step(action, x)


class GymPlantNode(PlantNode):
    """The plant node serving a Gymnasium environment (see the module docstring).

    Construct it like :class:`~sutton_rl.ros.plant.PlantNode`; a bad id, keyword
    arguments the environment refuses or unsupported spaces raise ``ValueError`` (one line).
    """

    _env: Any = None

    def _declare_parameters(self) -> GymPlantConfig:
        try:
            from sutton_rl_env.gym import SeededEnv
        except ImportError as exc:
            raise ValueError(f"gymnasium_id needs gymnasium ({exc}); install it with {_INSTALL}") from None
        defaults = SimpleNamespace(**{f.name: f.default for f in fields(GymPlantConfig) if f.name != "gymnasium_id"})
        defaults.gymnasium_id, defaults.gymnasium_kwargs = "", ""
        from_file = self._config_file_defaults()
        if from_file is not None:
            interface = from_file.task.interface
            if not interface.gymnasium_id:
                raise ValueError(f"config_file describes task {from_file.task.name!r}, not a Gymnasium environment "
                                 "(no task.interface.gymnasium_id); serve it with -p task:=... instead")
            defaults.gymnasium_id = interface.gymnasium_id
            defaults.gymnasium_kwargs = (
                yaml.safe_dump(dict(interface.gymnasium_kwargs), default_flow_style=True).strip()
                if interface.gymnasium_kwargs else ""
            )
            defaults.seed = from_file.seed
        env_id = declare(self, "gymnasium_id", defaults.gymnasium_id, ParameterDescriptor(
            description="the Gymnasium environment to serve (Discrete actions, Box observations)",
            read_only=True))
        kwargs = _parse_kwargs(declare(self, "gymnasium_kwargs", defaults.gymnasium_kwargs, ParameterDescriptor(
            description="keyword arguments of gymnasium.make as a YAML/JSON mapping ('' for none)",
            read_only=True)))
        self._env = SeededEnv(env_id, kwargs)  # GymnasiumError (a ValueError): one line
        n_actions = self._env.interface.n_actions
        run = self._declare_run_parameters(defaults, n_actions, None,
                                           "the start stream of sutton_rl.core.rng.stream_states(seed), one "
                                           "env.reset(seed=...) per trial")
        return GymPlantConfig(gymnasium_id=env_id, n_actions=n_actions, gymnasium_kwargs=kwargs, **run)

    def _make_core(self, state_buf: array, reward_buf: array) -> TrialCore:
        return GymCore(self._config, self._env, state_buf, reward_buf)

    def _describe(self) -> str:
        c = self._config
        i = self._env.interface
        return (f"{c.gymnasium_id} (Gymnasium, kwargs {dict(c.gymnasium_kwargs) or 'none'}, "
                f"{i.obs_dim} observations, {i.n_actions} actions)")

    def destroy_node(self) -> None:
        """Destroy the node and close the environment."""
        super().destroy_node()
        if self._env is not None:
            self._env.close()


# ----------------------------------------------------------------------------- program


def _yaml_has_key(data: Any, key: str) -> bool:
    if isinstance(data, Mapping):
        return any(k == key and str(v).strip() for k, v in data.items()) or any(
            _yaml_has_key(v, key) for v in data.values())
    return False


def wants_gymnasium(args: Sequence[str]) -> bool:
    """Whether the plant program's ``args`` ask for a Gymnasium environment.

    Yes when ``gymnasium_id`` is given (``-p``, or in a ``--params-file``), or when the
    ``config_file`` given describes a Gymnasium task (``task.interface.gymnasium_id``).
    A file that cannot be read says no here: the plant node then reports it in one line.
    """
    params, files = command_line_parameters(args)
    if params.get("gymnasium_id", "").strip():
        return True
    for path in files:
        try:
            with open(path, encoding="utf-8") as fh:
                if _yaml_has_key(yaml.safe_load(fh), "gymnasium_id"):
                    return True
        except (OSError, yaml.YAMLError, UnicodeDecodeError):
            continue
    cfile = params.get("config_file", "").strip()
    if cfile:
        try:
            with open(resolve_config(cfile), encoding="utf-8") as fh:
                data = yaml.safe_load(fh)
        except (ConfigError, OSError, yaml.YAMLError, UnicodeDecodeError):
            return False
        task = data.get("task") if isinstance(data, Mapping) else None
        interface = task.get("interface") if isinstance(task, Mapping) else None
        return isinstance(interface, Mapping) and bool(interface.get("gymnasium_id"))
    return False


def _usage() -> str:
    rows = "\n".join(f"  -p {name}:=..." for name in (
        "gymnasium_id", "gymnasium_kwargs", "config_file", "variant", "seed", "mode", "rate_hz", "action_timeout",
        "safe_action", "max_steps"))
    return (
        f"usage: {PROG} --ros-args -p gymnasium_id:=ID [-p NAME:=VALUE ...]\n\n"
        "Any Gymnasium environment (Discrete actions, Box observations) as a plant on the sutton_rl topic\n"
        f"contract (docs/TOPICS.md); needs {_INSTALL}.\n"
        f"parameters:\n{rows}\n"
        "(see 'ros2 param describe' or the module docstring of sutton_rl.ros.gym_plant)"
    )


def _kwargs_hint(line: str) -> str:
    # rcl reads a -p value as YAML, and a mapping is no parameter value: it must be a string.
    if "gymnasium_kwargs" not in line:
        return ""
    return ("give the mapping as a YAML string, e.g. -p gymnasium_kwargs:='\"{max_episode_steps: 500}\"': "
            "quotes inside the shell's quotes")


def main(argv: list[str] | None = None) -> int:
    """Run the Gymnasium plant node until SIGINT/SIGTERM; 0 after a signal, 2 for bad arguments (one line)."""
    args = list(sys.argv[1:] if argv is None else argv)
    refused = check_command_line(PROG, args, _usage, hint=_kwargs_hint)
    if refused is not None:
        return refused
    from rclpy.experimental import EventsExecutor

    return run_node(PROG, args, lambda ctx: GymPlantNode(context=ctx), EventsExecutor, spin=spin_slice,
                    errors=(ValueError, ParameterException))


if __name__ == "__main__":
    sys.exit(main())
