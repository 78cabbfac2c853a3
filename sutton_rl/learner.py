"""The learner's logic for one run over a message interface, without ROS.

:class:`Learner` is what the learner node (:mod:`sutton_rl.ros.learner`) drives: it pairs
``state`` and ``reward`` messages by their ``(trial, step)`` key (docs/TOPICS.md), checks
them, and calls the compiled step kernel (:class:`sutton_rl.core.kernel.AgentMemory`) in the
order of Figure 1: :meth:`Learner.decide` chooses a' (the node publishes it at once), then
:meth:`Learner.learn` updates while the plant steps.  Seeded with the run seed, a learner
driven by a plant with the same seed takes exactly the runner's steps
(:func:`sutton_rl.runner.run`): same kernel, same streams, same order of draws.

:class:`LearnerConfig` is the run's configuration, and :func:`learner_config` builds it from
flat parameter values (the learner node's ROS parameters).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import yaml
from numba import njit

from sutton_rl.contract import (
    CONTRACT_VERSION,
    NO_ACTION,
    NO_PLANT_TRIAL,
    STATE_HEADER,
    STATUS_RUNNING,
    STATUS_TERMINATED,
    STATUS_TRUNCATED,
    VERSION_KEY,
)
from sutton_rl.core.config import AgentConfig, ConfigError, agent_to_dict, tile_coder_from_dict, tile_coder_to_dict
from sutton_rl.core.kernel import AgentMemory, check_table_memory
from sutton_rl.core.records import ABORTED, DIVERGED, GOAL, TRUNCATED, TrajectoryBuffer
from sutton_rl.core.rng import stream_states
from sutton_rl.experiment import (
    ExperimentConfig,
    TaskConfig,
    interface_from_dict,
    load_experiment,
    task_bounds,
    tile_bounds,
)
from sutton_rl.files import atomic_write_with
from sutton_rl_env.registry import PLANTS

# The state's status codes (sutton_rl.contract), under the short name used here.
RUNNING = STATUS_RUNNING


_OK, _NOT_FINITE, _OUT_OF_BOUNDS = 0, 1, 2

#: What the learner does with a non-terminal state whose observation is outside its tile
#: bounds: ``clamp`` it into the edge tiles (counted per trial, warned about) or ``drop``
#: the message (then the trial waits for a state that never comes and is aborted).
OUT_OF_BOUNDS_MODES = ("clamp", "drop")

#: The default of ``reward_limit``: a reward larger in magnitude is refused.  About 12,000
#: times the largest per-step reward of any project plant (puddle world's -81 where its two
#: puddles overlap; mountain car and the acrobot give -1), so no plant that means its
#: rewards meets it; and low enough that a return of max_steps such rewards (1e6 x 1e4 =
#: 1e10) keeps a weight exact to ~1e-6 and ~300 orders of magnitude from overflow, where one
#: reward of 1e308 made the return inf and ruined the weights for good.
REWARD_LIMIT = 1e6


@njit(cache=True)
def _state_problem(data: np.ndarray, low: np.ndarray, high: np.ndarray) -> int:
    """0 if ``data`` is finite and its observation within ``[low, high]``; else what is wrong.

    Non-finite numbers are checked first: they are refused whatever the status.
    """
    for v in data:
        if not np.isfinite(v):
            return _NOT_FINITE
    for i in range(low.shape[0]):
        v = data[STATE_HEADER + i]
        if v < low[i] or v > high[i]:
            return _OUT_OF_BOUNDS
    return _OK


class MessageRejected(ValueError):
    """A state or reward message was dropped; the message says why."""


@dataclass(frozen=True)
class LearnerConfig:
    """One run of the learner: task, agent, trials, seed and the node's run options.

    ``trials = 0`` runs until stopped.  ``task.max_steps`` is the experiment's step limit
    (the learner truncates there).  ``plant_timeout`` is how long the learner waits for the
    next state before it aborts the trial.  ``reward_limit``: a reward with ``|r|`` above it is
    refused (dropped, with the reason), see :data:`REWARD_LIMIT`.
    """

    task: TaskConfig
    agent: AgentConfig
    trials: int = 100
    seed: int = 0
    run: int = 0
    evaluate: bool = False
    plant_timeout: float = 5.0
    snapshot_every: int = 0
    weights_in: str = ""
    weights_out: str = ""
    out_of_bounds: str = "clamp"
    reward_limit: float = REWARD_LIMIT

    def __post_init__(self) -> None:
        obs_dim = self.task.interface.obs_dim  # the plant's interface: registered spec or the config's description
        if len(self.agent.tiles.low) != obs_dim:
            raise ConfigError(
                f"tiles.low = {[float(v) for v in self.agent.tiles.low]} is invalid: "
                f"{obs_dim} bounds for task {self.task.name}"
            )
        for name, low in (("trials", 0), ("seed", 0), ("run", 0), ("snapshot_every", 0)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ConfigError(f"{name} = {value!r} is invalid: an integer >= {low}")
        if not isinstance(self.plant_timeout, (int, float)) or not 0 < self.plant_timeout <= 3600:
            raise ConfigError(f"plant_timeout = {self.plant_timeout!r} is invalid: seconds in (0, 3600]")
        if self.out_of_bounds not in OUT_OF_BOUNDS_MODES:
            raise ConfigError(
                f"out_of_bounds = {self.out_of_bounds!r} is invalid: one of {', '.join(OUT_OF_BOUNDS_MODES)}"
            )
        limit = self.reward_limit
        if not isinstance(limit, (int, float)) or isinstance(limit, bool) or not 0 < limit < math.inf:
            raise ConfigError(f"reward_limit = {limit!r} is invalid: a finite number > 0 (default {REWARD_LIMIT:g})")
        # Before anything is allocated: a tiling too big for this machine is refused in one line.
        check_table_memory(self.agent.tiles.table_size, self.task.interface.n_actions)

    def to_dict(self) -> dict[str, Any]:
        """Every parameter of the run as plain data (the agent under its YAML keys), for logs and recordings."""
        return {
            "task": self.task.name,
            "interface": self.task.interface.to_dict(),  # None for a registered task
            "max_steps": self.task.max_steps,
            "agent": agent_to_dict(self.agent),
            "trials": self.trials,
            "seed": self.seed,
            "run": self.run,
            "evaluate": self.evaluate,
            "plant_timeout": self.plant_timeout,
            "snapshot_every": self.snapshot_every,
            "weights_in": self.weights_in,
            "weights_out": self.weights_out,
            "out_of_bounds": self.out_of_bounds,
            "reward_limit": self.reward_limit,
            VERSION_KEY: CONTRACT_VERSION,  # run_config carries it: a recorder refuses another version
        }


#: The flat parameters of a learner, their defaults and what they mean.  The node declares
#: exactly these (with descriptors); :func:`learner_config` turns values into a config.
PARAMETER_DOCS: dict[str, str] = {
    "task": "plant the learner controls: " + ", ".join(PLANTS) + ", or any name with interface",
    "interface": "a plant the project does not know, as YAML/JSON: {obs_dim: N, n_actions: M} (then low and high "
                 "are required) or {gymnasium_id: ID[, gymnasium_kwargs: {...}]}; '' for a registered task",
    "alpha": "step size per state (each of the c active tiles moves by alpha/c), > 0",
    "lambda": "trace decay rate lambda in [0, 1]",
    "epsilon": "exploration probability of epsilon-greedy, in [0, 1]",
    "q0": "initial Q value of every state-action (weights start at q0/c)",
    "trace": "eligibility trace: accumulate, replace or true_online",
    "value": "Q as the sum of the active tiles' weights (sum: each moves by alpha/c) or their mean (mean: alpha/c^2)",
    "delta_q": "Q(s, a) in the TD error: fresh (current weights) or stale (from before the previous step's update)",
    "gamma": "discount rate in (0, 1] (1: undiscounted; a continuing task such as cart_pole needs < 1)",
    "low": "tile coder lower bound per state dimension (empty: the task's bounds)",
    "high": "tile coder upper bound per state dimension (empty: the task's bounds)",
    "tilings": "tiling layout as YAML/JSON: a list of {dims, intervals, count[, displacement]}",
    "hash_size": "hash the tiles into a table of this size (0: no hashing)",
    "seed": "run seed: the agent's random stream (the plant takes the same seed)",
    "run": "run index reported in trial summaries",
    "trials": "trials per run (0: until stop_run)",
    "max_steps": "per-trial step limit; a capped trial is truncated, not terminal (0: none)",
    "plant_timeout": "seconds without a state before the trial is aborted",
    "evaluate": "greedy policy with learning frozen (alpha = 0), e.g. with weights_in",
    "snapshot_every": "publish a weight snapshot every this many trials (0: only at run end)",
    "weights_in": "load weights from this .npz at run start ('' for none)",
    "weights_out": "save weights to this .npz at run end ('' for none)",
    "out_of_bounds": "a non-terminal state outside the tile bounds: clamp (into the edge tiles, counted per trial) "
                     "or drop (the trial then aborts)",
    "reward_limit": "a reward r with |r| above this is refused (dropped with the reason), "
                    f"> 0 (default {REWARD_LIMIT:g})",
}


def parameter_defaults(exp: ExperimentConfig) -> dict[str, Any]:
    """Flat parameter values of an experiment (the defaults the node declares)."""
    a = exp.agent
    tiles = tile_coder_to_dict(a.tiles)
    return {
        "task": exp.task.name,
        "interface": "" if exp.task.registered else json.dumps(exp.task.interface.to_dict()),
        "alpha": float(a.alpha),
        "lambda": float(a.lam),
        "epsilon": float(a.epsilon),
        "q0": float(a.q0),
        "trace": a.trace,
        "value": a.value,
        "delta_q": a.delta_q,
        "gamma": float(a.gamma),
        "low": [float(v) for v in a.tiles.low],
        "high": [float(v) for v in a.tiles.high],
        "tilings": json.dumps(tiles["tilings"]),
        "hash_size": int(a.tiles.hash_size or 0),
        "seed": int(exp.seed),
        "run": 0,
        "trials": int(exp.trials),
        "max_steps": int(exp.task.max_steps or 0),
        "plant_timeout": 5.0,
        "evaluate": False,
        "snapshot_every": 0,
        "weights_in": "",
        "weights_out": "",
        "out_of_bounds": "clamp",
        "reward_limit": REWARD_LIMIT,
    }


def default_experiment(config_file: str = "", variant: str = "") -> ExperimentConfig:
    """The experiment a learner starts from: ``config_file`` (+ variant), else mountain car's.

    Without a file the defaults are the paper's mountain car settings (config/mountain_car.yaml).
    """
    if config_file:
        return load_experiment(config_file, variant or None)
    agent = AgentConfig(
        tiles=tile_coder_from_dict(
            {"tilings": [{"dims": [0, 1], "intervals": [9, 9], "count": 10}]}, task_bounds("mountain_car")
        ),
        alpha=0.5,
        lam=0.9,
        epsilon=0.0,
        q0=0.0,
        trace="replace",
    )
    return ExperimentConfig(task=TaskConfig("mountain_car", 5000), agent=agent, trials=100, seed=1996)


def _task_of(values: Mapping[str, Any]) -> TaskConfig:
    """The task of flat parameter values: ``task``, ``interface`` (YAML/JSON, '' for none) and ``max_steps``."""
    raw = values["interface"]
    interface = None
    if isinstance(raw, str) and raw.strip():
        try:
            interface = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"interface = {raw!r} is not YAML/JSON: {str(exc).splitlines()[0]}") from None
        if not isinstance(interface, Mapping):
            raise ConfigError(f"interface = {raw!r} is invalid: a mapping, e.g. {{obs_dim: 2, n_actions: 3}}")
        interface = interface_from_dict(interface)
    elif not isinstance(raw, str):
        raise ConfigError(f"interface = {raw!r} is invalid: a YAML/JSON string ('' for a registered task)")
    if interface is None and values["task"] not in PLANTS:
        raise ConfigError(f"task = {values['task']!r} is invalid: one of {sorted(PLANTS)}, or any name with the "
                          "interface parameter describing the plant ({obs_dim: N, n_actions: M} or {gymnasium_id: ID})")
    return TaskConfig(values["task"], int(values["max_steps"]) or None, interface=interface)


def learner_config(values: Mapping[str, Any]) -> LearnerConfig:
    """Build a :class:`LearnerConfig` from flat parameter values; ``ConfigError`` names the bad one."""
    missing = sorted(set(PARAMETER_DOCS) - set(values))
    if missing:
        raise ConfigError(f"parameter {missing[0]} is missing")
    task = _task_of(values)
    try:
        tilings = yaml.safe_load(values["tilings"]) if isinstance(values["tilings"], str) else values["tilings"]
    except yaml.YAMLError as exc:
        raise ConfigError(f"tilings = {values['tilings']!r} is not YAML/JSON: {exc}") from None
    if not isinstance(tilings, list) or not tilings:
        raise ConfigError(f"tilings = {values['tilings']!r} is invalid: a non-empty list of tiling groups")
    tiles: dict[str, Any] = {"tilings": tilings}
    if len(values["low"]):
        tiles["low"] = list(values["low"])
    if len(values["high"]):
        tiles["high"] = list(values["high"])
    if int(values["hash_size"]) > 0:
        tiles["hash_size"] = int(values["hash_size"])
    try:
        low, high = tile_bounds(tiles, task.interface)
        tile_cfg = tile_coder_from_dict({**tiles, "low": low, "high": high})
        agent = AgentConfig(
            tiles=tile_cfg,
            alpha=float(values["alpha"]),
            lam=float(values["lambda"]),
            epsilon=float(values["epsilon"]),
            q0=float(values["q0"]),
            trace=str(values["trace"]),
            value=str(values["value"]),
            delta_q=str(values["delta_q"]),
            gamma=float(values["gamma"]),
        )
    except TypeError as exc:  # a wrong key in a tiling group
        raise ConfigError(f"tilings: {exc}") from None
    return LearnerConfig(
        task=task,
        agent=agent,
        trials=int(values["trials"]),
        seed=int(values["seed"]),
        run=int(values["run"]),
        evaluate=bool(values["evaluate"]),
        plant_timeout=float(values["plant_timeout"]),
        snapshot_every=int(values["snapshot_every"]),
        weights_in=str(values["weights_in"]),
        weights_out=str(values["weights_out"]),
        out_of_bounds=str(values["out_of_bounds"]),
        reward_limit=float(values["reward_limit"]),
    )


@dataclass(frozen=True)
class TrialRecord:
    """A finished trial: what ``trial_summary`` and ``trial_trajectory`` carry.

    ``clamped`` counts the trial's non-terminal states whose observation was outside the
    tile bounds and was clamped into the edge tiles (``rows`` holds them as sent).
    ``plant_trial`` is the plant's trial index (``-1``: the trial never began);
    ``overridden`` the rows whose action (``rows``: the applied one, which is what was
    learned) was not the action the learner chose: a real-time plant applied its
    ``safe_action`` or an older action there.
    """

    run: int
    trial: int
    steps: int
    ret: float
    end: int
    rows: np.ndarray = field(repr=False)
    clamped: int = 0
    plant_trial: int = NO_PLANT_TRIAL
    overridden: tuple[int, ...] = ()


@dataclass(frozen=True)
class Decision:
    """What :meth:`Learner.decide` chose: the action to publish (``None``: none) and the end."""

    action: int | None
    end: int | None


def save_weights(path: str, weights: np.ndarray, cfg: LearnerConfig) -> None:
    """Save weights and the agent config that produced them to ``path`` (.npz), atomically.

    A failed save (a full disk, a kill) leaves the previous file as it was and raises
    :class:`sutton_rl.files.WriteFailed` (one line: the path, the free bytes, "weights").
    """
    config = json.dumps(cfg.to_dict())
    atomic_write_with(path, "weights", lambda fh: np.savez(fh, weights=weights, config=config))


def load_weights(path: str, shape: tuple[int, int]) -> np.ndarray:
    """Load weights from ``path`` (.npz of :func:`save_weights`) for a table of ``shape``.

    Anything but an .npz with a finite float ``weights`` array of ``shape`` is refused with
    :class:`ConfigError`, one line naming the file and what is wrong (never its contents):
    a missing, unreadable, empty, corrupt or non-npz file, a missing array, another shape
    or dtype, inf or NaN.  Pickled objects are never loaded.
    """
    where = f"weights_in = {path!r}"
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):  # a bare .npy: not what save_weights writes
            raise ConfigError(f"{where} is a .npy array, not an .npz with a 'weights' array")
        with data:
            if "weights" not in data.files:
                raise ConfigError(f"{where} has no 'weights' array (it has {sorted(data.files)[:5]})")
            raw = data["weights"]
    except ConfigError:
        raise
    except FileNotFoundError:
        raise ConfigError(f"{where} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"{where} is a directory, not an .npz file") from None
    except PermissionError:
        raise ConfigError(f"{where} cannot be read (permission denied)") from None
    except EOFError:
        raise ConfigError(f"{where} is empty, not an .npz file") from None
    except Exception as exc:  # noqa: BLE001 - zipfile, numpy and OS errors of a corrupt file have no common type
        raise ConfigError(f"{where} is not a readable .npz file ({type(exc).__name__})") from None
    if not isinstance(raw, np.ndarray):  # a zip whose 'weights' member is not in .npy format: numpy hands bytes
        raise ConfigError(f"{where} is not a readable .npz file (its 'weights' member is not a numpy array)")
    if raw.dtype.kind not in "fiu":
        raise ConfigError(f"{where} holds weights of dtype {raw.dtype}; they must be numbers (float64)")
    w = np.array(raw, dtype=np.float64)
    if w.shape != tuple(shape):
        raise ConfigError(f"{where} holds weights of shape {w.shape}; this learner needs {tuple(shape)}")
    bad = int(w.size - np.isfinite(w).sum())
    if bad:
        raise ConfigError(f"{where} holds {bad} weights that are inf or NaN; allowed: finite numbers only")
    return w


class Learner:
    """One run's learner over ``state``/``reward`` messages; see the module docstring.

    Per trial: :meth:`begin` with the plant's trial index (from its ``reset`` answer), then
    :meth:`offer_state`/:meth:`offer_reward` as messages arrive; when either returns True
    the step is complete: call :meth:`decide`, publish the action it returns, then
    :meth:`learn`, which returns a :class:`TrialRecord` when the trial is over.
    """

    def __init__(self, cfg: LearnerConfig) -> None:
        self.cfg = cfg
        interface = cfg.task.interface  # registered task: its spec; unknown plant: the config's description
        self.obs_dim = interface.obs_dim
        self.n_actions = interface.n_actions
        # The bounds a state is checked against are the tile coder's, the ones features are
        # computed in (not the plant's nominal ones): outside them a tiling's edge tile is used.
        self._low = np.asarray(cfg.agent.tiles.low, dtype=np.float64)
        self._high = np.asarray(cfg.agent.tiles.high, dtype=np.float64)
        self._clamp = cfg.out_of_bounds == "clamp"
        self.memory = AgentMemory(cfg.agent, self.n_actions, stream_states(cfg.seed))
        if cfg.weights_in:
            self.memory.set_weights(load_weights(cfg.weights_in, (self.memory.coder.size, self.n_actions)))
        if cfg.evaluate:
            self.memory.freeze()
        self.greedy = bool(cfg.evaluate)
        self.max_steps = int(cfg.task.max_steps or 0)
        self.trials_done = 0
        self.plant_trial: int | None = None  # the plant's trial index of the current trial
        self._expect = 0  # the step of the next state
        self._state: np.ndarray | None = None  # the state of step _expect, once received (features: clamped)
        self._sent: np.ndarray | None = None  # ... as the plant sent it (the trajectory records this)
        self.clamped = 0  # states clamped into the tile bounds in the current trial
        #: Why the last state offered was clamped (set only then; the node logs it, rate-limited, and clears it).
        self.clamp_note: str | None = None
        self._status = RUNNING
        self._applied = -1
        self._reward: float | None = None
        self._action = -1  # the action sent at the last state
        self._next_action = -1  # the action decide() chose at the current state
        self._end: int | None = None
        self._overridden: list[int] = []  # rows of the current trial whose applied action was not ours
        self._traj = TrajectoryBuffer(self.obs_dim, (self.max_steps or 1023) + 1)

    # -- state of the run -------------------------------------------------------------
    @property
    def done(self) -> bool:
        """All ``trials`` trials finished (never, with ``trials = 0``), or the run diverged."""
        return 0 < self.cfg.trials <= self.trials_done or self.diverged

    @property
    def diverged(self) -> bool:
        """A TD error or weight became inf/NaN: the run ended with a ``diverged`` trial."""
        return self.memory.diverged

    @property
    def in_trial(self) -> bool:
        """A trial has begun (its start state arrived) and has not ended."""
        return self.plant_trial is not None and self._expect > 0

    @property
    def step(self) -> int:
        """The step of the state awaited next."""
        return self._expect

    def weights(self) -> np.ndarray:
        """The current weights, ``float64[table_size, n_actions]``."""
        return self.memory.weights()

    # -- messages ---------------------------------------------------------------------
    def begin(self, plant_trial: int) -> None:
        """Expect the start state of the plant's trial ``plant_trial``."""
        self.plant_trial = int(plant_trial)
        self._expect = 0
        self._state = None
        self._sent = None
        self._reward = None
        self._end = None
        self.clamped = 0
        self._overridden = []

    def start_problem(self, data: np.ndarray) -> str | None:
        """Why ``data`` is not a start state this learner can begin from (``None``: it is one).

        The whole message is checked before it is acted on: its length, finite numbers,
        step 0, status running and applied action -1 (docs/TOPICS.md), so that a malformed
        message (``[999, 0]``) can never begin a trial.
        """
        if len(data) != STATE_HEADER + self.obs_dim:
            return (f"state has {len(data)} numbers; {self.cfg.task.name} needs {STATE_HEADER + self.obs_dim} "
                    "([trial, step, status, applied_action, x...])")
        if _state_problem(data, self._low, self._high) == _NOT_FINITE:
            return f"state {np.asarray(data).tolist()} holds NaN or infinity"
        if data[0] < 0 or data[0] != int(data[0]):
            return f"start state trial = {float(data[0])}; a trial index is an integer >= 0"
        if data[1] != 0 or data[2] != RUNNING or data[3] != NO_ACTION:
            return (f"start state header {np.asarray(data[:STATE_HEADER]).tolist()}; a start state is "
                    f"[k, 0, {RUNNING}, {NO_ACTION}, x...]")
        return None

    def offer_state(self, data: np.ndarray) -> bool:
        """Take a ``state`` message's data; True when the step is ready for :meth:`decide`.

        Strict about the contract, forgiving about physics: a state with the wrong length,
        a non-finite number, an unknown status or an invalid applied action, or one of
        another trial or step, raises :class:`MessageRejected` (with the reason).  A
        terminal state (status 1) is taken whatever its observation (its value is 0: no
        features are computed there).  A non-terminal observation outside the tile bounds
        is clamped into the edge tiles and counted (:attr:`clamped`, :attr:`clamp_note`),
        or with ``out_of_bounds = drop`` refused.  The trajectory records the state as sent.
        """
        if len(data) != STATE_HEADER + self.obs_dim:
            raise MessageRejected(
                f"state has {len(data)} numbers; {self.cfg.task.name} needs {STATE_HEADER + self.obs_dim} "
                "([trial, step, status, applied_action, x...])"
            )
        if data[0] != self.plant_trial or data[1] != self._expect:
            # Another trial's or step's key (NaN or a fraction included): the usual drop of a
            # stale or flooding message, decided before the compiled check, in a microsecond.
            raise self._other_key("state", data)
        problem = _state_problem(data, self._low, self._high)  # one compiled call: the hot path
        if problem == _NOT_FINITE:
            raise MessageRejected(f"state {np.asarray(data).tolist()} holds NaN or infinity")
        trial, step = int(data[0]), int(data[1])
        status = int(data[2])
        if status not in (RUNNING, STATUS_TERMINATED, STATUS_TRUNCATED):
            raise MessageRejected(f"state status = {float(data[2])}; allowed 0 running, 1 terminated, 2 truncated")
        applied = int(data[3])
        if step > 0 and not 0 <= applied < self.n_actions:
            raise MessageRejected(f"state applied_action = {applied} is not in range({self.n_actions})")
        x = data[STATE_HEADER:].copy()
        sent = x
        if problem == _OUT_OF_BOUNDS and status != STATUS_TERMINATED:
            if not self._clamp:
                raise MessageRejected(
                    f"state x = {x.tolist()} is outside the tile bounds [{self._low.tolist()}, {self._high.tolist()}] "
                    "(out_of_bounds = drop)"
                )
            # Clipping here gives the tiles the coder's own clamp gives near the bounds, and
            # stays right far from them, where the coder's float-to-int conversion overflows.
            x = np.clip(x, self._low, self._high)
            self.clamped += 1
            self.clamp_note = (
                f"state x = {sent.tolist()} (trial {trial}, step {step}) is outside the tile bounds "
                f"[{self._low.tolist()}, {self._high.tolist()}]: clamped into the edge tiles "
                f"({self.clamped} this trial; out_of_bounds = drop would refuse it)"
            )
        self._state, self._sent, self._status, self._applied = x, sent, status, applied
        return step == 0 or self._reward is not None

    def offer_reward(self, data: np.ndarray) -> bool:
        """Take a ``reward`` message's data; True when the step is ready for :meth:`decide`."""
        if len(data) != 3:
            raise MessageRejected(f"reward has {len(data)} numbers; it needs 3 ([trial, step, r])")
        if not math.isfinite(data[2]):
            raise MessageRejected(f"reward r = {float(data[2])} is not finite")
        if abs(data[2]) > self.cfg.reward_limit:
            raise MessageRejected(f"reward r = {float(data[2])!r} is beyond reward_limit = {self.cfg.reward_limit:g}; "
                                  f"allowed: |r| <= {self.cfg.reward_limit:g}")
        if data[0] != self.plant_trial or data[1] != self._expect:
            raise self._other_key("reward", data)
        if self._expect == 0:
            raise MessageRejected("reward for step 0: a start state has no reward")
        self._reward = float(data[2])
        return self._state is not None

    def _other_key(self, what: str, data: np.ndarray) -> MessageRejected:
        """The refusal of a message whose key is not ``(plant_trial, step)`` (NaN or a fraction included)."""
        if data[0] != self.plant_trial:
            return MessageRejected(f"{what} of trial {float(data[0]):g}; the current trial is {self.plant_trial}")
        return MessageRejected(f"{what} of step {float(data[1]):g}; the learner awaits step {self._expect}")

    # -- one step ---------------------------------------------------------------------
    def decide(self) -> Decision:
        """Choose a' at the paired state (Figure 1 step 5); publish the action it returns."""
        x = self._state
        assert x is not None, "decide() before the step's state arrived"
        mem = self.memory
        if self._expect == 0:
            self._traj.start(self._sent)
            self._action = mem.begin_trial(x, self.greedy)
            return Decision(self._action, None)
        terminal = self._status == STATUS_TERMINATED
        truncated = not terminal and (
            self._status == STATUS_TRUNCATED or (self.max_steps > 0 and self._expect >= self.max_steps)
        )
        a2 = mem.decide(x, terminal, self.greedy)
        self._next_action = a2
        self._end = GOAL if terminal else TRUNCATED if truncated else None
        if self._end is None:
            return Decision(a2, None)
        return Decision(None, self._end)

    def learn(self) -> TrialRecord | None:
        """Learn from the step just decided (Figure 1 steps 3 and 6); a record if the trial ended."""
        if self._expect == 0:
            self._expect = 1
            self._state = self._sent = None
            return None
        mem = self.memory
        if self._applied != self._action:
            mem.set_taken_action(self._applied)  # real-time plant applied another action: learn that one
            self._overridden.append(self._expect - 1)  # the row of the state the action was taken at
        assert self._reward is not None and self._state is not None
        self._traj.step(self._applied, self._sent, self._reward)
        mem.learn(self._reward, self._end is not None)
        self._action = self._next_action
        self._expect += 1
        self._state = self._sent = None
        self._reward = None
        if mem.diverged:  # the kernel refused the update: the run ends with this trial (its last row's action: -1)
            return self._finish(DIVERGED)
        if self._end is None:
            return None
        return self._finish(self._end)

    def abort(self) -> TrialRecord | None:
        """End the current trial as aborted (no update for the missing transition).

        Returns its record, or ``None`` when no trial had begun (then nothing is counted).
        """
        if not self.in_trial:
            self.plant_trial = None
            return None
        self.memory.abort_trial()
        return self._finish(ABORTED)

    def abort_unstarted(self) -> TrialRecord:
        """End the trial the learner asked the plant for, before it began, as aborted (0 steps).

        For a reset that failed the run: given up on and made again (the plant may have drawn
        two start states), or answered with another trial than expected.  Nothing was learned
        in it; it counts as one of the run's trials, so the run shows the fault.
        """
        self.memory.abort_trial()
        rec = TrialRecord(run=self.cfg.run, trial=self.trials_done, steps=0, ret=0.0, end=ABORTED,
                          rows=np.zeros((0, self.obs_dim + 2)), clamped=0)
        self.trials_done += 1
        self.plant_trial = None
        self._expect = 0
        self.clamped = 0
        self._overridden = []
        return rec

    def _finish(self, end: int) -> TrialRecord:
        rec = TrialRecord(
            run=self.cfg.run,
            trial=self.trials_done,
            steps=self._traj.steps,
            ret=float(self.memory.trial_return),
            end=end,
            rows=self._traj.array(),
            clamped=self.clamped,
            plant_trial=NO_PLANT_TRIAL if self.plant_trial is None else self.plant_trial,
            overridden=tuple(self._overridden),
        )
        self.trials_done += 1
        self.plant_trial = None
        self._expect = 0
        self.clamped = 0
        self._overridden = []
        return rec
