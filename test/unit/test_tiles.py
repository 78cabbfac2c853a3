"""The CMAC tile coder: one tile per tiling, sharing by distance, deterministic hashing."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sutton_rl.core.config import TileCoderConfig, TilingGroup
from sutton_rl.core.tiles import TileCoder
from sutton_rl.experiment import load_experiment

ROOT = Path(__file__).resolve().parents[2]


def _mc(count=10, hash_size=None, displacement="even"):
    return TileCoder(TileCoderConfig(low=(-1.2, -0.07), high=(0.5, 0.07),
                                     tilings=(TilingGroup(dims=(0, 1), intervals=(9, 9), count=count,
                                                          displacement=displacement),),
                                     hash_size=hash_size))


def test_paper_layouts_tile_counts():
    counts = {"mountain_car": 810, "puddle_world": 125, "acrobot": 18648}
    tilings = {"mountain_car": 10, "puddle_world": 5, "acrobot": 48}
    for task, n in counts.items():
        exp = load_experiment(ROOT / "config" / f"{task}.yaml")
        coder = TileCoder(exp.agent.tiles)
        assert coder.n_tiles == n
        assert coder.n_tilings == tilings[task]
    fig6 = TileCoder(load_experiment(ROOT / "config" / "mountain_car.yaml", "figure6").agent.tiles)
    assert fig6.n_tilings == 5 and fig6.n_tiles == 405


def test_exactly_one_tile_per_tiling():
    coder = TileCoder(load_experiment(ROOT / "config" / "acrobot.yaml").agent.tiles)
    rng = np.random.default_rng(0)
    lo, hi = np.array(coder.config.low), np.array(coder.config.high)
    xs = lo + (hi - lo) * rng.random((2000, 4))
    xs[:5] = lo  # the corners too
    xs[5:10] = hi
    f = coder.tiles_batch(xs)
    bases = coder.ti[:, 1]
    sizes = np.diff(np.append(bases, coder.n_tiles))
    assert f.shape == (2000, 48)
    assert ((f >= bases) & (f < bases + sizes)).all()  # tile k lies inside tiling k


def test_grid_convention_by_hand():
    """3 intervals on [0, 1]: width 0.5; tiling 1 of 2 is offset by a quarter width."""
    coder = TileCoder(TileCoderConfig(low=(0.0,), high=(1.0,), tilings=(TilingGroup((0,), (3,), 2),)))
    # tiling 0: floor(x / 0.5); tiling 1: floor(x / 0.5 + 0.5), plus base 3
    for x, expect in [(0.0, [0, 3]), (0.24, [0, 3]), (0.26, [0, 4]), (0.5, [1, 4]), (0.76, [1, 5]), (1.0, [2, 5])]:
        assert list(coder.tiles(np.array([x]))) == expect, x


def test_neighbours_share_tiles_in_proportion_to_distance():
    coder = _mc(count=10)
    width = 1.7 / 8
    x0 = np.array([-0.5, 0.0])
    shared = []
    for frac in [0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.1]:
        f0 = coder.tiles(x0)
        f1 = coder.tiles(x0 + np.array([frac * width, 0.0]))
        shared.append(int((f0 == f1).sum()))
    # Shifting by a fraction d of a width along one axis leaves about (1 - d) * c tiles shared.
    expected = [10, 9, 7, 5, 3, 1, 0]
    assert all(abs(s - e) <= 1 for s, e in zip(shared, expected)), shared
    assert shared == sorted(shared, reverse=True)


def test_asymmetric_displacement():
    g = TilingGroup(dims=(0, 1), intervals=(9, 9), count=5, displacement="asymmetric")
    offs = g.tiling_offsets()
    assert offs[1] == (0.2, 0.6) and offs[2] == (0.4, 0.2)
    even = TilingGroup(dims=(0, 1), intervals=(9, 9), count=5).tiling_offsets()
    assert even[1] == (0.2, 0.2)


def test_batch_equals_single():
    coder = _mc()
    xs = np.random.default_rng(1).uniform([-1.2, -0.07], [0.5, 0.07], (100, 2))
    batch = coder.tiles_batch(xs)
    for x, row in zip(xs, batch):
        np.testing.assert_array_equal(coder.tiles(x), row)


def test_hashing_bounded_and_collisions_counted():
    coder = TileCoder(load_experiment(ROOT / "config" / "acrobot.yaml", "hashed").agent.tiles)
    assert coder.size == 4096
    xs = np.random.default_rng(2).uniform(coder.config.low, coder.config.high, (500, 4))
    f = coder.tiles_batch(xs)
    assert f.min() >= 0 and f.max() < 4096
    rep = coder.collisions()
    assert rep.exact and rep.tiles == 18648 and rep.table_size == 4096
    # 18,648 tiles into 4,096 entries: at least 18,648 - 4,096 must share.
    assert rep.colliding_tiles >= 18648 - 4096 and rep.used_entries <= 4096
    sample = coder.collisions(xs)
    assert not sample.exact and sample.tiles <= 500 * 48
    unhashed = _mc()
    assert unhashed.collisions().colliding_tiles == 0


@pytest.mark.slow  # processes started
def test_hash_is_identical_across_processes():
    code = (
        "import json, numpy as np\n"
        "from sutton_rl.core.config import TileCoderConfig, TilingGroup\n"
        "from sutton_rl.core.tiles import TileCoder\n"
        "c = TileCoder(TileCoderConfig(low=(0.0,)*6, high=(1.0,)*6,"
        " tilings=(TilingGroup(dims=tuple(range(6)), intervals=10, count=8),), hash_size=1000003))\n"
        "xs = np.random.default_rng(3).random((50, 6))\n"
        "print(json.dumps(c.tiles_batch(xs).tolist()))\n"
    )
    outs = []
    for seed in ("0", "12345"):
        env = {"PYTHONHASHSEED": seed, "PATH": "/usr/bin:/bin"}
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env,
                           timeout=120, check=True)
        outs.append(json.loads(r.stdout))
    assert outs[0] == outs[1]
    # Memory is bounded by the table: 10^6 tiles per tiling, yet every index < table size.
    assert max(max(row) for row in outs[0]) < 1000003


def test_wrong_dimension_count_refused():
    coder = _mc()
    with pytest.raises(ValueError, match="2"):
        coder.tiles_batch(np.zeros((3, 3)))
