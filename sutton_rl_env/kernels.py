"""Compiled dispatch from a plant's task id to its ``reset``/``step`` functions.

The batched runner and the learner's step kernel are numba functions, and a numba
kernel cannot take a Python object (a plant class or module) and call its methods; it
can only branch on a number. So the plant is identified by its integer task id
(``PlantSpec.task_id``), and this module is the one place where that branch lives:
adding a plant means one new ``elif`` in each function below.

Each call writes or advances ``state[:obs_dim]`` of the chosen plant; ``state`` may be
longer (``MAX_OBS_DIM``), so a runner can keep one ``float64[n_runs, MAX_OBS_DIM]``
array for any plant.  Both are ``inline="always"`` so that the runner's step loop has no call
here (docs/BENCHMARKS.md); the branch on a constant task id is cheap.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sutton_rl_env import acrobot, cart_pole, mountain_car, puddle_world, random_walk

# The largest observation (acrobot's and cart-pole's 4) and action set (puddle world's 4) of the
# plants, for runners that size their arrays once for any plant.
MAX_OBS_DIM = 4
MAX_N_ACTIONS = 4

TASK_MOUNTAIN_CAR = mountain_car.TASK_ID
TASK_PUDDLE_WORLD = puddle_world.TASK_ID
TASK_ACROBOT = acrobot.TASK_ID
TASK_RANDOM_WALK = random_walk.TASK_ID
TASK_CART_POLE = cart_pole.TASK_ID


@njit(cache=True, inline="always")
def plant_reset(task_id: int, state: np.ndarray, params: np.ndarray, rng: np.ndarray) -> None:
    """Write plant ``task_id``'s start state into ``state``, drawing from ``rng``'s start stream."""
    # The one place the plant branch lives (numba cannot dispatch on Python objects).
    if task_id == TASK_MOUNTAIN_CAR:
        mountain_car.reset(state, params, rng)
    elif task_id == TASK_PUDDLE_WORLD:
        puddle_world.reset(state, params, rng)
    elif task_id == TASK_ACROBOT:
        acrobot.reset(state, params, rng)
    elif task_id == TASK_RANDOM_WALK:
        random_walk.reset(state, params, rng)
    elif task_id == TASK_CART_POLE:
        cart_pole.reset(state, params, rng)
    else:
        raise ValueError("plant_reset: unknown task_id (allowed: 0 .. 4)")


@njit(cache=True, inline="always")
def plant_step(task_id: int, state: np.ndarray, action: int, params: np.ndarray, rng: np.ndarray) -> tuple[float, bool]:
    """Advance plant ``task_id`` by ``action``; return ``(reward, terminated)``.

    ``action`` must lie in ``range(n_actions)`` of the plant (not checked here).
    """
    # The one place the plant branch lives (numba cannot dispatch on Python objects).
    if task_id == TASK_MOUNTAIN_CAR:
        return mountain_car.step(state, action, params, rng)
    elif task_id == TASK_PUDDLE_WORLD:
        return puddle_world.step(state, action, params, rng)
    elif task_id == TASK_ACROBOT:
        return acrobot.step(state, action, params, rng)
    elif task_id == TASK_RANDOM_WALK:
        return random_walk.step(state, action, params, rng)
    elif task_id == TASK_CART_POLE:
        return cart_pole.step(state, action, params, rng)
    raise ValueError("plant_step: unknown task_id (allowed: 0 .. 4)")
