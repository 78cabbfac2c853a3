"""Gymnasium both ways, the plants' side: our plants as ``gymnasium.Env``, any Gymnasium env for the contract.

This is the Gymnasium layer: it sits above the plants (which, like the learning core,
never import gymnasium; ``test/unit/test_layers.py`` checks) and needs the optional
extra ``pip install 'sutton_rl[gym]'`` (gymnasium 1.x).

**Our plants as Gymnasium environments.**  Importing this module registers

=============================  ==========================  =====================
Gymnasium id                   class                       plant
=============================  ==========================  =====================
``sutton_rl/MountainCar-v0``   :class:`MountainCarEnv`     ``mountain_car``
``sutton_rl/PuddleWorld-v0``   :class:`PuddleWorldEnv`     ``puddle_world``
``sutton_rl/Acrobot-v0``       :class:`AcrobotEnv`         ``acrobot``
=============================  ==========================  =====================

so ``import sutton_rl_env.gym; gymnasium.make("sutton_rl/MountainCar-v0")`` works, and so
does ``gymnasium.make("sutton_rl_env.gym:sutton_rl/MountainCar-v0")`` without the import.
Each environment drives the plant class itself (:class:`sutton_rl_env.base.PlantEnv`):
the same compiled dynamics and the same seeding, so ``reset(seed=S)`` and the same
actions give the plant class's trajectory step for step, and ``reset()`` continues the
run's start-state stream (the next trial of the same run, as the runner draws it).
Keyword arguments: ``config`` (the plant's config object, or a mapping of its fields,
e.g. ``config={"gravity": 0.003}``) and ``max_steps`` (truncation, as the plant class;
``gymnasium.make(..., max_episode_steps=N)`` wraps a ``TimeLimit`` instead).

**Any Gymnasium environment for the contract.**  :func:`make_env` builds an environment
with a ``Discrete`` action space and a ``Box`` observation space (anything else is refused
naming what is supported; an unknown id lists the close matches of ``gymnasium.registry``)
and :func:`env_interface` reads what a learner must know of it (:class:`EnvInterface`):
the observation size and bounds (infinite where the space is unbounded) and the number of
actions. :class:`SeededEnv` drives it as a contract plant: trial ``k`` is
``env.reset(seed=...)`` with the ``k``-th number of the run's start stream, so the same
run seed gives the same trials. The plant node :mod:`sutton_rl.ros.gym_plant` serves it on
the topics; the learner's config describes it with ``task.interface.gymnasium_id``
(:class:`sutton_rl.experiment.PlantInterface`).
"""

from __future__ import annotations

import difflib
import importlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from sutton_rl.core.rng import STREAM_START, next_u64, stream_states
from sutton_rl_env.base import PlantEnv
from sutton_rl_env.registry import PLANTS, PlantSpec

#: The Gymnasium namespace of our plants.
NAMESPACE = "sutton_rl"

#: Bounds at least this large are "unbounded": some environments write
#: ``np.finfo(np.float32).max`` instead of infinity, which no tile coder can span.
UNBOUNDED = float(np.finfo(np.float32).max)

#: What a contract plant can serve, for the messages that refuse anything else.
SUPPORTED = "a Discrete(n) action space and a Box observation space"


class GymnasiumError(ValueError):
    """A Gymnasium id, its keyword arguments or its spaces cannot be served; the message says why, in one line."""


# ============================================================================= our plants as gymnasium.Env


