"""The task and the experiment: which plant, how many trials and runs, the root seed.

One layer above the learning core (:mod:`sutton_rl.core.config`) and the plants: a task
is validated against the plant catalogue (:data:`sutton_rl_env.registry.PLANTS`), and
missing tile bounds default to the plant's observation bounds. YAML files in
``config/`` are loaded with :func:`load_experiment`, which refuses unknown keys (and
names the new key for a renamed one) so a typo never silently falls back to a default.

A plant the project does not know is described by the task itself
(:class:`PlantInterface`, YAML key ``task.interface``)::

    task: {name: my_robot, interface: {obs_dim: 2, n_actions: 4}, max_steps: 1000}
    task: {name: CartPole-v1, interface: {gymnasium_id: CartPole-v1}}

Then the tile bounds come from ``agent.tiles.low``/``high`` (required for a described
plant; for a Gymnasium one they default to the observation space where it is finite, and
a ``null`` entry takes the space's bound). Such a task runs over topics only (the learner
node and a plant on the graph): the in-process runner has no plant for it.
"""

from __future__ import annotations

import math
import os
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from sutton_rl.core.config import (
    AgentConfig,
    Bounds,
    ConfigError,
    _check_keys,
    _deep_merge,
    _fail,
    _is_int,
    agent_from_dict,
    agent_to_dict,
)
from sutton_rl.yamlfile import load_yaml
from sutton_rl_env.registry import PLANTS

#: Keys that were renamed: old -> new. An old key is refused with a message naming the new one.
#: The largest step limit a trial may have (a plant's, a task's, a sweep's): a billion steps.
MAX_STEPS_LIMIT = 1_000_000_000
RENAMED_KEYS: dict[str, str] = {"episodes": "trials", "step_cap": "max_steps", "max_episode_steps": "max_steps"}


def check_renamed(where: str, data: Mapping[str, Any]) -> None:
    """Refuse an old key of ``data`` in one line naming its new name."""
    if not isinstance(data, Mapping):
        return
    for old, new in RENAMED_KEYS.items():
        if old in data:
            prefix = f"{where}." if where else ""
            raise ConfigError(f"{prefix}{old}: renamed; use {prefix}{new} (same meaning)")


#: Keys of ``task.interface``: a plant described by hand, or by a Gymnasium id.
INTERFACE_KEYS = {"obs_dim", "n_actions", "gymnasium_id", "gymnasium_kwargs"}
#: A task name: what logs, recordings and sweep cells show (Gymnasium ids fit: ``ns/Name-v0``).
_TASK_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.:/-]*$")
_INTERFACE_FORMS = "{obs_dim: N, n_actions: M} or {gymnasium_id: ID[, gymnasium_kwargs: {...}]}"
_INTERFACE_HELP = f"task.interface describing the plant: {_INTERFACE_FORMS}"


