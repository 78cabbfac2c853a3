"""A plant node's trial logic without ROS: its config, the trial count, which action to apply.

:class:`TrialCore` is what every plant served on the topic contract shares (our plant node
:mod:`sutton_rl.ros.plant`, the Gymnasium plant :mod:`sutton_rl.ros.gym_plant`): the buffers
the outgoing ``state`` and ``reward`` messages carry, the trial count that ``reset``
answers, the lock-step and real-time rules of docs/TOPICS.md for an incoming action (kept,
dropped with a reason of :data:`DROP_REASONS`, or a duplicate to answer again).
:class:`PlantCore` adds our plants' compiled dynamics and seeded streams, so that a plant node
with seed ``S`` steps exactly as the batched runner's run with seed ``S``.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sutton_rl.contract import (
    REPUBLISH_MIN_INTERVAL_S,
    STATE_APPLIED,
    STATE_HEADER,
    STATUS_RUNNING,
    STATUS_TERMINATED,
    STATUS_TRUNCATED,
)
from sutton_rl.core.rng import stream_states
from sutton_rl.experiment import MAX_STEPS_LIMIT, TaskConfig
from sutton_rl_env.base import check_int, check_real
from sutton_rl_env.kernels import plant_reset, plant_step
from sutton_rl_env.registry import PLANTS

# The contract's state layout and status codes, under the short names used here.
RUNNING, TERMINATED, TRUNCATED = STATUS_RUNNING, STATUS_TERMINATED, STATUS_TRUNCATED

MODES = ("lockstep", "realtime")

#: The action that applies no force, per task: the default real-time safe action.
#: Puddle world and cart-pole have none (every action moves the point, pushes the cart), so
#: there it must be chosen; the random walk's one action is its own.
ZERO_ACTIONS: Mapping[str, int] = {"mountain_car": 1, "acrobot": 1, "random_walk": 0}

RATE_HZ_RANGE = (0.01, 1000.0)
ACTION_TIMEOUT_RANGE = (0.001, 3600.0)
#: A lock-step plant's simulated seconds per step (``clock_dt``, 0: no clock published).
CLOCK_DT_RANGE = (0.0, 3600.0)
SEED_LIMIT = 2**63 - 1  # a ROS integer parameter is an int64

#: Parameters that may change while the node runs (they take effect at the next step).
RUNTIME_PARAMETERS = ("seed", "safe_action", "action_timeout", "max_steps")

#: Why an action was dropped (the keys count drops in :attr:`sutton_rl.ros.plant.PlantNode.dropped`).
DROP_REASONS: Mapping[str, str] = {
    "malformed": "malformed: data must be [trial, step, a]",
    "no_trial": "no trial is running yet (the learner must call reset first)",
    "ended": "the trial has ended (status 1 or 2): actions are ignored until the next reset",
    "other_trial": "it is for another trial",
    "other_step": "it is not for the plant's current step (lock-step)",
    "ahead": "it is for a step the plant has not reached yet",
    "bad_index": "the action index is out of range",
    "duplicate": "a duplicate of the action already applied for this step (lock-step: the step's reward and state "
                 "are published again, at most once per REPUBLISH_MIN_INTERVAL_S; real-time: it is not a new command)",
}
#: At most one warning per drop reason in this many seconds (a flood of bad actions must
#: not turn into a flood of log lines on the step path).
DROP_LOG_PERIOD_S = 2.0


def check_choice(owner: str, name: str, value: object, allowed: tuple[str, ...] | list[str]) -> str:
    """``value`` if it is one of ``allowed``; else ``ValueError`` naming the field, the value and the choices."""
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(
            f"{owner}.{name} = {value!r} is not allowed; allowed: one of {', '.join(repr(a) for a in allowed)}"
        )
    return value


def check_run_fields(config: Any, n_actions: int, zero_action: int, plant: str) -> dict[str, Any]:
    """The checked run and timing fields of a plant node's config (any plant the node serves).

    ``seed``, ``mode``, ``rate_hz``, ``action_timeout``, ``safe_action``, ``max_steps`` and
    ``clock_dt`` of ``config`` (lock-step only); ``safe_action = -1`` becomes ``zero_action`` (-1: the plant has none,
    refused in real-time mode, where the action applied when the learner is silent must be
    chosen). ``ValueError`` names the field, the value and what is allowed.
    """
    owner = type(config).__name__
    check_choice(owner, "mode", config.mode, MODES)
    checked: dict[str, Any] = {
        "seed": check_int(owner, "seed", config.seed, low=0, high=SEED_LIMIT),
        "rate_hz": check_real(owner, "rate_hz", config.rate_hz, low=RATE_HZ_RANGE[0], high=RATE_HZ_RANGE[1]),
        "action_timeout": check_real(
            owner, "action_timeout", config.action_timeout, low=ACTION_TIMEOUT_RANGE[0], high=ACTION_TIMEOUT_RANGE[1]
        ),
        "safe_action": check_int(owner, "safe_action", config.safe_action, low=-1, high=n_actions - 1),
        "max_steps": check_int(owner, "max_steps", config.max_steps, low=0, high=MAX_STEPS_LIMIT),
        "clock_dt": check_real(owner, "clock_dt", config.clock_dt, low=CLOCK_DT_RANGE[0], high=CLOCK_DT_RANGE[1]),
    }
    if checked["clock_dt"] > 0 and config.mode == "realtime":
        raise ValueError(f"{owner}.clock_dt = {config.clock_dt!r} is not allowed in real-time mode; allowed: 0 "
                         "(a real-time plant follows the ROS clock: use_sim_time:=true takes a simulator's /clock)")
    if checked["safe_action"] == -1:
        checked["safe_action"] = zero_action
        if zero_action == -1 and config.mode == "realtime":
            raise ValueError(
                f"{owner}.safe_action = -1 is not allowed for {plant} in real-time mode; "
                f"allowed: an integer in [0, {n_actions - 1}] ({plant} has no zero action, "
                "so the action applied when the learner is silent must be chosen)"
            )
    return checked


@dataclass(frozen=True)
class PlantNodeConfig:
    """Everything the plant node is configured with (its ROS parameters), validated.

    ``safe_action = -1`` is resolved to the task's zero action (:data:`ZERO_ACTIONS`);
    a task without one (puddle world) keeps -1, which is refused in real-time mode,
    where a safe action is needed. ``plant`` holds dynamics overrides, keyword arguments
    of the task's plant config class (``PLANTS[task].config_cls``).
    """

    task: str = "mountain_car"
    seed: int = 0
    mode: str = "lockstep"
    rate_hz: float = 5.0
    action_timeout: float = 0.5
    safe_action: int = -1
    max_steps: int = 0
    clock_dt: float = 0.0
    plant: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Validate every field; ``ValueError`` names the field, the value and what is allowed."""
        owner = type(self).__name__
        check_choice(owner, "task", self.task, sorted(PLANTS))
        if not isinstance(self.plant, Mapping):
            raise ValueError(f"{owner}.plant = {self.plant!r} is not allowed; allowed: a mapping of "
                             f"{PLANTS[self.task].config_cls.__name__} fields to values")
        checked = check_run_fields(self, PLANTS[self.task].n_actions, ZERO_ACTIONS.get(self.task, -1),
                                   f"task {self.task!r}")
        checked["plant"] = dict(self.plant)
        # object.__setattr__ because the dataclass is frozen.
        for name, value in checked.items():
            object.__setattr__(self, name, value)
        self.task_config()  # validates the dynamics overrides now, not at the first reset

    def task_config(self) -> TaskConfig:
        """The task as :class:`sutton_rl.experiment.TaskConfig` (validates the overrides)."""
        return TaskConfig(name=self.task, max_steps=self.max_steps or None, plant=self.plant)


