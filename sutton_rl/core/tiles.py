"""CMAC tile coding: sparse coarse coding over any subsets of the state dimensions.

Grid convention (docs/PAPER.md, decision): a tiling with ``n`` intervals on a dimension of
range ``[lo, hi]`` has tiles ``(hi - lo) / (n - 1)`` wide, so ``n`` intervals cover the
range under any offset in ``[0, width)``.  A state activates exactly one tile per
tiling; the index of tiling ``k``'s tile is its mixed-radix grid index plus the number of
tiles of the tilings before it, or, with hashing, a deterministic 64-bit mix of
``(k, grid coordinates)`` reduced modulo the table size (never Python's salted ``hash``).

The compiled :func:`active_tiles` is what the step kernel calls; :class:`TileCoder` is the
Python face: it packs a :class:`~sutton_rl.core.config.TileCoderConfig` into the arrays the
kernel reads, computes features for batches of states and reports hash collisions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from sutton_rl.core.config import TileCoderConfig

# Layout of one row of the integer table ``ti`` (one row per tiling), with ``m`` the
# largest number of dimensions any tiling spans:
#   [0] number of dims of this tiling, [1] base index of the tiling (unhashed),
#   [2 : 2+m] the dims, [2+m : 2+2m] intervals per dim, [2+2m : 2+3m] mixed-radix strides.
# Layout of one row of the float table ``tf``:
#   [0 : m] low bound, [m : 2m] 1 / tile width, [2m : 3m] offset in tile widths.

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLD = np.uint64(0x9E3779B97F4A7C15)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)


@njit(cache=True, inline="always")
def _mix(h: np.uint64, v: np.uint64) -> np.uint64:
    """SplitMix64 finaliser of ``h + golden + v``: a fixed, portable 64-bit mix."""
    z = h + _GOLD + v
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True, inline="always")
def active_tiles(ti: np.ndarray, tf: np.ndarray, hash_size: int, x: np.ndarray, out: np.ndarray) -> None:
    """Write the c active tile indices of state ``x`` into ``out`` (one per tiling, in order).

    Coordinates outside the bounds are clamped into the edge tiles; callers that must
    refuse out-of-bound states check bounds before calling.
    """
    c = ti.shape[0]
    m = (ti.shape[1] - 2) // 3
    if hash_size > 0:
        for k in range(c):
            nd = ti[k, 0]
            h = np.uint64(k)
            for j in range(nd):
                h = _mix(h, np.uint64(_grid(ti, tf, m, k, j, x)))
            out[k] = np.int64(h % np.uint64(hash_size))
    else:
        # No mix (it was computed and discarded), and the usual 1- and 2-dimensional tilings
        # written out so their dimensions overlap: features were a quarter of a step's cost
        # (docs/BENCHMARKS.md). The sum is the same integer in any order.
        s = 2 + 2 * m
        for k in range(c):
            nd = ti[k, 0]
            if nd == 2:
                out[k] = ti[k, 1] + _grid(ti, tf, m, k, 0, x) * ti[k, s] + _grid(ti, tf, m, k, 1, x) * ti[k, s + 1]
            elif nd == 1:
                out[k] = ti[k, 1] + _grid(ti, tf, m, k, 0, x) * ti[k, s]
            else:
                idx = ti[k, 1]
                for j in range(nd):
                    idx += _grid(ti, tf, m, k, j, x) * ti[k, s + j]
                out[k] = idx


@njit(cache=True, inline="always")
def _grid(ti: np.ndarray, tf: np.ndarray, m: int, k: int, j: int, x: np.ndarray) -> int:
    """Tiling ``k``'s grid coordinate along its ``j``-th dimension, clamped into the grid."""
    n = ti[k, 2 + m + j]
    q = int(np.floor((x[ti[k, 2 + j]] - tf[k, j]) * tf[k, m + j] + tf[k, 2 * m + j]))
    if q < 0:
        return 0
    if q > n - 1:
        return n - 1
    return q


@njit(cache=True)
def active_tiles_batch(ti: np.ndarray, tf: np.ndarray, hash_size: int, xs: np.ndarray, out: np.ndarray) -> None:
    """:func:`active_tiles` for each row of ``xs`` into the rows of ``out``."""
    for i in range(xs.shape[0]):
        active_tiles(ti, tf, hash_size, xs[i], out[i])


@dataclass(frozen=True)
class CollisionReport:
    """How a hashed table shares its entries among tiles.

    ``colliding_tiles`` counts tiles that share their table entry with at least one other
    tile; ``exact`` says whether every tile was enumerated (otherwise only the tiles of the
    states passed to :meth:`TileCoder.collisions` were).
    """

    tiles: int
    table_size: int
    used_entries: int
    colliding_tiles: int
    exact: bool

    def __str__(self) -> str:
        scope = "all tiles" if self.exact else "tiles of the given states"
        return (
            f"{self.colliding_tiles} of {self.tiles} tiles share a table entry "
            f"({self.used_entries} of {self.table_size} entries used; {scope})"
        )