@dataclass(frozen=True)
class PlantInterface:
    """What a learner must know of a plant: observation size and bounds, number of actions.

    The one object the learner and the experiment take these from: for a registered task
    its spec (:data:`~sutton_rl_env.registry.PLANTS`, :meth:`registered_task`); for a plant
    the project does not know, the config's description (:func:`interface_from_dict`),
    by hand (``obs_dim``, ``n_actions``: bounds unknown) or from a Gymnasium
    environment's spaces (``gymnasium_id``). ``low``/``high`` are the plant's observation
    bounds, ``-inf``/``inf`` where unbounded or unknown; where finite they are the default
    tile bounds.
    """

    obs_dim: int
    n_actions: int
    low: tuple[float, ...] = ()
    high: tuple[float, ...] = ()
    gymnasium_id: str = ""
    gymnasium_kwargs: Mapping[str, Any] = field(default_factory=dict)
    registered: bool = False

    def __post_init__(self) -> None:
        for name in ("obs_dim", "n_actions"):
            value = getattr(self, name)
            if not _is_int(value) or value < 1:
                _fail(f"task.interface.{name}", value, "an integer >= 1")
        for name, fill in (("low", -math.inf), ("high", math.inf)):
            value = getattr(self, name) or (fill,) * self.obs_dim
            bounds = tuple(float(v) for v in value)
            if len(bounds) != self.obs_dim:
                _fail(f"task.interface.{name}", value, f"{self.obs_dim} numbers, one per observation dimension")
            object.__setattr__(self, name, bounds)
        if not all(lo < hi for lo, hi in zip(self.low, self.high)):
            _fail("task.interface.high", self.high, "each bound above the low one")
        object.__setattr__(self, "gymnasium_kwargs", dict(self.gymnasium_kwargs))

    @classmethod
    def registered_task(cls, name: str) -> PlantInterface:
        """The interface of the registered task ``name`` (its spec in ``PLANTS``)."""
        if name not in PLANTS:
            _fail("task.name", name, f"one of {sorted(PLANTS)}, or any name with {_INTERFACE_HELP}")
        spec = PLANTS[name]
        return cls(spec.obs_dim, spec.n_actions, tuple(spec.obs_low), tuple(spec.obs_high), registered=True)

    def bounds(self) -> Bounds:
        """``(low, high)`` as lists (infinite where the plant's bound is unknown)."""
        return list(self.low), list(self.high)

    def to_dict(self) -> dict[str, Any] | None:
        """The YAML form of ``task.interface`` (``None`` for a registered task, which needs none)."""
        if self.registered:
            return None
        if self.gymnasium_id:
            out: dict[str, Any] = {"gymnasium_id": self.gymnasium_id}
            if self.gymnasium_kwargs:
                out["gymnasium_kwargs"] = dict(self.gymnasium_kwargs)
            return out
        return {"obs_dim": self.obs_dim, "n_actions": self.n_actions}


def interface_from_dict(data: Mapping[str, Any]) -> PlantInterface:
    """A plant described by ``task.interface``: ``{obs_dim, n_actions}`` or ``{gymnasium_id[, gymnasium_kwargs]}``.

    A Gymnasium id is resolved here, once (its spaces give the size, the bounds and the
    actions): that needs the optional ``gymnasium`` (``pip install 'sutton_rl[gym]'``).
    """
    _check_keys("task.interface", data, INTERFACE_KEYS)
    if "gymnasium_id" in data:
        extra = sorted(set(data) & {"obs_dim", "n_actions"})
        if extra:
            _fail(f"task.interface.{extra[0]}", data[extra[0]],
                  "not given with gymnasium_id (the environment's spaces say it)")
        env_id, kwargs = data["gymnasium_id"], data.get("gymnasium_kwargs") or {}
        if not isinstance(env_id, str) or not env_id:
            _fail("task.interface.gymnasium_id", env_id, "a Gymnasium id, e.g. 'MountainCar-v0'")
        if not isinstance(kwargs, Mapping):
            _fail("task.interface.gymnasium_kwargs", kwargs, "a mapping of the environment's keyword arguments")
        try:
            from sutton_rl_env.gym import GymnasiumError, describe_env
        except ImportError as exc:
            raise ConfigError(f"task.interface.gymnasium_id = {env_id!r} needs gymnasium ({exc}); "
                              "install it with pip install 'sutton_rl[gym]'") from None
        try:
            env = describe_env(env_id, kwargs)
        except GymnasiumError as exc:
            raise ConfigError(f"task.interface: {exc}") from None
        return PlantInterface(env.obs_dim, env.n_actions, env.low, env.high, env_id, dict(kwargs))
    if "gymnasium_kwargs" in data:
        _fail("task.interface.gymnasium_kwargs", data["gymnasium_kwargs"], "only with gymnasium_id")
    missing = sorted({"obs_dim", "n_actions"} - set(data))
    if missing:
        _fail(f"task.interface.{missing[0]}", None, "required (or gymnasium_id instead of obs_dim and n_actions)")
    return PlantInterface(data["obs_dim"], data["n_actions"])