def _zeroed(buf: array | None, n: int) -> array:
    if buf is None:
        return array("d", bytes(8 * n))
    if not isinstance(buf, array) or buf.typecode != "d":
        raise TypeError(f"a buffer must be an array('d'), got {buf!r}")
    del buf[:]
    buf.extend([0.0] * n)
    return buf


class TrialCore:
    """What every plant the node serves shares: buffers, trial count, which action to apply.

    No ROS in it. The observation lives inside :attr:`state_buf` (``array('d')``, the
    ``data`` of the outgoing ``state`` message) and a subclass writes it in place through
    the numpy view :attr:`_x`, so publishing needs no copy; :attr:`reward_buf` is the
    ``reward`` data. A subclass supplies the dynamics: :meth:`_draw_start`,
    :meth:`_apply` and :meth:`reseed` (:class:`PlantCore`: our plants' compiled kernels;
    :class:`sutton_rl.ros.gym_plant.GymCore`: a Gymnasium environment).
    """

    def __init__(self, obs_dim: int, n_actions: int, config: Any, state_buf: array | None = None,
                 reward_buf: array | None = None) -> None:
        """Size the buffers for ``obs_dim`` numbers and take the run fields of ``config``.

        ``state_buf``/``reward_buf``: ``array('d')`` objects to write into (e.g. the
        ``data`` arrays of the outgoing messages), resized here; new ones if ``None``.
        """
        self.n_actions = int(n_actions)
        self.obs_dim = int(obs_dim)
        self.state_buf = _zeroed(state_buf, STATE_HEADER + self.obs_dim)
        self.reward_buf = _zeroed(reward_buf, 3)
        # A view into state_buf (never resized: the exported buffer forbids it).
        self._x = np.frombuffer(self.state_buf, dtype=np.float64)[STATE_HEADER:]
        self._restart()
        self.reconfigure(config)

    def _restart(self) -> None:
        self.trial = -1
        self.step = 0
        self.running = False
        self.latest_action = -1  # real-time: the latest accepted action of this trial
        self.latest_step = -1  # ... and the step it was sent for
        self.latest_time = -math.inf
        self.republished_at = -math.inf  # lock-step: when the current step's reply was last published again

    def reconfigure(self, config: Any) -> None:
        """Take over the runtime-changeable fields of ``config`` (from the next step on)."""
        self.max_steps = config.max_steps
        self.safe_action = config.safe_action
        self.action_timeout = config.action_timeout

    def reseed(self, seed: int) -> None:
        """Restart as a fresh plant with ``seed`` would: new streams, trial count from 0."""
        raise NotImplementedError

    def _draw_start(self, x: np.ndarray) -> None:
        """Write the next trial's start state into ``x``."""
        raise NotImplementedError

    def _apply(self, action: int, x: np.ndarray) -> tuple[float, bool, bool]:
        """Step ``x`` in place with ``action``: ``(reward, terminated, truncated by the plant)``."""
        raise NotImplementedError

    def reset(self) -> int:
        """Start the next trial from a drawn start state; return its index ``k``."""
        self._draw_start(self._x)
        self.trial += 1
        self.step = 0
        self.running = True
        self.latest_action = -1
        self.latest_step = -1
        self.latest_time = -math.inf
        self.republished_at = -math.inf
        sb = self.state_buf
        sb[0] = self.trial
        sb[1] = 0
        sb[2] = RUNNING
        sb[3] = -1
        self.reward_buf[0] = self.trial
        return self.trial

    def _check(self, trial: int, action: int) -> str | None:
        if not self.running:
            return "ended" if self.trial >= 0 else "no_trial"
        if trial != self.trial:
            return "other_trial"
        if not 0 <= action < self.n_actions:
            return "bad_index"
        return None

    def is_duplicate(self, trial: int, step: int, action: int) -> bool:
        """Lock-step: ``[trial, step, action]`` is the action that led to the current step (a resend).

        Also after the trial ended there: a learner that lost the last reply resends too.
        """
        return (trial == self.trial and self.step >= 1 and step == self.step - 1
                and action == self.state_buf[STATE_APPLIED])

    def accept_lockstep(self, trial: int, step: int, action: int) -> str | None:
        """``None`` if the action is the one to step with now, else the drop reason key.

        ``"duplicate"``: a resend of the action already applied for the previous step; the
        node publishes that step's reply again (:meth:`republish_due`).
        """
        if self.is_duplicate(trial, step, action):
            return "duplicate"
        reason = self._check(trial, action)
        if reason is None and step != self.step:
            return "other_step"
        return reason

    def republish_due(self, now: float) -> bool:
        """A duplicate at ``now`` gets the current step's reply again (at most once per REPUBLISH_MIN_INTERVAL_S)."""
        if now - self.republished_at < REPUBLISH_MIN_INTERVAL_S:
            return False
        self.republished_at = now
        return True

    def accept_realtime(self, trial: int, step: int, action: int, now: float) -> str | None:
        """Latch the action as the latest command of this trial, or return the drop reason.

        An action for an earlier step is still the latest command (docs/TOPICS.md);
        one for a step not reached yet cannot be meant for this plant.  A duplicate of the
        latest command (a learner's resend) is not a new command: it does not restart the
        ``action_timeout`` clock, so a learner that hears nothing from the plant cannot keep
        an old action applied past the timeout by resending it.
        """
        reason = self._check(trial, action)
        if reason is None:
            if step > self.step:
                return "ahead"
            if step == self.latest_step and action == self.latest_action:
                return "duplicate"
            self.latest_action = action
            self.latest_step = step
            self.latest_time = now
        return reason

    def realtime_action(self, now: float) -> int:
        """The action a real-time tick applies: the latest one, or the safe one after the timeout."""
        if self.latest_action >= 0 and now - self.latest_time <= self.action_timeout:
            return self.latest_action
        return self.safe_action

    def advance(self, action: int) -> None:
        """Apply ``action`` (already checked) and fill in the reward and state buffers."""
        reward, terminated, truncated = self._apply(action, self._x)
        t = self.step = self.step + 1
        if terminated:
            status = TERMINATED
        elif truncated or 0 < self.max_steps <= t:
            status = TRUNCATED
        else:
            status = RUNNING
        if status != RUNNING:
            self.running = False
        rb = self.reward_buf
        rb[1] = t
        rb[2] = reward
        sb = self.state_buf
        sb[1] = t
        sb[2] = status
        sb[3] = action


