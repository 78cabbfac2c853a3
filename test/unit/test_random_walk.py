"""The 21-state random walk (Figure 7, upper right): plant, true values, TD(λ), the rms_error measure."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest

from sutton_rl.core.config import ConfigError
from sutton_rl.core.prediction import rms_error_of_weights
from sutton_rl.core.rng import STREAM_NOISE
from sutton_rl.core.tiles import TileCoder
from sutton_rl.experiment import load_experiment
from sutton_rl.learner import Learner, learner_config, parameter_defaults
from sutton_rl.mcap.metadata import metadata_for_experiment
from sutton_rl.mcap.reader import load_logs
from sutton_rl.mcap.recording import Recording
from sutton_rl.results.curves import collect_runs, sweep_table
from sutton_rl.results.model import best_alphas, summarise
from sutton_rl.runner import run
from sutton_rl.sweep.execute import execute
from sutton_rl.sweep.fast import FastBackend
from sutton_rl.sweep.journal import Journal
from sutton_rl.sweep.plan import RunOutcome, plan
from sutton_rl.sweep.spec import sweep_from_dict
from sutton_rl_env.random_walk import N_STATES, RandomWalk, RandomWalkConfig, true_values
from sutton_rl_env.registry import PLANTS

CONFIG = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "config")


def _exp(**agent):
    exp = load_experiment(f"{CONFIG}/random_walk.yaml")
    return dataclasses.replace(exp, agent=dataclasses.replace(exp.agent, **agent)) if agent else exp


def test_plant_walks_from_the_centre_to_either_end():
    env = RandomWalk()
    ends, lengths = [], []
    obs, _ = env.reset(seed=3)
    for k in range(3000):
        if k:
            obs, _ = env.reset()
        assert obs.tolist() == [11.0]
        x, steps = 11.0, 0
        while True:
            before = env._rng[STREAM_NOISE]
            obs, r, term, trunc, _ = env.step(0)
            assert env._rng[STREAM_NOISE] != before  # one uniform per step
            steps += 1
            assert abs(obs[0] - x) == 1.0 and not trunc
            x = obs[0]
            if term:
                assert x in (0.0, 22.0) and r == (1.0 if x == 22.0 else 0.0)
                break
            assert r == 0.0 and 1 <= x <= 21
        ends.append(x == 22.0)
        lengths.append(steps)
    # A fair walk from 11 of 21: half end on the right, 11 * 11 = 121 steps on average.
    assert abs(np.mean(ends) - 0.5) < 0.03
    assert abs(np.mean(lengths) - 121) < 8


def test_true_values_solve_the_bellman_equation():
    for cfg in (RandomWalkConfig(), RandomWalkConfig(left_reward=-1.0, right_reward=1.0)):
        states, v = true_values(cfg)
        assert states[:, 0].tolist() == list(range(1, N_STATES + 1))
        # V(i) = E[r + V(next)] with V(terminal) = 0: solve it directly.
        n = N_STATES
        a = np.eye(n)
        b = np.zeros(n)
        for i in range(n):
            for j, p in ((i - 1, 0.5), (i + 1, 0.5)):
                if j < 0:
                    b[i] += p * cfg.left_reward
                elif j >= n:
                    b[i] += p * cfg.right_reward
                else:
                    a[i, j] -= p
        np.testing.assert_allclose(np.linalg.solve(a, b), v, rtol=0, atol=1e-12)
    assert true_values()[1][10] == 0.5  # the centre: even odds


def test_one_tile_per_state():
    coder = TileCoder(_exp().agent.tiles)
    assert coder.n_tilings == 1
    tiles = [int(coder.tiles(np.array([float(i)]))[0]) for i in range(0, 23)]
    assert tiles == list(range(23))


@pytest.mark.parametrize("trace", ["accumulate", "replace"])
def test_td_lambda_values_converge_to_the_true_values(trace):
    exp = _exp(alpha=0.01, lam=0.8, trace=trace)
    res = run(exp.task, exp.agent, 1500, list(range(8)), return_weights=True)
    assert res.errors.shape == (8, 1500) and np.isfinite(res.errors).all()
    early, late = res.errors[:, :10].mean(), res.errors[:, -50:].mean()
    assert early > 0.3 and late < 0.06  # from about 0.57 (all values 0) to close to the truth
    states, v = true_values()
    est = res.weights[:, 1:22, 0]  # tile i is state i
    assert np.abs(est.mean(axis=0) - v).max() < 0.04
    # The runner's error after the last trial is the error of its final weights.
    coder = TileCoder(exp.agent.tiles)
    for i in range(8):
        assert res.errors[i, -1] == pytest.approx(rms_error_of_weights(res.weights[i], coder, states, v), abs=1e-12)


def test_runner_errors_equal_the_learner_nodes():
    """Node parity on the prediction task: same steps, and the weights give the same errors."""
    exp = _exp(alpha=0.3, lam=0.9, trace="replace")
    values = parameter_defaults(exp)
    values.update(seed=9, trials=6)
    cfg = learner_config(values)
    learner = Learner(cfg)
    env = RandomWalk()
    states, v = true_values()
    coder = TileCoder(cfg.agent.tiles)
    errors = []
    for k in range(6):
        obs, _ = env.reset(seed=9 if k == 0 else None)
        learner.begin(k)
        learner.offer_state(np.array([k, 0, 0, -1, *obs]))
        d = learner.decide()
        assert d.action == 0  # the only action
        learner.learn()
        step = 0
        while True:
            obs, r, term, _, _ = env.step(0)
            step += 1
            learner.offer_reward(np.array([k, step, r]))
            learner.offer_state(np.array([k, step, 1 if term else 0, 0, *obs]))
            learner.decide()
            rec = learner.learn()
            if rec is not None:
                break
        errors.append(rms_error_of_weights(learner.weights(), coder, states, v))
    res = run(cfg.task, cfg.agent, 6, [9], return_weights=True)
    np.testing.assert_array_equal(learner.weights(), res.weights[0])
    np.testing.assert_allclose(res.errors[0], errors, rtol=0, atol=1e-12)
    assert len(set(np.round(errors, 9))) == 6  # the error changes from trial to trial


def test_control_tasks_have_no_errors():
    exp = load_experiment(f"{CONFIG}/mountain_car.yaml", "figure6")
    assert run(exp.task, exp.agent, 2, [1]).errors is None
    assert PLANTS["mountain_car"].true_values is None and PLANTS["random_walk"].true_values is true_values


def test_recording_holds_the_errors_through_the_snapshots(tmp_path):
    """Records of a prediction task: action 0 on every row but the last; analyze recomputes the errors."""
    exp = _exp(alpha=0.2, lam=0.9, trace="replace")
    seeds = [11, 12]
    plain = run(exp.task, exp.agent, 5, seeds)
    meta = metadata_for_experiment(exp, mode="inprocess", label="rw")
    with Recording(tmp_path, "rw", meta) as rec:
        recorded = run(exp.task, exp.agent, 5, seeds, recorder=rec, snapshot_every=1)
    np.testing.assert_array_equal(plain.errors, recorded.errors)
    np.testing.assert_array_equal(plain.steps, recorded.steps)
    logs = load_logs([tmp_path])
    traj = logs[0].trajectory("", 0, 0)
    assert (traj[:-1, 1] == 0).all() and traj[-1, 1] == -1 and traj[-1, 0] in (0.0, 22.0)
    runs = collect_runs(logs)
    for r in runs:
        np.testing.assert_allclose(r.errors, plain.errors[r.run], rtol=0, atol=1e-12)
    row = sweep_table(logs)[0]
    assert row.metric == "rms_error" and row.first_n == 5
    assert row.mean == pytest.approx(plain.errors.mean(axis=1).mean(), abs=1e-12)


def _sweep(tmp_path, **over):
    data = {
        "name": "rw", "tasks": [{"experiment": f"{CONFIG}/random_walk.yaml", "measure": "rms_error"}],
        "traces": ["accumulate", "replace"], "lambdas": [0.0, 0.9], "alphas": [0.1, 0.4, 1.0],
        "runs": 6, "trials": 5, "first_n": 5, "max_steps": 10000, "seed": 3, "record": False, **over,
    }
    return sweep_from_dict(data, tmp_path)


def test_sweep_measures_the_rms_error_and_journals_it(tmp_path):
    sweep = _sweep(tmp_path)
    with Journal(tmp_path / "out", sweep.name) as j, FastBackend(threads=1) as fb:
        done = execute(sweep, fb, j)
    results = summarise(plan(sweep), done.outcomes, sweep.runs)
    for c, r in zip(plan(sweep), results):
        got = run(c.exp.task, c.exp.agent, 5, list(c.seeds))
        assert r.mean == pytest.approx(got.errors[:, :5].mean(axis=1).mean(), abs=1e-12) or (
            r.status == "diverged")
        assert r.capped == 0
    best = best_alphas(results)
    assert {b.lam for b in best} == {0.0, 0.9} and all(b.alpha is not None for b in best)
    # The journal carries the errors; a resumed sweep reads them back.
    lines = (tmp_path / "out" / "journal.jsonl").read_text().splitlines()[1:]
    d = json.loads(lines[0])
    assert len(d["errors"]) == 5
    o = RunOutcome.from_json(lines[0])
    np.testing.assert_array_equal(o.errors, [np.nan if e is None else e for e in d["errors"]])
    assert RunOutcome.from_json(o.to_json()).to_json() == o.to_json()


def test_rms_error_refused_for_a_control_task(tmp_path):
    with pytest.raises(ConfigError, match="rms_error needs a prediction task"):
        sweep_from_dict({"name": "x", "tasks": [{"experiment": f"{CONFIG}/mountain_car.yaml", "measure": "rms_error"}],
                         "traces": ["replace"], "lambdas": [0.9], "alphas": [0.5], "runs": 1, "max_steps": 100},
                        tmp_path)


def test_shipped_sweep_file_loads():
    from sutton_rl.sweep.spec import load_sweep

    s = load_sweep(f"{CONFIG}/sweep_figure7_random_walk.yaml")
    assert s.tasks[0].measure == "rms_error" and s.tasks[0].first_n == 10 and s.runs == 100


@pytest.mark.slow  # four sweeps' figures drawn: ~3 s
def test_figure7_has_the_papers_four_panels(tmp_path):
    """``sutton-rl analyze --results`` over four sweeps' results draws Figure 7 as the paper's 2 x 2 grid."""
    from matplotlib.image import imread

    from sutton_rl.apps.analyze import main as analyze
    from sutton_rl.results.model import CellResult, write_results

    sweep = _sweep(tmp_path)
    dirs = []
    for k, task in enumerate(("cart_pole", "puddle_world", "random_walk", "mountain_car")):
        cells = [CellResult(f"{task}/{tr}/{lam}/{a}", task, tr, lam, a, "steps", 5, 4, 100.0 + k + 50 * (lam - 0.5) ** 2
                            + (a - 0.5) ** 2 + (tr == "accumulate"), 1.0, 0, 0, 20, 0, 20)
                 for tr in ("accumulate", "replace") for lam in (0.0, 0.5, 1.0) for a in (0.25, 0.5, 1.0)]
        d = tmp_path / task
        write_results(d, sweep, cells, best_alphas(cells))
        dirs.append(str(d))
    out = tmp_path / "fig"
    assert analyze(["--results", *dirs, "--figures", "best_alpha", "--out", str(out)]) == 0
    rows = (out / "best_alpha.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 * 2 * 3 and all(",0.5," in r for r in rows[1:])  # best α 0.5 everywhere
    h, w = imread(out / "best_alpha.png").shape[:2]
    assert h > w  # two rows of two panels (each over its best-α strip), not four side by side
    svg = (out / "best_alpha.svg").read_text()
    order = [svg.index(t) for t in ("Mountain car", "Random walk", "Puddle world", "Cart and pole")]
    assert order == sorted(order)  # the paper's order
    assert analyze(["--results", str(tmp_path / "nowhere"), "--out", str(out)]) == 1
