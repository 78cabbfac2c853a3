"""Any plant on the topic contract as a Gymnasium environment: :class:`TopicEnv` and :class:`TopicVectorEnv`.

A plant on the graph (ours, ``test/support/contract_plant.py``, a simulator or a robot
speaking docs/TOPICS.md) becomes a ``gymnasium.Env``, so any Gymnasium-based agent or
library can learn on it; several plants in several namespaces become one
``gymnasium.vector.VectorEnv`` that steps them concurrently.

* ``reset(seed=None, options=None)`` calls the plant's ``reset`` service and waits for the
  start state ``[k, 0, 0, -1, x…]`` (paired by the key ``(k, 0)``; the trial ``k`` is the
  service's answer ``trial=k``). ``seed`` sets the plant's ``seed`` parameter first (the
  node serving ``reset``, found in the graph), so ``reset(seed=S)`` of a project plant
  starts where a fresh plant with seed ``S`` (and ``PlantEnv.reset(seed=S)``) starts; a
  plant without an integer, writable ``seed`` parameter refuses a seed
  (:class:`SeedNotSupported`, naming why). ``reset()`` continues the plant's streams.
* ``step(a)`` publishes ``action [k, t, a]`` and waits for ``reward`` and ``state`` with the
  key ``(k, t+1)``: ``terminated`` is status 1, ``truncated`` status 2, ``info`` holds
  ``trial``, ``step`` and ``applied_action``.
* No answer within ``timeout`` seconds raises :class:`PlantTimeout` (the step or reset
  that timed out has to be followed by a ``reset``). A malformed message (wrong length,
  NaN/inf, a status that is no status code) is dropped with its reason, counted in
  :attr:`TopicEnv.dropped` and logged (rate-limited); a dropped message changes nothing.
  An observation outside ``observation_space`` is returned as the plant sent it.

Steps are lock-step: each step returns the plant's next state ``t+1``. On a real-time
plant (``mode: realtime``) no state is skipped either, so the agent must keep up with the
plant's ``rate_hz``; ``info["applied_action"]`` says which action the plant applied.

Each environment owns its node, its executor and, by default, a private rclpy
``Context`` (``context=`` to share one); ``close()`` is idempotent and both classes are
context managers. Names, layouts and codes come from :mod:`sutton_rl.contract`, QoS
from :mod:`sutton_rl.ros.qos`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from rclpy.context import Context

from sutton_rl.experiment import PlantInterface, load_experiment, resolve_config
from sutton_rl.ros.topic_link import (  # noqa: F401 (the errors are part of this API)
    DEFAULT_TIMEOUT,
    INFO_KEYS,
    PlantFault,
    PlantLink,
    PlantTimeout,
    Reply,
    SeedNotSupported,
    Session,
    check_action,
    check_options,
    check_seed,
    check_timeout,
    plant_namespace,
)
from sutton_rl_env.base import ResetNeeded


def _spaces(observation_space: spaces.Box, n_actions: int) -> tuple[spaces.Box, spaces.Discrete]:
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise ValueError(f"observation_space = {observation_space!r} is not allowed; allowed: a 1-D "
                         "gymnasium.spaces.Box (the contract's observation is a flat vector)")
    if isinstance(n_actions, bool) or not isinstance(n_actions, (int, np.integer)) or n_actions < 1:
        raise ValueError(f"n_actions = {n_actions!r} is not allowed; allowed: an integer >= 1")
    box = spaces.Box(observation_space.low.astype(np.float64), observation_space.high.astype(np.float64),
                     dtype=np.float64)
    return box, spaces.Discrete(int(n_actions))


def interface_spaces(interface: PlantInterface) -> tuple[spaces.Box, int]:
    """``(observation_space, n_actions)`` of a plant's :class:`~sutton_rl.experiment.PlantInterface`.

    The Box is the plant's observation bounds (infinite where unknown), not the tile
    bounds: those are where the learner tiles, not where observations may lie.
    """
    low = np.array(interface.low, dtype=np.float64)
    high = np.array(interface.high, dtype=np.float64)
    return spaces.Box(low, high, dtype=np.float64), interface.n_actions


def task_spaces(task: str) -> tuple[spaces.Box, int]:
    """``(observation_space, n_actions)`` of a registered plant (``mountain_car`` …; a bad name lists them)."""
    return interface_spaces(PlantInterface.registered_task(task))


def config_spaces(config_file: str | Path, variant: str | None = None) -> tuple[spaces.Box, int]:
    """``(observation_space, n_actions)`` of the plant a learner config describes (``task`` / ``task.interface``).

    ``config_file`` is resolved like the learner's ``config_file`` parameter (a bare name
    finds the shipped ``config/``).
    """
    exp = load_experiment(resolve_config(config_file), variant)
    return interface_spaces(exp.task.interface)


# ============================================================================= TopicEnv


class TopicEnv(gymnasium.Env[np.ndarray, np.int64]):
    """One plant on the topic contract as a ``gymnasium.Env`` (see the module docstring).

    ``namespace``: the plant's namespace (``/pair1``; the topics are ``<ns>/state`` …).
    ``observation_space``: a 1-D ``Box`` (its dtype becomes float64, the contract's);
    ``n_actions``: the plant's action count (``Discrete(n_actions)``). :meth:`for_task` and
    :meth:`from_config` take both from a registered plant or a learner config file.
    ``timeout``: seconds to wait for any answer. ``context``: an initialised rclpy
    ``Context`` to use (not shut down by :meth:`close`); a private one by default.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, namespace: str = "/", observation_space: spaces.Box | None = None, n_actions: int = 0, *,
                 timeout: float = DEFAULT_TIMEOUT, context: Context | None = None) -> None:
        """Create the env's node and the plant's endpoints; the plant is waited for at the first reset."""
        super().__init__()
        self._session: Session | None = None
        ns = plant_namespace(namespace)
        self.observation_space, self.action_space = _spaces(observation_space, n_actions)
        self.namespace = ns or "/"
        self._session = Session(context, ns, timeout)
        self._link = PlantLink(self._session, ns, self.observation_space.shape[0], int(self.action_space.n))
        self._session.links.append(self._link)

    @classmethod
    def for_task(cls, task: str, namespace: str = "/", **kwargs: Any) -> TopicEnv:
        """A TopicEnv with the spaces of the registered plant ``task`` (``mountain_car`` …)."""
        box, n = task_spaces(task)
        return cls(namespace, box, n, **kwargs)

    @classmethod
    def from_config(cls, config_file: str | Path, namespace: str = "/", variant: str | None = None,
                    **kwargs: Any) -> TopicEnv:
        """A TopicEnv with the spaces a learner config file describes (its tile bounds and task)."""
        box, n = config_spaces(config_file, variant)
        return cls(namespace, box, n, **kwargs)

    @property
    def timeout(self) -> float:
        """Seconds to wait for the plant's answer."""
        return self._active().timeout

    @property
    def dropped(self) -> dict[str, int]:
        """Messages dropped so far, per reason (``wrong_length``, ``not_finite``, ``stale`` …)."""
        return dict(self._link.dropped)

    def _active(self) -> Session:
        if self._session is None or self._session.node is None:
            raise RuntimeError("the TopicEnv is closed")
        return self._session

    def wait_for_plant(self, timeout: float | None = None) -> None:
        """Wait until the plant's service and topics are there (reset does it too); :class:`PlantTimeout` if not."""
        session = self._active()
        if timeout is not None:
            saved, session.timeout = session.timeout, check_timeout(timeout)
            try:
                session.connect([self._link])
            finally:
                session.timeout = saved
        else:
            session.connect([self._link])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start the plant's next trial: ``(start observation, {"trial", "step", "applied_action"})``.

        ``seed``: set the plant's ``seed`` parameter first (:class:`SeedNotSupported` where
        it has none); ``options``: none are supported (the reset service takes no arguments).
        """
        session = self._active()
        check_options(options)
        if seed is not None:
            seed = check_seed(seed)
        super().reset(seed=seed)
        if seed is not None:
            session.connect([self._link])
            session.seed([(self._link, seed)])
        (start,) = session.reset([self._link])
        return start.obs, start.info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``action`` on the plant: ``(obs, reward, terminated, truncated, info)`` of step ``t+1``."""
        session = self._active()
        a = check_action(action, int(self.action_space.n), self.namespace)
        (s,) = session.step([self._link], [a])
        return s.obs, s.reward, s.terminated, s.truncated, s.info

    def close(self) -> None:
        """Destroy the node and executor; shut the private context down (idempotent)."""
        if self._session is not None:
            self._session.close()
            self._session = None

    def __repr__(self) -> str:
        return f"TopicEnv(namespace={self.namespace!r}, n_actions={self.action_space.n})"