class PlantCore(TrialCore):
    """One of our plants' trials, driven by actions: the compiled kernels of ``PLANTS[task]``."""

    def __init__(self, config: PlantNodeConfig, state_buf: array | None = None,
                 reward_buf: array | None = None) -> None:
        """Create the plant of ``config``: its kernels' parameters and its seeded streams (see :class:`TrialCore`)."""
        spec = PLANTS[config.task]
        self.task_id = spec.task_id
        self.params = config.task_config().plant_config().to_params()
        self.rng = stream_states(config.seed)
        super().__init__(spec.obs_dim, spec.n_actions, config, state_buf, reward_buf)
        self._warm_up()

    def reseed(self, seed: int) -> None:
        """Restart as a fresh plant with ``seed`` would: new streams, trial count from 0.

        A sweep manager reseeds the plant between runs so that each run reproduces the
        runner's run of that seed; a trial in progress ends (later actions are dropped).
        """
        self.rng[:] = stream_states(seed)
        self._restart()

    def _warm_up(self) -> None:
        # Resolve the compiled kernels' dispatch now (loading them from numba's cache),
        # not inside the first reset call, which a learner waits on with a timeout. A copy
        # of the streams is used, so the run's numbers are untouched.
        scratch = np.zeros(self.obs_dim)
        rng = self.rng.copy()
        plant_reset(self.task_id, scratch, self.params, rng)
        plant_step(self.task_id, scratch, 0, self.params, rng)

    def _draw_start(self, x: np.ndarray) -> None:
        plant_reset(self.task_id, x, self.params, self.rng)

    def _apply(self, action: int, x: np.ndarray) -> tuple[float, bool, bool]:
        reward, terminated = plant_step(self.task_id, x, action, self.params, self.rng)
        return reward, terminated, False
