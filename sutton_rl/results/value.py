"""The learned cost-to-goal ``-max_a Q(s, a)`` on a grid, and the two views of learning as messages.

One computation serves the offline figures (:func:`sutton_rl.results.curves.value_surface`,
Figures 3 and 4), the learner's ``value_image`` topic (:mod:`sutton_rl.ros.learner_views`)
and ``sutton-rl watch``: :func:`cost_grid` from a weight table and the agent's configuration,
:func:`value_image` the same numbers as the image the topic carries (row 0 the top, the
highest value of the second state dimension; ``float32``, so float for float the cost cast
to ``float32``), :func:`scaled_image` its 16-bit scaling (``value_image_scaled``, for viewers
that colour-map only 16-bit images).  :func:`encode_learning_curve` is the ``learning_curve``
message of the run's trial summaries so far, one row each (the learner keeps the rows,
:mod:`sutton_rl.ros.learner_views`).  Pure: numpy, the core and the plants' registry.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from sutton_rl import contract
from sutton_rl.core.config import AgentConfig
from sutton_rl.core.records import ArrayLayout
from sutton_rl.core.tiles import TileCoder


@dataclass(frozen=True)
class SurfaceAxes:
    """Which two state dimensions the surface spans, their names, and the others' fixed value."""

    dims: tuple[int, int]
    names: tuple[str, ...]  # every state variable's name, in state order
    fixed: float = 0.0
    equal_aspect: bool = False  # both axes in the same unit: draw the heat map square


SURFACES: dict[str, SurfaceAxes] = {
    "mountain_car": SurfaceAxes((0, 1), ("position x", "velocity v")),
    "puddle_world": SurfaceAxes((0, 1), ("x", "y"), equal_aspect=True),
    # The acrobot's state is 4-D: the (θ1, θ2) slice at zero velocities.
    "acrobot": SurfaceAxes((0, 1), ("θ1 (rad)", "θ2 (rad)", "θ1 velocity", "θ2 velocity"), 0.0),
}


@dataclass(frozen=True)
class CostGrid:
    """``cost[i, j] = -max_a Q(s)`` at ``s[dims] = (xs[j], ys[i])``, other dimensions at ``fixed``."""

    names: tuple[str, str]
    xs: np.ndarray
    ys: np.ndarray
    cost: np.ndarray
    fixed: Mapping[str, float]  # the other state variables, by name, and their value
    equal_aspect: bool = False


def surface_axes(task: str, obs_dim: int) -> SurfaceAxes:
    """The axes drawn for ``task`` (the first two dimensions of a task without an entry)."""
    return SURFACES.get(task) or SurfaceAxes((0, 1), tuple(f"x{d}" for d in range(obs_dim)))


def grid_bounds(task: str, agent: AgentConfig) -> tuple[np.ndarray, np.ndarray]:
    """The state bounds the grid spans: the registered plant's observation bounds, else the tile bounds."""
    low, high = np.array(agent.tiles.low), np.array(agent.tiles.high)
    try:
        from sutton_rl_env.registry import PLANTS

        if task in PLANTS:
            low, high = np.array(PLANTS[task].obs_low), np.array(PLANTS[task].obs_high)
    except ImportError:  # the plant package is absent: the tile bounds serve
        pass
    return low, high