def task_bounds(task: str) -> Bounds:
    """The plant's observation bounds ``(low, high)``: the default tile bounds of a registered task."""
    return PlantInterface.registered_task(task).bounds()


def tile_bounds(tiles: Mapping[str, Any], interface: PlantInterface) -> Bounds:
    """The tile coder's ``(low, high)``: ``tiles.low``/``high`` as given, the plant's bounds where missing.

    A bound given as a list must have one entry per observation dimension; a ``null``
    entry (or a missing list) takes the plant's bound, which must then be finite: a plant
    unbounded there (CartPole's velocities) or of unknown bounds (a described plant) needs
    the bound in the config, and the error names the dimension.
    """
    out: list[list[float]] = []
    for key, default in (("low", interface.low), ("high", interface.high)):
        given = tiles.get(key)
        if given is None:
            given = [None] * interface.obs_dim
        elif isinstance(given, (str, bytes)) or not isinstance(given, Sequence) or len(given) != interface.obs_dim:
            _fail(f"tiles.{key}", given, f"{interface.obs_dim} numbers, one per observation dimension")
        values = []
        for d, (v, plant_v) in enumerate(zip(given, default)):
            if v is None:
                if not math.isfinite(plant_v):
                    why = ("the plant's observation space is unbounded there" if interface.gymnasium_id
                           else "the plant's bounds are not known (a described plant)")
                    _fail(f"agent.tiles.{key}[{d}]", None,
                          f"a finite bound for observation dimension {d}: {why}, so the config must give it")
                v = plant_v
            values.append(v)
        out.append(values)
    return out[0], out[1]


def agent_for_task(data: Mapping[str, Any], task: str | TaskConfig) -> AgentConfig:
    """:func:`~sutton_rl.core.config.agent_from_dict` with the plant's bounds as default (:func:`tile_bounds`).

    ``task`` a :class:`TaskConfig`, or a task's name: a registered one, or (a recording's
    task) a plant the project does not know, whose agent must then give its tile bounds.
    """
    if isinstance(task, TaskConfig):
        interface = task.interface
    elif task in PLANTS:
        interface = PlantInterface.registered_task(task)
    else:
        return agent_from_dict(data)  # no defaults: "agent.tiles: low and high bounds are required"
    tiles = data.get("tiles") if isinstance(data, Mapping) else None
    if not isinstance(tiles, Mapping):
        return agent_from_dict(data, interface.bounds())  # agent_from_dict says what is wrong
    low, high = tile_bounds(tiles, interface)
    return agent_from_dict({**data, "tiles": {**tiles, "low": low, "high": high}})


