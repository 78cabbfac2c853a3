"""Config files load into the typed dataclasses; bad values are refused by name."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from sutton_rl.core.config import AgentConfig, ConfigError, TileCoderConfig, TilingGroup
from sutton_rl.experiment import experiment_from_dict, experiment_variants, load_experiment

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / "config").glob("*.yaml"))
TASK_FILES = [p for p in CONFIGS if p.stem in ("mountain_car", "puddle_world", "acrobot")]


def _raw(name: str) -> dict:
    return yaml.safe_load((ROOT / "config" / f"{name}.yaml").read_text())


_AGENT_ATTRS = {"alpha": "alpha", "lambda": "lam", "epsilon": "epsilon", "q0": "q0", "trace": "trace"}


@pytest.mark.parametrize("path", TASK_FILES, ids=lambda p: p.stem)
def test_every_task_file_and_variant_loads(path):
    """Every variant loads, and every value it sets is the value of the loaded experiment;
    what it does not set is the base file's."""
    exp = load_experiment(path)
    assert exp.task.name == path.stem
    raw = _raw(path.stem)
    variants = experiment_variants(path)
    assert variants == sorted(raw.get("variants") or {})
    for v in variants:
        got = load_experiment(path, v)
        over = raw["variants"][v]
        for key in ("trials", "runs", "seed"):
            assert getattr(got, key) == over.get(key, getattr(exp, key)), (v, key)
        agent = over.get("agent") or {}
        for key, attr in _AGENT_ATTRS.items():
            assert getattr(got.agent, attr) == agent.get(key, getattr(exp.agent, attr)), (v, key)
        tiles = agent.get("tiles") or {}
        if "tilings" in tiles:
            assert got.agent.tiles.n_tilings == sum(t.get("count", 1) for t in tiles["tilings"]), v
        else:
            assert got.agent.tiles.tilings == exp.agent.tiles.tilings, v
        assert got.agent.tiles.hash_size == tiles.get("hash_size", exp.agent.tiles.hash_size), v
        task = over.get("task") or {}
        assert got.task.max_steps == task.get("max_steps", exp.task.max_steps), v
        for key, value in (task.get("plant") or {}).items():
            assert got.task.plant[key] == value, (v, key)


def test_paper_settings():
    mc = load_experiment(ROOT / "config" / "mountain_car.yaml")
    assert (mc.agent.alpha, mc.agent.lam, mc.agent.epsilon, mc.agent.q0) == (0.5, 0.9, 0.0, 0.0)
    mc6 = load_experiment(ROOT / "config" / "mountain_car.yaml", "figure6")
    assert mc6.agent.q0 == -100.0 and mc6.agent.tiles.n_tilings == 5 and mc6.trials == 20
    pw = load_experiment(ROOT / "config" / "puddle_world.yaml", "figure3")
    assert (pw.agent.alpha, pw.agent.lam, pw.agent.epsilon, pw.agent.tiles.n_tilings) == (0.5, 0.9, 0.1, 5)
    assert load_experiment(ROOT / "config" / "puddle_world.yaml", "figure6").agent.q0 == -20.0
    ac = load_experiment(ROOT / "config" / "acrobot.yaml")
    assert (ac.agent.alpha, ac.agent.tiles.n_tilings, ac.agent.tiles.n_tiles, ac.trials) == (0.2, 48, 18648, 400)


