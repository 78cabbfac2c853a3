"""Puddle world, as in Sutton (1996), appendix (after Boyan & Moore 1995).

A point in the unit square moves a fixed step up, down, right or left, plus Gaussian
noise on each coordinate, towards the upper-right corner, avoiding two puddles
(docs/PAPER.md, "Puddle world")::

    x <- clip(x + dx + noise_std * n_x, 0, 1),   y <- clip(y + dy + noise_std * n_y, 0, 1)
    reward(x, y) = -1 + sum over puddles with d < r of  -penalty * (r - d)

where ``(x, y)`` is the state entered, ``d`` the distance from it to the puddle's centre
segment and ``r`` the puddle radius. The trial terminates when ``x + y >= goal_sum``.

Decisions (docs/PAPER.md): positions are clipped to the square (not "no move"), and the
goal is ``x + y >= 1.9`` (Boyan & Moore's definition).

Packed parameters (``PuddleWorldConfig.to_params()``, ``float64[6 + 4 * n_puddles]``):

=================  ====================  =============  =================================
index              name                  default        meaning
=================  ====================  =============  =================================
0                  ``step``              0.05           move per action
1                  ``noise_std``         0.01           std of the noise per coordinate
2                  ``goal_sum``          1.9            goal: ``x + y >= goal_sum``
3                  ``puddle_radius``     0.1            radius r of every puddle
4                  ``puddle_penalty``    400.0          cost per unit of depth ``r - d``
5                  ``n_puddles``         2.0            number of puddles (an integer)
6 + 4k .. 9 + 4k   ``puddles[k]``        see below      ``x_a, y_a, x_b, y_b`` of segment k
=================  ====================  =============  =================================

Default segments: (0.10, 0.75)-(0.45, 0.75) and (0.45, 0.40)-(0.45, 0.80).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from sutton_rl.core.rng import STREAM_NOISE, STREAM_START, normal, uniform
from sutton_rl_env.base import PlantEnv, check_real, read_only_array

NAME = "puddle_world"
TASK_ID = 1
OBS_DIM = 2
N_ACTIONS = 4

ACTION_UP = 0  # +y
ACTION_DOWN = 1  # -y
ACTION_RIGHT = 2  # +x
ACTION_LEFT = 3  # -x

OBS_LOW = read_only_array([0.0, 0.0])
OBS_HIGH = read_only_array([1.0, 1.0])

P_STEP = 0
P_NOISE_STD = 1
P_GOAL_SUM = 2
P_RADIUS = 3
P_PENALTY = 4
P_N_PUDDLES = 5
P_PUDDLES = 6  # first of 4 numbers per puddle

DEFAULT_PUDDLES: tuple[tuple[float, float, float, float], ...] = (
    (0.10, 0.75, 0.45, 0.75),
    (0.45, 0.40, 0.45, 0.80),
)


@dataclass(frozen=True)
class PuddleWorldConfig:
    """Parameters of puddle world (defaults: Sutton 1996, appendix)."""

    step: float = 0.05
    noise_std: float = 0.01
    goal_sum: float = 1.9
    puddle_radius: float = 0.1
    puddle_penalty: float = 400.0
    puddles: tuple[tuple[float, float, float, float], ...] = DEFAULT_PUDDLES

    def __post_init__(self) -> None:
        """Validate every field; ``ValueError`` names the field, value and range."""
        owner = type(self).__name__
        # object.__setattr__ because the dataclass is frozen; values are stored as
        # floats (and puddles as nested tuples) so the config stays hashable and packs
        # exactly.
        checked = {
            "step": check_real(owner, "step", self.step, low=0.0, high=1.0, low_open=True),
            "noise_std": check_real(owner, "noise_std", self.noise_std, low=0.0),
            # goal_sum > 0, or no non-goal start state exists and reset() would loop
            # forever; <= 2, or the goal could never be reached.
            "goal_sum": check_real(owner, "goal_sum", self.goal_sum, low=0.0, high=2.0, low_open=True),
            "puddle_radius": check_real(owner, "puddle_radius", self.puddle_radius, low=0.0, low_open=True),
            "puddle_penalty": check_real(owner, "puddle_penalty", self.puddle_penalty, low=0.0),
        }
        for field, value in checked.items():
            object.__setattr__(self, field, value)
        object.__setattr__(self, "puddles", self._checked_puddles(owner))

    def _checked_puddles(self, owner: str) -> tuple[tuple[float, float, float, float], ...]:
        allowed = "a sequence of (x_a, y_a, x_b, y_b) segments of finite numbers"
        try:
            items = list(self.puddles)
        except TypeError:
            raise ValueError(f"{owner}.puddles = {self.puddles!r} is not allowed; allowed: {allowed}") from None
        out = []
        for k, seg in enumerate(items):
            try:
                coords = list(seg)
            except TypeError:
                coords = []
            if len(coords) != 4:
                raise ValueError(f"{owner}.puddles[{k}] = {seg!r} is not allowed; allowed: {allowed}")
            out.append(tuple(check_real(owner, f"puddles[{k}][{i}]", c) for i, c in enumerate(coords)))
        return tuple(out)  # type: ignore[return-value]

    def to_params(self) -> np.ndarray:
        """Pack into ``float64[6 + 4 * n_puddles]`` (layout in the module docstring)."""
        params = np.empty(P_PUDDLES + 4 * len(self.puddles), dtype=np.float64)
        params[P_STEP] = self.step
        params[P_NOISE_STD] = self.noise_std
        params[P_GOAL_SUM] = self.goal_sum
        params[P_RADIUS] = self.puddle_radius
        params[P_PENALTY] = self.puddle_penalty
        params[P_N_PUDDLES] = len(self.puddles)
        for k, seg in enumerate(self.puddles):
            params[P_PUDDLES + 4 * k : P_PUDDLES + 4 * k + 4] = seg
        return params


@njit(cache=True)
def reward_at(x: float, y: float, params: np.ndarray) -> float:
    """Return the reward of entering ``(x, y)``: -1 plus each puddle's penalty."""
    r = params[P_RADIUS]
    reward = -1.0
    for k in range(int(params[P_N_PUDDLES])):
        base = P_PUDDLES + 4 * k
        ax = params[base]
        ay = params[base + 1]
        ex = params[base + 2] - ax
        ey = params[base + 3] - ay
        # Closest point of the segment: project onto its line, clamp to the ends.
        len2 = ex * ex + ey * ey
        t = 0.0
        if len2 > 0.0:
            t = ((x - ax) * ex + (y - ay) * ey) / len2
            if t < 0.0:
                t = 0.0
            elif t > 1.0:
                t = 1.0
        dx = x - (ax + t * ex)
        dy = y - (ay + t * ey)
        d2 = dx * dx + dy * dy
        if d2 < r * r:
            reward -= params[P_PENALTY] * (r - math.sqrt(d2))
    return reward