@dataclass(frozen=True)
class TaskConfig:
    """Which plant, its own configuration, and the experiment's per-trial step limit.

    ``max_steps`` truncates a trial (it is not terminal: the last update bootstraps);
    ``None`` means no limit.  ``plant`` holds keyword overrides for the plant's config
    (a registered task only).  ``interface`` describes a plant the project does not know
    (a :class:`PlantInterface` or its YAML mapping); after validation it is always the
    task's interface, the registered spec's for a registered task.
    """

    name: str
    max_steps: int | None = None
    plant: Mapping[str, Any] = field(default_factory=dict)
    interface: PlantInterface | Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _TASK_NAME.match(self.name):
            _fail("task.name", self.name, f"one of {sorted(PLANTS)}, or any name (letters, digits, _.:/-) "
                                          f"with {_INTERFACE_HELP}")
        if self.max_steps is not None and (not _is_int(self.max_steps) or not 1 <= self.max_steps <= MAX_STEPS_LIMIT):
            _fail("task.max_steps", self.max_steps, f"null (no limit) or an integer in [1, {MAX_STEPS_LIMIT}]")
        object.__setattr__(self, "plant", dict(self.plant))
        given = self.interface
        if isinstance(given, Mapping):
            given = interface_from_dict(given)
        elif given is not None and not isinstance(given, PlantInterface):
            _fail("task.interface", given, f"a mapping, {_INTERFACE_FORMS}")
        if self.name in PLANTS:
            registered = PlantInterface.registered_task(self.name)
            if given is not None and given != registered:
                _fail("task.interface", self.interface, f"none for the registered task {self.name!r} (it has its "
                                                        "own interface); give a described plant another name")
            given = registered
        elif given is None:
            _fail("task.name", self.name, f"one of {sorted(PLANTS)}, or any name with {_INTERFACE_HELP}")
        elif self.plant:
            _fail("task.plant", self.plant, "{} for a plant the project does not know (it has no plant config "
                                            "here: configure the plant itself)")
        object.__setattr__(self, "interface", given)
        if given.registered:
            self.plant_config()  # validate the overrides now, not mid-run

    @property
    def registered(self) -> bool:
        """True for a task of the plant catalogue (the in-process runner can run it)."""
        return self.interface.registered  # type: ignore[union-attr]

    def plant_config(self) -> Any:
        """Build the plant's own frozen config from the overrides (a registered task only)."""
        if self.name not in PLANTS:
            raise ConfigError(f"task {self.name!r} is a plant the project does not know: it has no plant config here")
        cls = PLANTS[self.name].config_cls
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(self.plant) - known)
        if unknown:
            _fail(f"task.plant.{unknown[0]}", self.plant[unknown[0]], f"keys are {sorted(known)}")
        return cls(**self.plant)


@dataclass(frozen=True)
class ExperimentConfig:
    """A task, an agent, how many trials per run, how many runs, and the root seed."""

    task: TaskConfig
    agent: AgentConfig
    trials: int = 100
    runs: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if not _is_int(self.trials) or self.trials < 1:
            _fail("trials", self.trials, "an integer >= 1")
        if not _is_int(self.runs) or self.runs < 1:
            _fail("runs", self.runs, "an integer >= 1")
        if not _is_int(self.seed) or self.seed < 0:
            _fail("seed", self.seed, "an integer >= 0")
        dim = len(self.agent.tiles.low)
        obs_dim = self.task.interface.obs_dim  # type: ignore[union-attr]
        if dim != obs_dim:
            _fail("agent.tiles.low", self.agent.tiles.low, f"{obs_dim} bounds for task {self.task.name}")

    def run_seeds(self) -> list[int]:
        """Seeds of the runs: run ``i`` of root seed ``s`` has a seed of its own.

        Derived through ``SeedSequence(seed, spawn_key=(i,))``, so run ``i`` gets the same
        streams whether it runs alone, in a batch, or on another machine.
        """
        return [
            int(np.random.SeedSequence(self.seed, spawn_key=(i,)).generate_state(1, np.uint32)[0])
            for i in range(self.runs)
        ]


# ----------------------------------------------------------------------------- YAML

_TOP_KEYS = {"task", "agent", "trials", "runs", "seed", "variants", "description"}


def experiment_from_dict(data: Mapping[str, Any], variant: str | None = None) -> ExperimentConfig:
    """Build an :class:`ExperimentConfig`, applying the named variant's overrides first."""
    check_renamed("", data)
    _check_keys("experiment", data, _TOP_KEYS)
    raw = {k: v for k, v in data.items() if k not in ("variants", "description")}
    if variant is not None:
        variants = data.get("variants") or {}
        if variant not in variants:
            raise ConfigError(f"variant = {variant!r} is invalid: one of {sorted(variants)}")
        over = variants[variant]
        check_renamed(f"variants.{variant}", over)
        _check_keys(f"variants.{variant}", over, _TOP_KEYS - {"variants"})
        raw = _deep_merge(raw, {k: v for k, v in over.items() if k != "description"})
    task_d = raw.get("task")
    if task_d is None:
        raise ConfigError("task: required")
    check_renamed("task", task_d)
    _check_keys("task", task_d, {f.name for f in fields(TaskConfig)})
    task = TaskConfig(**task_d)
    agent = agent_for_task(raw.get("agent") or {}, task)
    rest = {k: raw[k] for k in ("trials", "runs", "seed") if k in raw}
    return ExperimentConfig(task=task, agent=agent, **rest)