# ============================================================================= TopicVectorEnv

_AUTORESET_MODES = {m.value: m for m in AutoresetMode}


class TopicVectorEnv(VectorEnv):
    """N plants on the topic contract, in N namespaces, as one ``gymnasium.vector.VectorEnv``.

    :meth:`step` publishes all N actions, then waits for all N replies in one spin loop,
    so the plants step concurrently (one process each, or robots). Observations are
    batched as ``(N, obs_dim)`` float64; the action space is ``MultiDiscrete([n] * N)``.

    **Autoreset**: Gymnasium's ``AutoresetMode.NEXT_STEP`` by default, as
    ``SyncVectorEnv``: the step after a sub-env terminated or truncated resets that plant
    (its action is ignored) and returns its start observation with reward 0 and
    ``terminated = truncated = False``. ``SAME_STEP`` resets in the same step and returns
    the start observation, with ``final_obs``/``final_info`` in the info; ``DISABLED``
    leaves it to the caller (``reset(options={"reset_mask": mask})``). The mode is in
    ``metadata["autoreset_mode"]``.

    ``reset(seed=S)`` seeds plant ``i`` with ``S + i`` (a list gives one seed per plant),
    as ``SyncVectorEnv`` does; the autoresets then continue each plant's streams.
    """

    def __init__(self, namespaces: Sequence[str], observation_space: spaces.Box | None = None, n_actions: int = 0, *,
                 timeout: float = DEFAULT_TIMEOUT, context: Context | None = None,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP) -> None:
        """Create the env's node and every plant's endpoints; the plants are waited for at the first reset."""
        self._session: Session | None = None
        if isinstance(namespaces, str) or not isinstance(namespaces, Sequence) or not namespaces:
            raise ValueError(f"namespaces = {namespaces!r} is not allowed; allowed: a non-empty list of namespaces")
        names = [plant_namespace(ns) for ns in namespaces]
        dupes = sorted({n or "/" for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"namespaces = {list(namespaces)!r} is not allowed: {', '.join(dupes)} "
                             "given more than once (one plant per namespace)")
        if isinstance(autoreset_mode, str):
            if autoreset_mode not in _AUTORESET_MODES:
                raise ValueError(f"autoreset_mode = {autoreset_mode!r} is not allowed; allowed: one of "
                                 f"{sorted(_AUTORESET_MODES)} or a gymnasium.vector.AutoresetMode")
            autoreset_mode = _AUTORESET_MODES[autoreset_mode]
        elif not isinstance(autoreset_mode, AutoresetMode):
            raise ValueError(f"autoreset_mode = {autoreset_mode!r} is not allowed; "
                             "allowed: a gymnasium.vector.AutoresetMode")
        self.autoreset_mode = autoreset_mode
        self.single_observation_space, self.single_action_space = _spaces(observation_space, n_actions)
        self.num_envs = len(names)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {"render_modes": [], "autoreset_mode": autoreset_mode}
        self.namespaces = [n or "/" for n in names]
        self._session = Session(context, "", timeout)
        obs_dim, n = self.single_observation_space.shape[0], int(self.single_action_space.n)
        self._links = [PlantLink(self._session, ns, obs_dim, n) for ns in names]
        self._session.links.extend(self._links)
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._started = np.zeros(self.num_envs, dtype=np.bool_)
        self._obs = np.zeros((self.num_envs, obs_dim), dtype=np.float64)

    @classmethod
    def for_task(cls, task: str, namespaces: Sequence[str], **kwargs: Any) -> TopicVectorEnv:
        """A TopicVectorEnv over plants of the registered ``task``."""
        box, n = task_spaces(task)
        return cls(namespaces, box, n, **kwargs)

    @classmethod
    def from_config(cls, config_file: str | Path, namespaces: Sequence[str], variant: str | None = None,
                    **kwargs: Any) -> TopicVectorEnv:
        """A TopicVectorEnv with the spaces a learner config file describes."""
        box, n = config_spaces(config_file, variant)
        return cls(namespaces, box, n, **kwargs)

    @property
    def dropped(self) -> list[dict[str, int]]:
        """Messages dropped so far per plant, per reason."""
        return [dict(link.dropped) for link in self._links]

    def _active(self) -> Session:
        if self._session is None or self._session.node is None:
            raise RuntimeError("the TopicVectorEnv is closed")
        return self._session

    def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            return [check_seed(seed) + i for i in range(self.num_envs)]
        if isinstance(seed, Sequence) and len(seed) == self.num_envs:
            return [None if s is None else check_seed(s) for s in seed]
        raise ValueError(f"seed = {seed!r} is not allowed; allowed: None, an integer >= 0 (plant i gets seed + i) "
                         f"or a list of {self.num_envs} seeds (None or integers >= 0)")

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the plants (all, or those of ``options["reset_mask"]``) concurrently: ``(obs, infos)``."""
        session = self._active()
        options = check_options(options, ("reset_mask",))
        seeds = self._seeds(seed)
        mask = np.ones(self.num_envs, dtype=np.bool_)
        if "reset_mask" in options:
            mask = options["reset_mask"]
            if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (self.num_envs,) \
                    or not mask.any():
                raise ValueError(f"options['reset_mask'] = {mask!r} is not allowed; allowed: a numpy bool array of "
                                 f"shape ({self.num_envs},) with at least one True")
        chosen = [i for i in range(self.num_envs) if mask[i]]
        links = [self._links[i] for i in chosen]
        session.connect(links)
        session.seed([(self._links[i], seeds[i]) for i in chosen if seeds[i] is not None])
        per_env = {}
        for i, start in zip(chosen, session.reset(links)):
            self._obs[i] = start.obs
            per_env[i] = start.info
        self._autoreset[chosen] = False
        self._started[chosen] = True
        return self._obs.copy(), self._infos(per_env)

    def _check_actions(self, acts: np.ndarray, stepping: list[int]) -> list[int]:
        """The actions of the stepping sub-envs as ints; ``ValueError`` naming the first bad one."""
        n_actions = int(self.single_action_space.n)
        if acts.dtype.kind in "iu" and bool(((acts >= 0) & (acts < n_actions)).all()):
            values = acts.tolist()
            return [values[i] for i in stepping]  # every one valid: the step path's one check
        return [check_action(acts[i], n_actions, self.namespaces[i]) for i in stepping]

    def _infos(self, per_env: dict[int, dict[str, Any]]) -> dict[str, Any]:
        """The vector ``infos`` of the sub-envs' infos, as Gymnasium's ``_add_info`` lays them out.

        ``{key: values, "_key": mask}`` per key of :data:`INFO_KEYS`, built at once rather
        than one sub-env at a time (the step path runs this at every vector step).
        """
        out: dict[str, Any] = {}
        if len(per_env) == self.num_envs:
            infos = [per_env[i] for i in range(self.num_envs)]
            for key in INFO_KEYS:
                out[key] = np.array([info[key] for info in infos], dtype=int)
                out[f"_{key}"] = np.ones(self.num_envs, dtype=np.bool_)
            return out
        idx = list(per_env)
        mask = np.zeros(self.num_envs, dtype=np.bool_)
        mask[idx] = True
        for key in INFO_KEYS:
            values = np.zeros(self.num_envs, dtype=int)
            values[idx] = [per_env[i][key] for i in idx]
            out[key], out[f"_{key}"] = values, mask.copy()
        return out

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every plant concurrently (with autoreset, see the class docstring)."""
        session = self._active()
        acts = np.asarray(actions)
        if acts.shape != (self.num_envs,):
            raise ValueError(f"actions of shape {acts.shape} are not allowed; allowed: shape ({self.num_envs},), "
                             "one action per plant")
        if not self._started.all():
            raise ResetNeeded(f"plants {[self.namespaces[i] for i in np.flatnonzero(~self._started)]} were never "
                              "reset: call reset() first")
        mode = self.autoreset_mode
        if mode is AutoresetMode.DISABLED and self._autoreset.any():
            ended = [self.namespaces[i] for i in np.flatnonzero(self._autoreset)]
            raise ResetNeeded(f"autoreset is disabled and plants {ended} "
                              "have ended: reset(options={'reset_mask': ...}) them first")
        n = self.num_envs
        if mode is AutoresetMode.NEXT_STEP and self._autoreset.any():
            resetting = np.flatnonzero(self._autoreset).tolist()
            stepping = np.flatnonzero(~self._autoreset).tolist()
        else:
            resetting, stepping = [], list(range(n))
        checked = self._check_actions(acts, stepping)
        rewards = np.zeros(n, dtype=np.float64)
        terminated = np.zeros(n, dtype=np.bool_)
        truncated = np.zeros(n, dtype=np.bool_)
        links = [self._links[i] for i in stepping]
        resets = [self._links[i] for i in resetting]
        # Resets go out first, then actions, then one wait for all replies: the plants work concurrently.
        for link in resets:
            link.begin_reset()
        session.begin_steps(links, checked)

        def ready() -> bool:
            return session.outstanding == 0 and all(link.reset_ready() for link in resets)

        def waiting_for() -> str:
            parts = [f"{link.where}: {link.reset_waiting_for()}" for link in resets if not link.reset_ready()]
            parts += [f"{link.where}: {link.step_waiting_for()}" for link in links if not link.step_ready()]
            return "; ".join(parts)

        try:
            if resets:
                session.spin_until(ready, session.timeout, waiting_for)
            else:
                session.wait_replies(session.timeout, waiting_for)
        except (PlantTimeout, PlantFault):
            for link in self._links:
                link.give_up()
            session.outstanding = 0
            self._started[:] = False
            raise
        per_env: dict[int, dict[str, Any]] = {}
        for i, link in zip(resetting, resets):
            start = link.finish_reset()
            self._obs[i] = start.obs
            per_env[i] = start.info
        finals: dict[int, Reply] = {}
        for i, link in zip(stepping, links):
            s = link.finish_step()
            self._obs[i], rewards[i], terminated[i], truncated[i] = s.obs, s.reward, s.terminated, s.truncated
            per_env[i] = s.info
            if mode is AutoresetMode.SAME_STEP and (s.terminated or s.truncated):
                finals[i] = s
        if finals:
            for i, start in zip(finals, session.reset([self._links[i] for i in finals])):
                self._obs[i] = start.obs
                per_env[i] = start.info
        infos = self._infos(per_env)
        for i, s in finals.items():
            infos = self._add_info(infos, {"final_obs": s.obs, "final_info": s.info}, i)
        self._autoreset = np.logical_or(terminated, truncated)
        return self._obs.copy(), rewards, terminated, truncated, infos

    def close_extras(self, **kwargs: Any) -> None:
        """Destroy the node and executor; shut the private context down (idempotent)."""
        if self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> TopicVectorEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"TopicVectorEnv(namespaces={self.namespaces!r}, autoreset_mode={self.autoreset_mode.name})"