class TileCoder:
    """The tile coder of a :class:`TileCoderConfig`, packed for the compiled kernels.

    Attributes ``ti``, ``tf`` and ``hash_size`` are what :func:`active_tiles` takes
    (``hash_size`` 0 means no hashing).
    """

    #: Largest tile count enumerated exactly by :meth:`collisions`.
    ENUMERATE_LIMIT = 1 << 22

    def __init__(self, config: TileCoderConfig) -> None:
        self.config = config
        offsets = [(g, off) for g in config.tilings for off in g.tiling_offsets()]
        c = len(offsets)
        m = max(len(g.dims) for g in config.tilings)
        ti = np.zeros((c, 2 + 3 * m), dtype=np.int64)
        tf = np.zeros((c, 3 * m), dtype=np.float64)
        base = 0
        for k, (g, off) in enumerate(offsets):
            ti[k, 0] = len(g.dims)
            ti[k, 1] = base
            stride = 1
            for j, (d, n) in enumerate(zip(g.dims, g.intervals)):
                lo, hi = config.low[d], config.high[d]
                ti[k, 2 + j] = d
                ti[k, 2 + m + j] = n
                ti[k, 2 + 2 * m + j] = stride
                tf[k, j] = lo
                tf[k, m + j] = (n - 1) / (hi - lo)
                tf[k, 2 * m + j] = off[j]
                stride *= n
            base += stride
        self.ti = ti
        self.tf = tf
        self.hash_size = int(config.hash_size or 0)
        self.n_tilings = c
        self.n_tiles = base
        self.size = config.table_size
        self.obs_dim = len(config.low)

    def tiles(self, x: np.ndarray) -> np.ndarray:
        """Active tile indices (``int64[c]``) of one state."""
        out = np.empty(self.n_tilings, dtype=np.int64)
        active_tiles(self.ti, self.tf, self.hash_size, np.ascontiguousarray(x, dtype=np.float64), out)
        return out

    def tiles_batch(self, xs: np.ndarray) -> np.ndarray:
        """Active tile indices (``int64[n, c]``) of a batch of states (``float64[n, d]``)."""
        xs = np.ascontiguousarray(np.atleast_2d(xs), dtype=np.float64)
        if xs.shape[1] != self.obs_dim:
            raise ValueError(f"states have {xs.shape[1]} dimensions, the tile coder expects {self.obs_dim}")
        out = np.empty((xs.shape[0], self.n_tilings), dtype=np.int64)
        active_tiles_batch(self.ti, self.tf, self.hash_size, xs, out)
        return out

    def collisions(self, states: np.ndarray | None = None) -> CollisionReport:
        """Count tiles that share a hashed table entry.

        Without ``states``, every tile is enumerated when there are at most
        :attr:`ENUMERATE_LIMIT`; otherwise (or with ``states``) the tiles active in the
        given states are counted.  Without hashing nothing ever collides.
        """
        if self.hash_size == 0:
            return CollisionReport(self.n_tiles, self.size, self.n_tiles, 0, True)
        if states is None:
            if self.n_tiles > self.ENUMERATE_LIMIT:
                raise ValueError(
                    f"{self.n_tiles} tiles are too many to enumerate (limit {self.ENUMERATE_LIMIT}); "
                    "pass the states whose tiles should be counted"
                )
            keys = self._all_tile_keys()
            exact = True
        else:
            # Key each distinct tile by its unhashed identity to count it once.
            plain = TileCoder(type(self.config)(self.config.low, self.config.high, self.config.tilings, None))
            xs = np.atleast_2d(np.asarray(states, dtype=np.float64))
            keys = np.stack([plain.tiles_batch(xs).ravel(), self.tiles_batch(xs).ravel()], axis=1)
            keys = np.unique(keys, axis=0)
            exact = False
        slots = keys[:, 1]
        used, counts = np.unique(slots, return_counts=True)
        colliding = int(counts[counts > 1].sum())
        return CollisionReport(len(keys), self.size, len(used), colliding, exact)

    def _all_tile_keys(self) -> np.ndarray:
        """(unhashed index, hashed index) of every tile, by placing a state in each tile."""
        rows = []
        m = (self.ti.shape[1] - 2) // 3
        for k in range(self.n_tilings):
            nd = int(self.ti[k, 0])
            ns = [int(self.ti[k, 2 + m + j]) for j in range(nd)]
            grid = np.stack(np.meshgrid(*[np.arange(n) for n in ns], indexing="ij"), -1).reshape(-1, nd)
            xs = np.zeros((len(grid), self.obs_dim))
            for j in range(nd):
                d = int(self.ti[k, 2 + j])
                lo, inv_w, off = self.tf[k, j], self.tf[k, m + j], self.tf[k, 2 * m + j]
                # The centre of grid cell q along this dimension.
                xs[:, d] = lo + (grid[:, j] + 0.5 - off) / inv_w
            sub = np.empty((len(xs), self.n_tilings), dtype=np.int64)
            active_tiles_batch(self.ti, self.tf, 0, xs, sub)
            hashed = np.empty_like(sub)
            active_tiles_batch(self.ti, self.tf, self.hash_size, xs, hashed)
            rows.append(np.stack([sub[:, k], hashed[:, k]], axis=1))
        return np.unique(np.concatenate(rows), axis=0)