def load_experiment(path: str | Path, variant: str | None = None) -> ExperimentConfig:
    """Load an experiment YAML file (see ``config/``), optionally one of its variants."""
    data = load_yaml(path)
    try:
        return experiment_from_dict(data or {}, variant)
    except ConfigError as exc:  # say which file (a text that is no experiment, e.g. /etc/passwd, is named, not shown)
        raise ConfigError(f"{path}: {exc}") from None
    except TypeError as exc:  # a wrong keyword reaching a dataclass
        raise ConfigError(f"{path}: {exc}") from exc


def experiment_variants(path: str | Path) -> list[str]:
    """Names of the variants an experiment file defines."""
    data = load_yaml(path) or {}
    return sorted(data.get("variants") or {})


def with_agent(exp: ExperimentConfig, **changes: Any) -> ExperimentConfig:
    """Return ``exp`` with agent fields changed (e.g. ``alpha=0.3, lam=0.5``)."""
    return replace(exp, agent=replace(exp.agent, **changes))


def task_to_dict(cfg: TaskConfig) -> dict[str, Any]:
    """The YAML/JSON form of a task."""
    out: dict[str, Any] = {"name": cfg.name, "max_steps": cfg.max_steps, "plant": dict(cfg.plant)}
    if not cfg.registered:
        out["interface"] = cfg.interface.to_dict()  # type: ignore[union-attr]
    return out


def experiment_to_dict(exp: ExperimentConfig) -> dict[str, Any]:
    """The YAML/JSON form of an experiment (inverse of :func:`experiment_from_dict`)."""
    return {
        "task": task_to_dict(exp.task),
        "agent": agent_to_dict(exp.agent),
        "trials": exp.trials,
        "runs": exp.runs,
        "seed": exp.seed,
    }


def config_dirs() -> list[Path]:
    """Where shipped config files are: the checkout's ``config/``, then the installed shares.

    Installed means ``<prefix>/share/sutton_rl/config`` for the prefix this package is
    installed in (pip, colcon: ``<prefix>/lib/pythonX.Y/site-packages/sutton_rl``), for each
    ``AMENT_PREFIX_PATH`` entry (a sourced workspace) and for this Python's prefixes.
    """
    here = Path(__file__).resolve().parent
    dirs = [here.parent / "config"]
    prefixes = [here.parents[3]] if len(here.parents) > 3 else []
    prefixes += [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes += [Path(sys.prefix), Path(sys.base_prefix)]
    dirs += [p / "share" / "sutton_rl" / "config" for p in prefixes]
    return list(dict.fromkeys(dirs))


def resolve_config(name: str | Path) -> Path:
    """The path of a config file a user named.

    An absolute path as given; else a path relative to the working directory if it exists;
    else a bare name (or ``config/<name>``) under the shipped config directories. The error
    lists every place tried.
    """
    path = Path(name).expanduser()
    if path.is_absolute():
        if path.is_file():
            return path
        raise ConfigError(f"config file {str(name)!r} not found (absolute path)")
    tried = [Path.cwd() / path]
    if tried[0].is_file():
        return tried[0]
    rel = Path(*path.parts[1:]) if path.parts[:1] == ("config",) and len(path.parts) > 1 else path
    for d in config_dirs():
        cand = d / rel
        tried.append(cand)
        if cand.is_file():
            return cand
    raise ConfigError(f"config file {str(name)!r} not found; tried {', '.join(str(p) for p in tried)}")


def find_config(filename: str) -> Path:
    """The path of a shipped config file (``config/<filename>``), checkout or installed."""
    tried = [d / filename for d in config_dirs()]
    for path in tried:
        if path.is_file():
            return path
    raise ConfigError(f"config file {filename!r} not found; tried {', '.join(str(p) for p in tried)}")