@pytest.mark.parametrize(
    "patch, field, allowed",
    [
        ({"agent": {"lambda": 1.5}}, "agent.lambda", r"\[0, 1\]"),
        ({"agent": {"lambda": -0.1}}, "agent.lambda", r"\[0, 1\]"),
        ({"agent": {"alpha": 0.0}}, "agent.alpha", "> 0"),
        ({"agent": {"alpha": -1}}, "agent.alpha", "> 0"),
        ({"agent": {"epsilon": 2}}, "agent.epsilon", r"\[0, 1\]"),
        ({"agent": {"trace": "dutch"}}, "agent.trace", "accumulate"),
        ({"task": {"name": "cartpole"}}, "task.name", "mountain_car"),
        ({"task": {"max_steps": 0}}, "task.max_steps", r"in \[1, 1000000000\]"),
        ({"agent": {"tiles": {"tilings": [{"dims": [0, 2], "intervals": 9, "count": 10}]}}},
         r"tilings\[\]\.dims", "dimensions 0..1"),
        ({"agent": {"tiles": {"low": [-1.2, -0.07, 0.0]}}}, "tiles.low", "2 numbers, one per observation dimension"),
        ({"agent": {"tiles": {"high": [0.5]}}}, "tiles.high", "2 numbers"),
        ({"agent": {"tiles": {"tilings": [{"dims": [0, 1], "intervals": [9], "count": 10}]}}},
         r"tilings\[\]\.intervals", "one integer per dimension"),
        ({"agent": {"tiles": {"tilings": [{"dims": [0, 1], "intervals": 1, "count": 10}]}}},
         r"tilings\[\]\.intervals", ">= 2"),
        ({"agent": {"tiles": {"hash_size": 0}}}, "tiles.hash_size", ">= 1"),
        ({"agent": {"beta": 0.9}}, "agent.beta", "unknown key"),
        ({"trials": 0}, "trials", ">= 1"),
        ({"task": {"plant": {"goal": 0.6}}}, "task.plant.goal", "keys are"),
    ],
)
def test_bad_values_refused_with_field_and_allowed(patch, field, allowed):
    data = _raw("mountain_car")
    for k, v in patch.items():
        if isinstance(v, dict) and isinstance(data.get(k), dict):
            for k2, v2 in v.items():
                if isinstance(v2, dict) and isinstance(data[k].get(k2), dict):
                    data[k][k2].update(v2)
                else:
                    data[k][k2] = v2
        else:
            data[k] = v
    with pytest.raises(ConfigError) as ei:
        experiment_from_dict(data)
    msg = str(ei.value)
    assert re.search(field, msg), msg
    assert re.search(allowed, msg), msg


def test_unknown_variant_and_offsets_validation():
    with pytest.raises(ConfigError, match="figure6"):
        load_experiment(ROOT / "config" / "mountain_car.yaml", "figure9")
    with pytest.raises(ConfigError, match="offsets"):
        TilingGroup(dims=(0,), intervals=(3,), count=2, offsets=((0.0,), (1.5,)))
    g = TilingGroup(dims=(0,), intervals=(3,), count=2, offsets=((0.0,), (0.3,)))
    assert g.tiling_offsets() == [(0.0,), (0.3,)]


def test_dataclasses_are_frozen():
    cfg = AgentConfig(tiles=TileCoderConfig((0.0,), (1.0,), (TilingGroup((0,), (3,)),)))
    with pytest.raises(AttributeError):
        cfg.alpha = 1.0  # type: ignore[misc]


def test_to_dict_round_trips_every_config_file() -> None:
    import glob
    import os

    from sutton_rl.experiment import experiment_from_dict, experiment_to_dict, experiment_variants, load_experiment

    config_dir = os.path.join(str(ROOT), "config")
    paths = [p for p in sorted(glob.glob(os.path.join(config_dir, "*.yaml"))) if not os.path.basename(p).startswith("sweep")]
    assert paths
    for path in paths:
        for variant in [None, *experiment_variants(path)]:
            exp = load_experiment(path, variant)
            assert experiment_from_dict(experiment_to_dict(exp)) == exp, (path, variant)


def test_a_table_too_big_for_memory_is_refused_before_allocating():
    """3000 x 3000 intervals x 1000 tilings: refused in one line with the sizes, nothing allocated."""
    from sutton_rl.core.kernel import AgentMemory, check_table_memory
    from sutton_rl.core.rng import stream_states
    from sutton_rl.experiment import agent_for_task

    agent = agent_for_task({"tiles": {"tilings": [{"dims": [0, 1], "intervals": 3000, "count": 1000}]}},
                           "mountain_car")
    with pytest.raises(ConfigError, match=r"agent.tiles = 9000000000 tiles x 3 actions .* GiB.*hash_size") as exc:
        AgentMemory(agent, 3, stream_states(0))
    assert "\n" not in str(exc.value)
    assert check_table_memory(100, 3) == 100 * 3 * 33


def test_a_bound_of_the_wrong_length_is_blamed_on_itself():
    from sutton_rl.experiment import agent_for_task

    with pytest.raises(ConfigError, match=r"^tiles.low = \[-1.2\] is invalid: 2 numbers"):
        agent_for_task({"tiles": {"low": [-1.2], "tilings": [{"dims": [0, 1], "intervals": 9}]}}, "mountain_car")
