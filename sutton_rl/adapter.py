"""The topic adapter's trial logic without ROS: a robot's observations in, reward and termination out.

:class:`AdapterCore` is a :class:`sutton_rl.plant.TrialCore` (the trial count, the keys, the
lock-step and real-time rules and the republish of a duplicate are those of our plant node)
whose "dynamics" are the robot: the node (:mod:`sutton_rl.ros.adapter`) gathers a fresh
observation from the robot's topics and hands it over with :meth:`AdapterCore.observe`
before it calls ``reset()`` or ``advance(action)``; the core then computes the reward and the
end of the trial from the built-ins of the file (a goal region: status 1; leaving the bounds:
status 2; ``per_step`` reward) or from the user's function.

:func:`read_field` and :func:`write_field` follow a :class:`~sutton_rl.adapter_config.FieldPath`
through any object with those attributes (a ROS message, or a stand-in in a unit test).
"""

from __future__ import annotations

import math
from array import array
from typing import Any

import numpy as np

from sutton_rl.adapter_config import INTEGER, AdapterConfig, FieldPath
from sutton_rl.plant import TrialCore


class RewardFunctionError(RuntimeError):
    """The user's reward function raised or returned something that is not a reward (one-line message)."""


def read_field(msg: Any, path: FieldPath) -> float:
    """The number at ``path`` in ``msg``; ``IndexError``/``AttributeError`` if the message lacks it."""
    value = msg
    for name, index in path.segments:
        value = getattr(value, name)
        if index is not None:
            value = value[index]
    return float(value)


def write_field(msg: Any, path: FieldPath, value: float) -> None:
    """Set the number at ``path`` in ``msg`` (a sequence is lengthened with zeros to reach the index)."""
    target = msg
    for name, index in path.segments[:-1]:
        target = getattr(target, name)
    name, index = path.segments[-1]
    typed: Any = bool(value) if path.leaf == "boolean" else int(value) if path.leaf in INTEGER else float(value)
    if index is None:
        setattr(target, name, typed)
        return
    seq = getattr(target, name)
    if len(seq) <= index:
        if isinstance(seq, array):
            seq.extend([0] * (index + 1 - len(seq)))
        else:
            seq = list(seq) + [type(typed)(0)] * (index + 1 - len(seq))
            setattr(target, name, seq)
            seq = getattr(target, name)
    seq[index] = typed


class AdapterCore(TrialCore):
    """A robot's trials on the topic contract: the node supplies each observation, the core the rest."""

    def __init__(self, config: AdapterConfig, state_buf: array | None = None,
                 reward_buf: array | None = None) -> None:
        """Size the buffers for the file's observation and actions (see :class:`TrialCore`)."""
        self.config = config
        self.observed = np.zeros(config.obs_dim)
        self.last_error = ""
        super().__init__(config.obs_dim, config.n_actions, config, state_buf, reward_buf)

    def observe(self, values: Any) -> None:
        """The observation the next ``reset()`` or ``advance()`` takes (finite numbers, one per path)."""
        self.observed[:] = values

    def reseed(self, seed: int) -> None:
        """A robot has no streams: the trial count restarts (a trial in progress ends)."""
        self._restart()

    def abort(self) -> None:
        """End the trial in progress without a reply (the learner reports it aborted at its ``plant_timeout``)."""
        self.running = False

    def _draw_start(self, x: np.ndarray) -> None:
        x[:] = self.observed

    def _apply(self, action: int, x: np.ndarray) -> tuple[float, bool, bool]:
        c = self.config
        reward, terminated = self._reward(action)
        x[:] = self.observed
        if c.goal is not None and c.goal.contains(x):
            terminated = True
        truncated = c.bounds is not None and not c.bounds.contains(x)
        return reward, terminated, truncated

    def _reward(self, action: int) -> tuple[float, bool]:
        c = self.config.reward
        if c.call is None:
            return c.per_step, False
        obs = tuple(float(v) for v in self.observed)
        try:
            out = c.call(obs, action, self.step + 1)
        except Exception as exc:  # noqa: BLE001 - a user's function may fail in any way
            first = str(exc).splitlines()[0] if str(exc) else ""
            raise RewardFunctionError(f"reward function {c.function} raised {type(exc).__name__}: {first}") from None
        terminated = False
        if isinstance(out, tuple):
            if len(out) != 2:
                raise RewardFunctionError(f"reward function {c.function} returned {out!r}: a number or "
                                          "(reward, terminated)")
            out, terminated = out
        if isinstance(out, bool) or not isinstance(out, (int, float, np.floating, np.integer)) \
                or not math.isfinite(float(out)):
            raise RewardFunctionError(f"reward function {c.function} returned the reward {out!r}: a finite number")
        return float(out), bool(terminated)
