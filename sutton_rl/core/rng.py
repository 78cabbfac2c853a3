"""Explicit, reproducible random streams shared by the agent kernel and the plants.

Determinism contract (docs/PAPER.md): every run owns three independent streams, spawned
from one :class:`numpy.random.SeedSequence` built from the run's seed:

====================  =====  =====================================================
stream                index  used for
====================  =====  =====================================================
``STREAM_AGENT``      0      exploration (ε) and tie-breaking, two draws a decision
``STREAM_START``      1      the plant's start states
``STREAM_NOISE``      2      the plant's transition noise
====================  =====  =====================================================

The generator inside compiled code is SplitMix64 (Steele, Lea & Flood 2014): one
``uint64`` of state per stream, so a stream is a plain array element that numba kernels
can advance with no object overhead, and the learner node, the plant node and the batched
runner draw exactly the same numbers from the same seed.  SplitMix64 passes BigCrush,
which is more than an ε-greedy policy and Gaussian plant noise need.
"""

from __future__ import annotations

import numpy as np
from numba import njit

STREAM_AGENT = 0
STREAM_START = 1
STREAM_NOISE = 2
N_STREAMS = 3

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0  # 2**-53


def stream_states(seed: int) -> np.ndarray:
    """Return the three stream states (``uint64[3]``) of the run with this seed.

    The states come from ``SeedSequence(seed).spawn(3)``, so they depend on the seed
    alone, never on the batch, the process or the machine that runs the run.
    """
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    children = np.random.SeedSequence(int(seed)).spawn(N_STREAMS)
    return np.array([c.generate_state(1, np.uint64)[0] for c in children], dtype=np.uint64)


def batch_stream_states(seeds: "np.typing.ArrayLike") -> np.ndarray:
    """Return ``uint64[n_runs, 3]`` stream states for a sequence of run seeds."""
    seeds = [int(s) for s in np.asarray(seeds).ravel()]
    out = np.empty((len(seeds), N_STREAMS), dtype=np.uint64)
    for i, s in enumerate(seeds):
        out[i] = stream_states(s)
    return out


@njit(cache=True, inline="always")
def next_u64(states: np.ndarray, k: int) -> np.uint64:
    """Advance stream ``k`` of ``states`` (``uint64[:]``) and return 64 random bits."""
    x = states[k] + _GOLDEN
    states[k] = x
    z = (x ^ (x >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@njit(cache=True, inline="always")
def uniform(states: np.ndarray, k: int) -> float:
    """Draw a double uniformly from [0, 1) from stream ``k`` (53 random bits)."""
    return float(next_u64(states, k) >> _S11) * _INV53


@njit(cache=True, inline="always")
def normal(states: np.ndarray, k: int) -> float:
    """Draw one standard normal from stream ``k`` by Box–Muller (always two uniforms).

    The second variate of the pair is discarded on purpose: a fixed number of draws
    per call keeps streams aligned however the caller is executed.
    """
    u1 = uniform(states, k)
    u2 = uniform(states, k)
    # 1 - u1 lies in (0, 1], so the logarithm is finite.
    return np.sqrt(-2.0 * np.log(1.0 - u1)) * np.cos(2.0 * np.pi * u2)