@njit(cache=True)
def reset(state: np.ndarray, params: np.ndarray, rng: np.ndarray) -> None:
    """Write a uniformly random non-goal start state into ``state[:2]``.

    Draws (x, y) uniform over [0, 1)^2 from ``STREAM_START``, x first, and redraws the
    pair while ``x + y >= goal_sum`` (rejection keeps the distribution uniform).
    """
    while True:
        x = uniform(rng, STREAM_START)
        y = uniform(rng, STREAM_START)
        if x + y < params[P_GOAL_SUM]:
            break
    state[0] = x
    state[1] = y


@njit(cache=True, inline="always")  # into the step loop, no call per step (docs/BENCHMARKS.md)
def step(state: np.ndarray, action: int, params: np.ndarray, rng: np.ndarray) -> tuple[float, bool]:
    """Advance ``state`` (x, y) in place; return ``(reward at the new state, goal)``.

    ``action``: 0 up (+y), 1 down (-y), 2 right (+x), 3 left (-x) (not range-checked
    here: the caller does). Two normals from ``STREAM_NOISE`` on every step, x first,
    even when ``noise_std`` is 0, so the stream stays aligned whatever the config.
    """
    s = params[P_STEP]
    dx = 0.0
    dy = 0.0
    if action == ACTION_UP:
        dy = s
    elif action == ACTION_DOWN:
        dy = -s
    elif action == ACTION_RIGHT:
        dx = s
    else:
        dx = -s
    sd = params[P_NOISE_STD]
    nx = normal(rng, STREAM_NOISE)
    ny = normal(rng, STREAM_NOISE)
    x = state[0] + dx + sd * nx
    y = state[1] + dy + sd * ny
    x = min(max(x, 0.0), 1.0)
    y = min(max(y, 0.0), 1.0)
    state[0] = x
    state[1] = y
    return reward_at(x, y, params), x + y >= params[P_GOAL_SUM]


class PuddleWorld(PlantEnv):
    """Puddle world (Sutton 1996, appendix; Boyan & Moore 1995).

    ## Observation space

    ``float64[2]``, the state itself:

    | index | observation   | min | max |
    |-------|---------------|-----|-----|
    | 0     | position x    | 0   | 1   |
    | 1     | position y    | 0   | 1   |

    ## Action space

    ``Discrete(4)``: each moves ``step`` = 0.05 along one axis.

    | action | move          |
    |--------|---------------|
    | 0      | up (+y)       |
    | 1      | down (-y)     |
    | 2      | right (+x)    |
    | 3      | left (-x)     |

    ## Transition

    The move plus independent Gaussian noise (std ``noise_std`` = 0.01) on each
    coordinate (two draws from the noise stream per step, x first), then clipped to
    [0, 1].

    ## Reward

    At the state entered: -1, plus for each puddle (radius 0.1 around the segments
    (0.10, 0.75)-(0.45, 0.75) and (0.45, 0.40)-(0.45, 0.80)) whose segment lies
    closer than 0.1, ``-400 * (0.1 - distance)``. Where the puddles overlap both
    penalties apply.

    ## Start state

    Uniformly random non-goal state (rejection sampling from the start stream).

    ## Trial end

    * ``terminated``: ``x + y >= 1.9`` (the upper-right corner; a terminal state).
    * ``truncated``: ``max_steps`` steps taken without reaching the goal (only
      if ``max_steps`` is set).
    """

    config_cls = PuddleWorldConfig
    obs_dim = OBS_DIM
    n_actions = N_ACTIONS
    observation_low = OBS_LOW
    observation_high = OBS_HIGH
    _kernel_reset = staticmethod(reset)
    _kernel_step = staticmethod(step)

    def __init__(self, config: PuddleWorldConfig | None = None, max_steps: int | None = None) -> None:
        """Build the plant; see :class:`~sutton_rl_env.registry.PlantEnv`."""
        super().__init__(config, max_steps)
        self.config: PuddleWorldConfig
