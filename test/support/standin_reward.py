"""Reward functions for the topic adapter's tests (``reward: {function: standin_reward:NAME}``).

The adapter calls ``function(obs, action, step)`` with the new observation (a tuple of
floats), the applied action and the step reached; it returns the reward, or
``(reward, terminated)`` (docs/ROBOTS.md).
"""

from __future__ import annotations

_raised = False


def mountain_car(obs: tuple[float, ...], action: int, step: int) -> tuple[float, bool]:
    """Mountain car's own: -1 a step, the trial ends when the car is at the top (x >= 0.5)."""
    return -1.0, obs[0] >= 0.5


def raises_once(obs: tuple[float, ...], action: int, step: int) -> tuple[float, bool]:
    """As :func:`mountain_car`, but the first time a trial reaches step 30 it raises (a user's bug)."""
    global _raised
    if step == 30 and not _raised:
        _raised = True
        raise RuntimeError("a bug in the user's reward at step 30")
    return mountain_car(obs, action, step)
