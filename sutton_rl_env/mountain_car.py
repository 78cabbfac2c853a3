"""Mountain car, as in Singh & Sutton (1996) and Sutton (1996), Figure 4.

An underpowered car in a valley must rock back and forth to reach the top of the right
hill. The dynamics (docs/PAPER.md, "Mountain car")::

    v <- bound(v + force_scale * f - gravity * cos(3 x)),   v in [-0.07, 0.07]
    x <- bound(x + v),                                      x in [-1.2, 0.5]
    if x == -1.2: v <- 0          (the car stops dead against the left wall)

with ``f`` in {-1, 0, +1}; the trial terminates when ``x >= 0.5``.

Note the differences from Gymnasium's MountainCar-v0, which bounds x at 0.6 and starts
in [-0.6, -0.4] with v = 0; here the start state is uniform over all non-goal states by
default (``start = "uniform"``, the paper's "randomly selected non-goal state"), and the
other two readings of the literature are options: ``"valley"`` (x uniform in
[-0.6, -0.4), v = 0: Sutton & Barto 2018, Gymnasium) and ``"rest"`` (x = -0.5, v = 0:
Sutton's later code, rlpy).  Every start draws the same two uniforms from the start
stream whatever the option, so the streams stay aligned (docs/PAPER.md).

Packed parameters (``MountainCarConfig.to_params()``, ``float64[N_PARAMS]``):

=====  ================  =======  ============================================
index  name              default  meaning
=====  ================  =======  ============================================
0      ``force_scale``   0.001    velocity change per unit of throttle
1      ``gravity``       0.0025   coefficient of ``-cos(3 x)`` in the velocity
2      ``start``         0.0      code: 0 ``"uniform"``, 1 ``"valley"``, 2 ``"rest"``
=====  ================  =======  ============================================

The bounds are not parameters: they are the task's observation space, which the tile
coder's ranges (``OBS_LOW``/``OBS_HIGH``) must match.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from sutton_rl.core.rng import STREAM_START, uniform
from sutton_rl_env.base import PlantEnv, check_real, read_only_array

NAME = "mountain_car"
TASK_ID = 0
OBS_DIM = 2
N_ACTIONS = 3

X_MIN = -1.2
X_GOAL = 0.5  # also the right bound of x
V_MAX = 0.07

OBS_LOW = read_only_array([X_MIN, -V_MAX])
OBS_HIGH = read_only_array([X_GOAL, V_MAX])

P_FORCE_SCALE = 0
P_GRAVITY = 1
P_START = 2
N_PARAMS = 3

#: Start distributions, by name, and the code the compiled reset branches on.
STARTS: dict[str, float] = {"uniform": 0.0, "valley": 1.0, "rest": 2.0}
START_UNIFORM, START_VALLEY, START_REST = 0.0, 1.0, 2.0
#: The valley start's x range, [-0.6, -0.4) (v = 0), and the rest start's x (v = 0).
VALLEY_LOW, VALLEY_HIGH = -0.6, -0.4
REST_X = -0.5


@dataclass(frozen=True)
class MountainCarConfig:
    """Dynamics coefficients and start distribution of mountain car (defaults: Singh & Sutton 1996).

    ``start``: ``"uniform"`` over the non-goal states (default), ``"valley"`` (x uniform in
    [-0.6, -0.4), v = 0) or ``"rest"`` (x = -0.5, v = 0); see the module docstring.
    """

    force_scale: float = 0.001
    gravity: float = 0.0025
    start: str = "uniform"

    def __post_init__(self) -> None:
        """Validate every field; ``ValueError`` names the field, value and range."""
        owner = type(self).__name__
        # object.__setattr__ because the dataclass is frozen; storing float() makes an
        # int argument (e.g. gravity=0) pack exactly like the float it stands for.
        object.__setattr__(
            self,
            "force_scale",
            check_real(owner, "force_scale", self.force_scale, low=0.0, low_open=True),
        )
        object.__setattr__(self, "gravity", check_real(owner, "gravity", self.gravity, low=0.0))
        if not isinstance(self.start, str) or self.start not in STARTS:
            allowed = ", ".join(repr(k) for k in STARTS)
            raise ValueError(f"{owner}.start = {self.start!r} is not allowed; allowed: one of {allowed}")

    def to_params(self) -> np.ndarray:
        """Pack into ``float64[N_PARAMS]``: ``[force_scale, gravity, start code]``."""
        params = np.empty(N_PARAMS, dtype=np.float64)
        params[P_FORCE_SCALE] = self.force_scale
        params[P_GRAVITY] = self.gravity
        params[P_START] = STARTS[self.start]
        return params


@njit(cache=True)
def reset(state: np.ndarray, params: np.ndarray, rng: np.ndarray) -> None:
    """Write a start state into ``state[:2]`` by ``params[P_START]``.

    Two uniforms from ``STREAM_START`` whatever the start (so the stream advances alike),
    x first.  Uniform: ``x = -1.2 + 1.7 u1`` (so x < 0.5), ``v = -0.07 + 0.14 u2``.
    Valley: ``x = -0.6 + 0.2 u1``, ``v = 0``.  Rest: ``x = -0.5``, ``v = 0``.
    """
    u1 = uniform(rng, STREAM_START)
    u2 = uniform(rng, STREAM_START)
    start = params[P_START]
    if start == START_VALLEY:
        state[0] = VALLEY_LOW + (VALLEY_HIGH - VALLEY_LOW) * u1
        state[1] = 0.0
    elif start == START_REST:
        state[0] = REST_X
        state[1] = 0.0
    else:
        state[0] = X_MIN + (X_GOAL - X_MIN) * u1
        state[1] = -V_MAX + 2.0 * V_MAX * u2


@njit(cache=True, inline="always")  # into the step loop, no call per step (docs/BENCHMARKS.md)
def step(state: np.ndarray, action: int, params: np.ndarray, rng: np.ndarray) -> tuple[float, bool]:
    """Advance ``state`` (x, v) in place by one action; return ``(-1.0, x >= 0.5)``.

    ``action`` 0, 1, 2 is throttle -1, 0, +1 (not range-checked here: the caller does,
    so the hot loop stays branch-light). Deterministic: ``rng`` is not used.
    """
    x = state[0]
    v = state[1] + params[P_FORCE_SCALE] * (action - 1) - params[P_GRAVITY] * math.cos(3.0 * x)
    # The velocity is bounded before it moves the car (Singh & Sutton's order).
    if v < -V_MAX:
        v = -V_MAX
    elif v > V_MAX:
        v = V_MAX
    x = x + v
    if x <= X_MIN:
        # Hitting the left wall stops the car (an inelastic wall).
        x = X_MIN
        v = 0.0
    elif x > X_GOAL:
        x = X_GOAL
    state[0] = x
    state[1] = v
    return -1.0, x >= X_GOAL


class MountainCar(PlantEnv):
    """Mountain car (Sutton 1996, Figure 4; Singh & Sutton 1996).

    ## Observation space

    ``float64[2]``, the state itself:

    | index | observation        | min    | max    |
    |-------|--------------------|--------|--------|
    | 0     | position x         | -1.2   | 0.5    |
    | 1     | velocity v         | -0.07  | 0.07   |

    ## Action space

    ``Discrete(3)``:

    | action | throttle (force)   |
    |--------|--------------------|
    | 0      | full reverse (-1)  |
    | 1      | zero (0)           |
    | 2      | full forward (+1)  |

    ## Transition

    ``v <- bound(v + 0.001 f - 0.0025 cos(3 x))``, ``x <- bound(x + v)``; at the left
    bound ``x = -1.2`` the velocity is set to 0. Deterministic.

    ## Reward

    -1 on every step, including the one that reaches the goal.

    ## Start state

    By ``config.start``: uniformly random non-goal state (default), ``x`` uniform in
    [-1.2, 0.5), ``v`` uniform in [-0.07, 0.07); ``"valley"``: ``x`` uniform in
    [-0.6, -0.4), ``v = 0``; ``"rest"``: ``x = -0.5``, ``v = 0``.  Two draws from the start
    stream in every case.

    ## Trial end

    * ``terminated``: ``x >= 0.5`` (the top of the right hill; a terminal state).
    * ``truncated``: ``max_steps`` steps taken without reaching the goal (only
      if ``max_steps`` is set; the paper's runs have no limit).
    """

    config_cls = MountainCarConfig
    obs_dim = OBS_DIM
    n_actions = N_ACTIONS
    observation_low = OBS_LOW
    observation_high = OBS_HIGH
    _kernel_reset = staticmethod(reset)
    _kernel_step = staticmethod(step)

    def __init__(self, config: MountainCarConfig | None = None, max_steps: int | None = None) -> None:
        """Build the plant; see :class:`~sutton_rl_env.registry.PlantEnv`."""
        super().__init__(config, max_steps)
        self.config: MountainCarConfig