def cost_grid(weights: np.ndarray, agent: AgentConfig, task: str, grid: int = contract.VALUE_GRID) -> CostGrid:
    """The cost-to-goal ``-max_a Q(s, a)`` over a ``grid × grid`` mesh of weight table ``weights``.

    ``weights`` is ``float64[table_size, n_actions]``; Q is evaluated with ``agent``'s tile
    layout.  ``ValueError`` (one line) for a grid below 2 or a table of the wrong size.
    """
    if isinstance(grid, bool) or not isinstance(grid, (int, np.integer)) or grid < 2:
        raise ValueError(f"grid = {grid!r}: an integer >= 2")
    coder = TileCoder(agent.tiles)
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 2 or w.shape[0] != coder.size:
        raise ValueError(f"a weight table of shape {w.shape}; the tile layout has {coder.size} entries per action")
    low, high = grid_bounds(task, agent)
    ax = surface_axes(task, coder.obs_dim)
    d0, d1 = ax.dims
    xs = np.linspace(low[d0], high[d0], grid)
    ys = np.linspace(low[d1], high[d1], grid)
    gx, gy = np.meshgrid(xs, ys)
    states = np.empty((gx.size, coder.obs_dim))
    fixed = {}
    for d in range(coder.obs_dim):
        if d not in ax.dims:
            states[:, d] = np.clip(ax.fixed, low[d], high[d])
            fixed[ax.names[d] if d < len(ax.names) else f"x{d}"] = float(states[0, d])
    states[:, d0] = gx.ravel()
    states[:, d1] = gy.ravel()
    feats = coder.tiles_batch(states)
    # Q(s, a) is the sum of the active tiles' weights, one tiling after another (their mean
    # with the value = mean convention).
    q = w[feats].sum(axis=1)
    if agent.value == "mean":
        q = q / feats.shape[1]
    cost = -q.max(axis=1).reshape(gx.shape)
    return CostGrid((ax.names[d0], ax.names[d1]), xs, ys, cost, fixed, ax.equal_aspect)


def value_image(grid: CostGrid) -> np.ndarray:
    """``float32[n, n]``: ``grid.cost`` as the ``value_image`` topic carries it (row 0 the highest ``y``)."""
    return np.ascontiguousarray(grid.cost[::-1], dtype=np.float32)


def scaled_image(image: np.ndarray) -> np.ndarray:
    """``uint16[n, n]``: a :func:`value_image` as ``value_image_scaled`` carries it (:data:`contract.SCALED_MAX`).

    0 is the image's lowest finite cost-to-go and ``SCALED_MAX`` its highest, linearly between
    (0 everywhere if they are equal); of a diverged run's pixels, ``-inf`` is 0 and ``+inf`` and
    NaN are ``SCALED_MAX`` (so the order holds where there is one).  Per image, so a viewer's
    colour map spans each image whatever the task's costs; the costs are ``value_image``'s.
    """
    img = np.asarray(image, dtype=np.float64)
    finite = np.isfinite(img)
    out = np.where(img == -np.inf, 0, contract.SCALED_MAX).astype(np.uint16)
    if finite.any():
        lo, hi = img[finite].min(), img[finite].max()
        half = hi / 2 - lo / 2  # halves: hi - lo itself can overflow (costs near the float64 limits)
        scaled = (np.zeros(int(finite.sum())) if half == 0
                  else np.rint((img[finite] / 2 - lo / 2) / half * contract.SCALED_MAX))
        out[finite] = np.clip(scaled, 0, contract.SCALED_MAX).astype(np.uint16)
    return out


def image_cost(image: np.ndarray) -> np.ndarray:
    """The inverse of :func:`value_image`: ``cost[i, j]`` (row 0 the lowest ``y``) as ``float32``."""
    return np.asarray(image)[::-1]


def learning_curve_layout(n_trials: int) -> ArrayLayout:
    """The ``learning_curve`` layout: ``n_trials`` rows of the summary's fields."""
    k = len(contract.SUMMARY_FIELDS)
    trial, field = contract.LEARNING_CURVE_LABELS
    return ArrayLayout(((trial, n_trials, n_trials * k), (field, k, k)))


def decode_learning_curve(data: bytes) -> np.ndarray:
    """``float64[n, 8]`` of a CDR ``learning_curve`` message; ``ValueError`` if it is not one."""
    dims, _, flat = contract.decode_multiarray(data)
    k = len(contract.SUMMARY_FIELDS)
    if len(dims) != 2 or dims[1][1] != k or flat.size != dims[0][1] * k:
        raise ValueError(f"a learning_curve of layout {dims}: expected (trial, n), (field, {k})")
    return flat.reshape(dims[0][1], k)


def encode_learning_curve(curve: np.ndarray) -> bytes:
    """CDR bytes of a ``learning_curve`` message of ``float64[n, 8]`` ``curve`` (one trial summary a row)."""
    lay = learning_curve_layout(curve.shape[0])
    return contract.encode_multiarray(curve, lay.dims, lay.data_offset)
