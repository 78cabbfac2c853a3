"""The error of a learner's value estimates against known true values (prediction tasks).

A prediction task (the random walk of Figure 7) has one action and a closed-form true
value per state (:attr:`sutton_rl_env.registry.PlantSpec.true_values`); Sarsa(λ) over it
is TD(λ), and ``Q(s, 0)`` is its estimate of ``V(s)``.  :func:`rms_error` is the measure
of Figure 7's random-walk panel: the root mean squared error over the given states, with
the weights as they are (the runner calls it after every trial, inside its compiled loop).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sutton_rl.core.kernel import q_values
from sutton_rl.core.tiles import TileCoder, active_tiles


@njit(cache=True)
def rms_error(tab: np.ndarray, fs: np.ndarray, prm: np.ndarray, ti: np.ndarray, tf: np.ndarray, hash_size: int,
              states: np.ndarray, targets: np.ndarray, n_act: int, feats: np.ndarray, q: np.ndarray) -> float:
    """``sqrt(mean_j (Q(states[j], 0) - targets[j])^2)``.

    ``feats`` (int64[c]) and ``q`` (float64[n_act]) are scratch.
    """
    total = 0.0
    for j in range(states.shape[0]):
        active_tiles(ti, tf, hash_size, states[j], feats)
        q_values(tab, fs, prm, feats, n_act, q)
        d = q[0] - targets[j]
        total += d * d
    return math.sqrt(total / states.shape[0])


def rms_error_of_weights(weights: np.ndarray, coder: TileCoder, states: np.ndarray, targets: np.ndarray,
                         mean: bool = False) -> float:
    """:func:`rms_error` from a weight table (``float64[table_size, n_actions]``, e.g. a recorded snapshot).

    ``mean``: the agent's value convention is ``mean`` (Q is the mean of the active weights).
    """
    feats = coder.tiles_batch(states)
    v = weights[feats, 0].sum(axis=1)
    if mean:
        v = v / feats.shape[1]
    return float(np.sqrt(np.mean((v - targets) ** 2)))