class SuttonEnv(gymnasium.Env):
    """One of our plants as a ``gymnasium.Env`` (subclasses set :attr:`task`).

    Observation ``Box(obs_low, obs_high, float64)`` (the plant's bounds, the tile coder's
    default ranges), action ``Discrete(n_actions)``, reward as the plant. ``terminated``
    is the goal, ``truncated`` the plant's ``max_steps``. Seeding is the plant's: see the
    module docstring.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}
    #: The plant (a key of :data:`sutton_rl_env.registry.PLANTS`).
    task: ClassVar[str]

    def __init__(self, config: Any = None, max_steps: int | None = None, render_mode: str | None = None) -> None:
        """Build the plant: ``config`` a config object, a mapping of its fields, or ``None`` (defaults)."""
        spec: PlantSpec = PLANTS[self.task]
        if render_mode is not None:
            raise GymnasiumError(f"render_mode = {render_mode!r} is not supported; allowed: None (no rendering)")
        if isinstance(config, Mapping):
            config = spec.config_cls(**config)  # the config class names a bad field and its range
        self.plant: PlantEnv = spec.plant_cls(config, max_steps)
        self.observation_space = spaces.Box(np.asarray(spec.obs_low), np.asarray(spec.obs_high), dtype=np.float64)
        self.action_space = spaces.Discrete(spec.n_actions)
        self.render_mode = None

    def reset(self, *, seed: int | None = None,
              options: Mapping[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a trial: ``seed`` restarts the plant's streams, ``None`` continues them.

        ``options`` are the plant's (``{"state": x}``: start from ``x``). ``info["seed"]``
        is the seed of the current streams.
        """
        super().reset(seed=seed)  # Gymnasium's np_random (unused by the dynamics, kept for the API)
        return self.plant.reset(seed=seed, options=options)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` (an integer of the action space): ``(obs, reward, terminated, truncated, info)``."""
        return self.plant.step(action)


class MountainCarEnv(SuttonEnv):
    """Mountain car (Sutton 1996) as ``sutton_rl/MountainCar-v0``.

    See :class:`sutton_rl_env.mountain_car.MountainCar`.
    """

    task = "mountain_car"


class PuddleWorldEnv(SuttonEnv):
    """Puddle world (Sutton 1996) as ``sutton_rl/PuddleWorld-v0``.

    See :class:`sutton_rl_env.puddle_world.PuddleWorld`.
    """

    task = "puddle_world"


class AcrobotEnv(SuttonEnv):
    """The acrobot (Sutton 1996) as ``sutton_rl/Acrobot-v0``; see :class:`sutton_rl_env.acrobot.Acrobot`."""

    task = "acrobot"


#: Gymnasium id -> environment class, registered on import.
ENVS: dict[str, type[SuttonEnv]] = {
    f"{NAMESPACE}/MountainCar-v0": MountainCarEnv,
    f"{NAMESPACE}/PuddleWorld-v0": PuddleWorldEnv,
    f"{NAMESPACE}/Acrobot-v0": AcrobotEnv,
}


def register() -> None:
    """Register :data:`ENVS` with Gymnasium (idempotent: an id already registered is left alone)."""
    for env_id, cls in ENVS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=f"{__name__}:{cls.__name__}")


register()


# ============================================================================= any Gymnasium env for the contract


@dataclass(frozen=True)
class EnvInterface:
    """What a learner must know of a Gymnasium environment served on the contract.

    ``low``/``high`` are the observation bounds, flattened (``-inf``/``inf`` where the space
    is unbounded, :data:`UNBOUNDED`); ``action_start`` is the ``Discrete`` space's
    ``start``: the contract's action ``a`` is the environment's ``action_start + a``.
    """

    env_id: str
    obs_dim: int
    n_actions: int
    low: tuple[float, ...]
    high: tuple[float, ...]
    action_start: int = 0


def close_matches(env_id: str, n: int = 5) -> list[str]:
    """Registered Gymnasium ids that look like ``env_id`` (case-insensitive), best first."""
    ids = list(gymnasium.registry)
    by_lower: dict[str, str] = {}
    for i in ids:
        by_lower.setdefault(i.lower(), i)
    found = difflib.get_close_matches(env_id.lower(), list(by_lower), n=n, cutoff=0.6)
    return [by_lower[f] for f in found]


def _unknown(env_id: str, why: str) -> GymnasiumError:
    matches = close_matches(env_id)
    hint = (f"close matches: {', '.join(matches)}" if matches
            else f"none close among the {len(gymnasium.registry)} registered ids "
                 "(gymnasium.pprint_registry() lists them)")
    return GymnasiumError(f"gymnasium_id = {env_id!r} is not a registered Gymnasium environment ({why}); {hint}")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def make_env(env_id: str, kwargs: Mapping[str, Any] | None = None) -> gymnasium.Env:
    """``gymnasium.make(env_id, **kwargs)``, refused in one line unless it can be served on the contract.

    :class:`GymnasiumError` for an unknown id (with close matches), keyword arguments the
    environment refuses, a missing dependency, or spaces other than :data:`SUPPORTED`.
    ``module:Env-v0`` imports ``module`` first (Gymnasium's own convention).
    """
    if not isinstance(env_id, str) or not env_id.strip():
        raise GymnasiumError(f"gymnasium_id = {env_id!r} is not allowed; allowed: a registered Gymnasium id, "
                             "e.g. 'MountainCar-v0'")
    kwargs = {} if kwargs is None else kwargs
    if not isinstance(kwargs, Mapping) or not all(isinstance(k, str) for k in kwargs):
        raise GymnasiumError(f"gymnasium_kwargs = {kwargs!r} is not allowed; allowed: a mapping of keyword "
                             f"arguments of {env_id}")
    module, _, bare = env_id.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise GymnasiumError(f"gymnasium_id = {env_id!r}: cannot import module {module!r} "
                                 f"({_first_line(exc)})") from None
    name = bare if module else env_id
    if name not in gymnasium.registry:
        raise _unknown(name, "not in gymnasium.registry")
    try:
        env = gymnasium.make(name, **dict(kwargs))
    except gymnasium.error.DependencyNotInstalled as exc:
        raise GymnasiumError(f"gymnasium_id = {env_id!r} needs a dependency that is not installed: "
                             f"{_first_line(exc)}") from None
    except gymnasium.error.Error as exc:  # deprecated or otherwise unusable
        raise GymnasiumError(f"gymnasium_id = {env_id!r} cannot be made: {_first_line(exc)}") from None
    except (TypeError, ValueError) as exc:  # keyword arguments the environment does not take
        raise GymnasiumError(f"gymnasium_kwargs = {dict(kwargs)!r} refused by {env_id}: {_first_line(exc)}") from None
    try:
        check_spaces(env_id, env)
    except GymnasiumError:
        env.close()
        raise
    return env


def check_spaces(env_id: str, env: gymnasium.Env) -> None:
    """Refuse an environment whose spaces the contract cannot carry (:data:`SUPPORTED`)."""
    act, obs = env.action_space, env.observation_space
    if not isinstance(act, spaces.Discrete):
        kind = "continuous" if isinstance(act, spaces.Box) else type(act).__name__
        raise GymnasiumError(f"gymnasium_id = {env_id!r} has a {kind} action space {act}; supported: {SUPPORTED} "
                             "(the contract's action is one integer index)")
    if not isinstance(obs, spaces.Box):
        raise GymnasiumError(f"gymnasium_id = {env_id!r} has a {type(obs).__name__} observation space {obs}; "
                             f"supported: {SUPPORTED} (the contract's observation is a vector of floats)")
    if obs.shape is None or math.prod(obs.shape) < 1:
        raise GymnasiumError(f"gymnasium_id = {env_id!r} has an empty observation space {obs}; supported: {SUPPORTED}")


def env_interface(env_id: str, env: gymnasium.Env) -> EnvInterface:
    """The :class:`EnvInterface` of ``env`` (checked with :func:`check_spaces`)."""
    check_spaces(env_id, env)
    obs, act = env.observation_space, env.action_space

    def bounds(values: np.ndarray, sign: float) -> tuple[float, ...]:
        flat = np.asarray(values, dtype=np.float64).ravel()
        return tuple(sign * math.inf if not math.isfinite(v) or abs(v) >= UNBOUNDED else float(v) for v in flat)

    return EnvInterface(
        env_id=env_id,
        obs_dim=int(math.prod(obs.shape)),
        n_actions=int(act.n),
        low=bounds(obs.low, -1.0),
        high=bounds(obs.high, 1.0),
        action_start=int(act.start),
    )


def describe_env(env_id: str, kwargs: Mapping[str, Any] | None = None) -> EnvInterface:
    """Make the environment, read its :class:`EnvInterface`, close it.

    Remembered per id and keyword arguments for the life of the process: a learner node
    validates its configuration at every parameter change and run start, and an
    environment's spaces do not change meanwhile (making one can take milliseconds).
    """
    key = (env_id, repr(sorted(dict(kwargs).items())) if isinstance(kwargs, Mapping) else repr(kwargs))
    found = _DESCRIBED.get(key)
    if found is None:
        env = make_env(env_id, kwargs)
        try:
            found = _DESCRIBED[key] = env_interface(env_id, env)
        finally:
            env.close()
    return found


#: :func:`describe_env`'s memory: (id, repr of the sorted keyword arguments) -> interface.
_DESCRIBED: dict[tuple[str, str], EnvInterface] = {}


class SeededEnv:
    """A Gymnasium environment driven as a contract plant, its trials seeded by the run seed.

    The run seed gives the streams ``stream_states(seed)`` (as for our plants); each trial
    starts with ``env.reset(seed=n)``, ``n`` the next 64-bit number of the start stream, so
    trial ``k`` of seed ``S`` is the same whatever ran before in the process and however
    the environment seeds its own generator. :meth:`reseed` restarts the streams.
    Observations are written, flattened, into a caller's ``float64`` buffer.
    """

    def __init__(self, env_id: str, kwargs: Mapping[str, Any] | None = None, seed: int = 0) -> None:
        """Make the environment (:func:`make_env`: refused in one line unless it can be served)."""
        self.env = make_env(env_id, kwargs)
        self.interface = env_interface(env_id, self.env)
        self.rng = stream_states(seed)
        self._start = self.interface.action_start

    def reseed(self, seed: int) -> None:
        """Restart the streams as a fresh plant with ``seed`` would."""
        self.rng[:] = stream_states(seed)

    def trial_seed(self) -> int:
        """The seed of the next trial's ``env.reset`` (one draw of the start stream)."""
        return int(next_u64(self.rng, STREAM_START))

    def reset(self, out: np.ndarray) -> None:
        """Start a trial: ``env.reset(seed=trial_seed())``, its observation written into ``out``."""
        obs, _ = self.env.reset(seed=self.trial_seed())
        out[:] = np.asarray(obs, dtype=np.float64).ravel()

    def step(self, action: int, out: np.ndarray) -> tuple[float, bool, bool]:
        """Apply the contract's action ``action``: the observation into ``out``; ``(reward, terminated, truncated)``."""
        obs, reward, terminated, truncated, _ = self.env.step(self._start + int(action))
        out[:] = np.asarray(obs, dtype=np.float64).ravel()
        return float(reward), bool(terminated), bool(truncated)

    def close(self) -> None:
        """Close the environment (idempotent)."""
        env, self.env = self.env, None
        if env is not None:
            env.close()

    def __enter__(self) -> SeededEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
