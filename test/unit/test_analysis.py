"""Offline analysis: reading logs (sutton_rl.mcap.reader), recovering unclosed ones, refusing other contract
versions, the figures' numbers (sutton_rl.results.curves / plots) and ``sutton-rl analyze`` (sutton_rl.apps.analyze).

The logs are written by test/support/mcap_fixture.py (an independent writer from docs/RECORDING.md)
from real runner results, and every number the analysis reports is checked against the
RunResult it came from.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import sys
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "support"))
import mcap_fixture as fx  # noqa: E402

from sutton_rl import contract  # noqa: E402
from sutton_rl.apps import analyze  # noqa: E402
from sutton_rl.core import records  # noqa: E402
from sutton_rl.experiment import load_experiment  # noqa: E402
from sutton_rl.mcap import reader as R  # noqa: E402
from sutton_rl.results import curves as C  # noqa: E402
from sutton_rl.results import plots as P  # noqa: E402
from sutton_rl.results.model import BestAlpha, best_alphas  # noqa: E402
from sutton_rl.runner import RunResult, run  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
TRACES, LAMS, ALPHAS = ("accumulate", "replace"), (0.0, 0.9), (0.3, 0.9)
RUNS, EPISODES = 3, 10


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _slice(res: RunResult, idx: list[int]) -> RunResult:
    return RunResult(tuple(res.seeds[i] for i in idx), res.steps[idx], res.returns[idx], res.ended[idx],
                     None if res.weights is None else res.weights[idx])


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """A small mountain car sweep (2 traces × 2 λ × 2 α × 3 runs × 10 trials), one file per cell."""
    exp = load_experiment(ROOT / "config" / "mountain_car.yaml", "figure6")
    task = replace(exp.task, max_steps=1000)
    cells = [(t, lam, a) for t in TRACES for lam in LAMS for a in ALPHAS]
    agents = [replace(exp.agent, trace=t, lam=lam, alpha=a) for (t, lam, a) in cells for _ in range(RUNS)]
    seeds = exp.run_seeds()[:RUNS] * len(cells)
    res = run(task, agents, EPISODES, seeds, return_weights=True)
    d = tmp_path_factory.mktemp("sweep")
    (d / "sub").mkdir()
    results, writers = {}, {}
    for k, cell in enumerate(cells):
        r = _slice(res, list(range(k * RUNS, (k + 1) * RUNS)))
        results[cell] = r
        where = d / "sub" if k % 2 else d  # directories are searched recursively
        writers[cell] = fx.write_result(where / f"mc_{cell[0]}_{cell[1]}_{cell[2]}.mcap", task,
                                        agents[k * RUNS], r, seed=exp.seed)
    return {"dir": d, "results": results, "writers": writers, "task": task, "agent": agents[0]}


def _cell(g: C.GroupKey) -> tuple[str, float, float]:
    return (g.trace, g.lam, g.alpha)


# ----------------------------------------------------------------------------- reading


def test_load_logs_gives_back_the_run_results(sweep):
    logs = R.load_logs([sweep["dir"]])
    assert len(logs) == 8
    for log in logs:
        a = log.agent()
        res = sweep["results"][(a["trace"], a["lambda"], a["alpha"])]
        assert log.closed and log.truncated is None and log.recovery is None and not log.notes
        assert log.task == "mountain_car" and log.meta["trials"] == EPISODES and log.max_steps() == 1000
        assert log.meta["run_seeds"] == list(res.seeds)
        assert sorted(log.trials) == [("", i) for i in range(RUNS)]
        for i in range(RUNS):
            t = log.trials[("", i)]
            np.testing.assert_array_equal(t.trial, np.arange(EPISODES))
            np.testing.assert_array_equal(t.steps, res.steps[i])
            np.testing.assert_array_equal(t.returns, res.returns[i])
            np.testing.assert_array_equal(t.end, res.ended[i])
            snap = log.last_weights(run=i)
            assert snap.trial == EPISODES
            np.testing.assert_array_equal(snap.weights, res.weights[i])


def test_trajectories_read_on_demand(tmp_path):
    exp = load_experiment(ROOT / "config" / "mountain_car.yaml")
    spec_env = __import__("sutton_rl_env.registry", fromlist=["PLANTS"]).PLANTS["mountain_car"].plant_cls
    env = spec_env(exp.task.plant_config(), max_steps=40)
    w = fx.FixtureWriter(tmp_path / "traj.mcap", fx.metadata_fields(exp.task, exp.agent, 3, 5, [5], "traj"))
    written = []
    obs, _ = env.reset(seed=5)
    for k in range(3):
        if k:
            obs, _ = env.reset()
        buf = records.TrajectoryBuffer(2, capacity=4)
        buf.start(obs)
        ret = 0.0
        while True:
            obs, r, term, trunc, _ = env.step(k % 3)
            buf.step(k % 3, obs, r)
            ret += r
            if term or trunc:
                break
        rows = buf.array()
        written.append(rows)
        w.write_trial(0, k, buf.steps, ret, records.GOAL if term else records.TRUNCATED, rows)
    w.abandon()  # an unclosed file: trajectories must still be found
    log = R.load_log(tmp_path / "traj.mcap")
    assert not log.closed and log.n_trials == 3
    assert log.trajectory_keys() == [("", 0, k) for k in range(3)]
    for k in range(3):
        got = log.trajectory("", 0, k)
        np.testing.assert_array_equal(got, written[k])
        assert got.shape[0] == log.trials[("", 0)].steps[k] + 1
    with pytest.raises(KeyError, match="no trajectory"):
        log.trajectory("", 1, 0)


# ----------------------------------------------------------------------------- unclosed and bad files


def test_unclosed_file_recovers_every_trial(sweep, tmp_path):
    res = sweep["results"][("replace", 0.9, 0.9)]
    fx.write_result(tmp_path / "killed.mcap", sweep["task"], sweep["agent"], res, finish=False)
    log = R.load_log(tmp_path / "killed.mcap")
    assert not log.closed and log.truncated is None
    assert log.n_trials == RUNS * EPISODES and len(log.weights) == RUNS
    assert log.recovery.startswith(f"recovered {RUNS * EPISODES} complete trials ({RUNS} runs, 3 weight snapshots) "
                                   "from an unclosed file")
    assert "ends at a record boundary" in log.recovery


@pytest.mark.parametrize("where", ["mid_chunk", "mid_length"])
def test_truncated_file_recovers_the_complete_trials(sweep, tmp_path, where):
    res = sweep["results"][("accumulate", 0.0, 0.3)]
    w = fx.write_result(tmp_path / "full.mcap", sweep["task"], sweep["agent"], res)
    data = (tmp_path / "full.mcap").read_bytes()
    ends = w.trial_ends
    # Cut inside run 1's 4th trial (trials of run 0, its weight chunk, and 3 trials of run 1 survive).
    cut = (ends[EPISODES + 2] + ends[EPISODES + 3]) // 2 if where == "mid_chunk" else ends[EPISODES + 2] + 4
    (tmp_path / "cut.mcap").write_bytes(data[:cut])
    log = R.load_log(tmp_path / "cut.mcap")
    assert not log.closed and log.truncated is not None
    assert log.n_trials == EPISODES + 3
    np.testing.assert_array_equal(log.trials[("", 1)].steps, res.steps[1, :3])
    assert len(log.weights) == 1
    assert log.recovery.startswith(f"recovered {EPISODES + 3} complete trials (2 runs, 1 weight snapshot) from an "
                                   "unclosed file")
    assert "the last record was truncated" in log.recovery
    # The sweep leaves the incomplete run out (and says so) instead of averaging fewer trials.
    row = C.sweep_table([log], first_n=5)[0]
    assert row.runs == 1 and row.incomplete_runs == 1
    assert row.mean == pytest.approx(res.steps[0, :5].mean())


def test_bad_logs_raise_log_error(sweep, tmp_path):
    good = next(sweep["dir"].glob("*.mcap")).read_bytes()
    cases = {
        "text.mcap": (b"hello, this is not mcap\n" * 4, "not an MCAP file"),
        "magic.mcap": (good[:5], "truncated inside the MCAP magic"),
        "header.mcap": (good[:20], "truncated inside the MCAP header"),
        "empty.mcap": (b"", "MCAP"),
    }
    for name, (data, _) in cases.items():
        (tmp_path / name).write_bytes(data)
    with open(tmp_path / "foreign.mcap", "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="someone else")
        sid = w.register_schema("std_msgs/msg/Float64MultiArray", "ros2msg", b"float64[] data")
        cid = w.register_channel("/trial_summary", "cdr", sid)
        w.add_message(cid, log_time=1, data=fx.encode(np.zeros(5)), publish_time=1)
        w.finish()
    cases["foreign.mcap"] = (None, "no 'sutton_rl' metadata record: not a sutton_rl recording")
    with open(tmp_path / "badjson.mcap", "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="x")
        w.add_metadata("sutton_rl", {"format": "sutton_rl-recording/1", "contract_version": str(contract.CONTRACT_VERSION),
                                     "task": "mountain_car", "agent": "{oops"})
        w.finish()
    cases["badjson.mcap"] = (None, "key 'agent' is not valid JSON")
    for name, (_, message) in cases.items():
        with pytest.raises(R.LogError, match=message) as info:
            R.load_log(tmp_path / name)
        assert info.value.path == tmp_path / name and str(tmp_path / name) in str(info.value)
    (tmp_path / "nothing_here").mkdir()
    errors: list[R.LogError] = []
    logs = R.load_logs([tmp_path / "nothing_here", tmp_path / "missing.mcap", tmp_path / "text.mcap"], errors)
    assert logs == [] and [e.problem for e in errors] == ["a directory with no .mcap files", "no such file",
                                                          "not an MCAP file (the first bytes are not the MCAP magic)"]
    with pytest.raises(R.LogError, match="no such file"):
        R.load_logs([tmp_path / "missing.mcap"])


# ----------------------------------------------------------------------------- the numbers behind the figures


def test_learning_curve_numbers_equal_the_run_results(sweep, tmp_path):
    data = C.learning_curves(R.load_logs([sweep["dir"]]))
    assert [cs.task for cs in data] == ["mountain_car"] and len(data[0].curves) == 8
    for c in data[0].curves:
        res = sweep["results"][_cell(c.group)]
        means = res.steps.mean(axis=1)
        typical = int(np.argmin(np.abs(means - np.median(means))))
        assert c.typical_run == typical
        np.testing.assert_array_equal(c.typical, res.steps[typical])
    paths = P.plot_learning_curves(data, tmp_path, log_y=True)
    assert {p.suffix for p in paths} == {".csv", ".png", ".svg"}
    rows = _read_csv(tmp_path / "learning_curves_mountain_car.csv")
    assert len(rows) == 8 * EPISODES
    for row in rows:
        res = sweep["results"][(row["trace"], float(row["lambda"]), float(row["alpha"]))]
        k = int(row["trial"]) - 1
        col = res.steps[:, k].astype(float)
        assert float(row["mean_steps"]) == pytest.approx(col.mean())
        assert float(row["se"]) == pytest.approx(col.std(ddof=1) / np.sqrt(RUNS))
        assert float(row["median"]) == pytest.approx(np.median(col))
        assert int(row["runs"]) == RUNS
        assert int(row["truncated_runs"]) == int((res.ended[:, k] == records.TRUNCATED).sum())


@pytest.mark.parametrize("first_n", [None, 4])
def test_sweep_and_best_alpha_equal_the_run_results(sweep, tmp_path, first_n):
    logs = R.load_logs([sweep["dir"]])
    table = C.sweep_table(logs, first_n)
    n = first_n or EPISODES  # the default (20 for mountain car) is capped at the 10 trials recorded
    assert len(table) == 8
    expected = {}
    for row in table:
        res = sweep["results"][_cell(row.group)]
        per_run = res.steps[:, :n].mean(axis=1)
        expected[_cell(row.group)] = per_run.mean()
        assert row.first_n == n and row.runs == RUNS and row.metric == "steps"
        assert row.mean == pytest.approx(per_run.mean())
        assert row.se == pytest.approx(per_run.std(ddof=1) / np.sqrt(RUNS))
        assert row.capped == int((res.ended[:, :n] == records.TRUNCATED).sum())
        assert row.aborted == 0 and row.trials == RUNS * n and row.max_steps == 1000
    assert sum(r.capped for r in table) > 0  # the cap of 1000 steps is hit in this sweep
    written = P.plot_sweep(table, tmp_path)
    csv_rows = _read_csv(tmp_path / "sweep_mountain_car.csv")
    for r in csv_rows:
        cell = (r["trace"], float(r["lambda"]), float(r["alpha"]))
        assert float(r["mean"]) == pytest.approx(expected[cell])
        assert int(r["capped_trials"]) == int((sweep["results"][cell].ended[:, :n] == records.TRUNCATED).sum())
    best = C.best_alpha(table)
    assert len(best) == 4
    for b in best:
        means = {a: expected[(b.trace, b.lam, a)] for a in ALPHAS}
        assert b.alpha == min(means, key=means.get)
        assert b.mean == pytest.approx(min(means.values())) and b.n_alphas == len(ALPHAS)
        assert b.at_edge  # two α values: the best is always one of the ends
    # The sweep's one rule, on the same cells: the figures and results.csv cannot disagree.
    assert best == best_alphas([r.result() for r in sorted(table, key=lambda r: r.group)])
    written += P.plot_best_alpha(best, tmp_path, table)
    csv_best = _read_csv(tmp_path / "best_alpha.csv")
    assert list(csv_best[0]) == [f.name for f in dataclasses.fields(BestAlpha)]  # the sweep's best_alpha.csv columns
    assert float(csv_best[0]["alpha"]) == best[0].alpha and csv_best[0]["at_edge"] == "True"
    assert all(p.exists() for p in written)


def test_aborted_and_capped_trials_are_counted(sweep, tmp_path):
    meta = fx.metadata_fields(sweep["task"], sweep["agent"], 4, 1, [1, 2], "manual")
    w = fx.FixtureWriter(tmp_path / "manual.mcap", meta)
    trials = {0: [(100, 1), (300, 3), (1000, 2), (200, 1)], 1: [(150, 1), (250, 1), (350, 1), (50, 1)]}
    for r, rows in trials.items():
        for k, (steps, end) in enumerate(rows):
            w.write_trial(r, k, steps, -float(steps), end)
    w.finish()
    row = C.sweep_table([R.load_log(tmp_path / "manual.mcap")], first_n=4)[0]
    run0 = np.mean([100, 1000, 200])  # the aborted trial is left out, the capped one counts at the cap
    run1 = np.mean([150, 250, 350, 50])
    assert row.aborted == 1 and row.capped == 1 and row.trials == 7 and row.runs == 2
    assert row.mean == pytest.approx((run0 + run1) / 2)
    text = C.summarize([R.load_log(tmp_path / "manual.mcap")], first_n=4)
    assert "1 capped trials counted at the cap, 1 aborted trials left out" in text
    assert "ended: goal 6, truncated 1, aborted 1" in text


def test_rotated_parts_of_one_run_are_merged(sweep, tmp_path):
    res = sweep["results"][("replace", 0.0, 0.9)]
    meta = fx.metadata_fields(sweep["task"], sweep["agent"], EPISODES, 7, res.seeds, "cell")
    for part, ks in (("a", range(0, 6)), ("b", range(6, EPISODES))):
        with fx.FixtureWriter(tmp_path / f"cell.{part}.mcap", meta) as w:
            for k in ks:
                w.write_trial(0, k, int(res.steps[0, k]), float(res.returns[0, k]), int(res.ended[0, k]))
    runs = C.collect_runs(R.load_logs([tmp_path]))
    assert len(runs) == 1 and len(runs[0].sources) == 2
    np.testing.assert_array_equal(runs[0].trials.steps, res.steps[0])


def test_puddle_world_uses_cost(tmp_path):
    exp = load_experiment(ROOT / "config" / "puddle_world.yaml", "figure6")
    res = run(exp.task, exp.agent, 5, [11, 12])
    fx.write_result(tmp_path / "pw.mcap", exp.task, exp.agent, res)
    (row,) = C.sweep_table(R.load_logs([tmp_path]))
    assert row.metric == "cost" and row.first_n == 5
    assert row.mean == pytest.approx((-res.returns).mean())
    (cs,) = C.learning_curves(R.load_logs([tmp_path]))
    np.testing.assert_allclose(cs.curves[0].stats["mean"], (-res.returns).mean(axis=0))


# ----------------------------------------------------------------------------- value surfaces


def test_value_surface_matches_the_kernels_q(sweep, tmp_path):
    from sutton_rl.core.kernel import AgentMemory, q_values
    from sutton_rl.core.rng import stream_states
    from sutton_rl.experiment import agent_for_task

    log = next(lg for lg in R.load_logs([sweep["dir"]]) if lg.agent()["trace"] == "replace"
               and lg.agent()["lambda"] == 0.9 and lg.agent()["alpha"] == 0.9)
    surf = C.value_surface(log, run=1, grid=12)
    assert surf.run == 1 and surf.trial == EPISODES and surf.cost.shape == (12, 12)
    assert surf.xs[0] == -1.2 and surf.xs[-1] == 0.5 and surf.ys[0] == -0.07 and surf.ys[-1] == 0.07
    mem = AgentMemory(agent_for_task(log.agent(), "mountain_car"), 3, stream_states(0))
    mem.set_weights(sweep["results"][("replace", 0.9, 0.9)].weights[1])
    out = np.zeros(3)
    for i, j in [(0, 0), (5, 7), (11, 11), (3, 10)]:
        x = np.array([surf.xs[j], surf.ys[i]])
        q_values(mem.tab, mem.fs, mem.prm, mem.coder.tiles(x), 3, out)
        assert surf.cost[i, j] == pytest.approx(-out.max(), abs=1e-9)
    # Q0 = -100: a state no trial has visited still costs 100 to the learner.
    assert np.isclose(surf.cost, 100.0).any()
    paths = P.plot_value_surface(surf, tmp_path)
    assert sorted(p.suffix for p in paths) == [".csv", ".png", ".svg"]
    assert len(_read_csv(paths[0])) == 144
    with pytest.raises(R.LogError, match="no weight snapshot for run 9"):
        C.value_surface(log, run=9)


def test_acrobot_value_is_a_slice_at_zero_velocity(tmp_path):
    exp = load_experiment(ROOT / "config" / "acrobot.yaml")
    task = replace(exp.task, max_steps=30)
    res = run(task, exp.agent, 2, [3], return_weights=True)
    fx.write_result(tmp_path / "ac.mcap", task, exp.agent, res)
    surf = C.value_surface(R.load_log(tmp_path / "ac.mcap"), grid=8)
    assert surf.names == ("θ1 (rad)", "θ2 (rad)") and surf.fixed == {"θ1 velocity": 0.0, "θ2 velocity": 0.0}
    assert surf.xs[0] == pytest.approx(-np.pi) and np.isfinite(surf.cost).all()


# ----------------------------------------------------------------------------- CLI


def _valid_png(p: Path) -> bool:
    from matplotlib.image import imread

    return p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and imread(p).ndim == 3


@pytest.mark.slow  # every figure drawn: ~9 s
def test_cli_writes_every_figure(sweep, tmp_path, capsys):
    out = tmp_path / "out"
    (tmp_path / "junk.mcap").write_bytes(b"junk")
    rc = analyze.main([str(sweep["dir"]), str(tmp_path / "junk.mcap"), "--out", str(out), "--first", "5", "--grid", "10"])
    assert rc == 0
    cap = capsys.readouterr()
    assert "junk.mcap: not an MCAP file" in cap.err
    pngs = sorted(out.glob("*.png"))
    stems = {p.stem for p in pngs}
    assert {"learning_curves_mountain_car", "sweep_mountain_car", "best_alpha"} <= stems
    # --max-surfaces (default 6): the cells with the lowest mean over the first 5 trials.
    means = {cell: r.steps[:, :5].mean() for cell, r in sweep["results"].items()}
    best6 = sorted(means, key=lambda c: (means[c], c))[:6]
    assert {s for s in stems if s.startswith("value_")} == {
        f"value_mountain_car_{t}_lambda{lam:g}_alpha{a:g}_run0" for t, lam, a in best6}
    for p in pngs:
        assert _valid_png(p), p
        svg = p.with_suffix(".svg")
        assert ET.parse(svg).getroot().tag.endswith("svg"), svg
        assert p.with_suffix(".csv").exists()
    summary = (out / "summary.txt").read_text()
    assert summary in cap.out
    assert summary.startswith("8 log file(s) read, 1 unreadable; 24 runs in 8 groups")
    assert "unreadable:" in summary and "mean steps over the first 5 trials" in summary
    assert "6 of 8 groups drawn" in summary


def test_cli_exit_codes(tmp_path, capsys):
    (tmp_path / "a.mcap").write_bytes(b"not mcap")
    assert analyze.main([str(tmp_path / "a.mcap"), str(tmp_path / "b.mcap"), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "a.mcap: not an MCAP file" in err and "b.mcap: no such file" in err and "no readable log" in err
    with pytest.raises(SystemExit) as info:
        analyze.main(["--help"])
    assert info.value.code == 0 and "--figures" in capsys.readouterr().out
    with pytest.raises(SystemExit) as info:
        analyze.main([str(tmp_path), "--out", str(tmp_path), "--figures", "curves,nope"])
    assert info.value.code == 2 and "comma-separated list" in capsys.readouterr().err


def test_selected_figures_only(sweep, tmp_path):
    rc = analyze.main([str(sweep["dir"]), "--out", str(tmp_path), "--figures", "sweep"])
    assert rc == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.txt", "sweep_mountain_car.csv",
                                                         "sweep_mountain_car.png", "sweep_mountain_car.svg"]


# ----------------------------------------------------------------------------- the project's own writer


def test_reads_what_the_runner_records(tmp_path):
    """sutton_rl.mcap.recording.Recording via runner.run(recorder=...): a mixed batch in one file."""
    from sutton_rl.mcap.metadata import experiment_metadata
    from sutton_rl.mcap.recording import Recording

    exp = load_experiment(ROOT / "config" / "mountain_car.yaml", "figure6")
    task = replace(exp.task, max_steps=1000)
    seeds = exp.run_seeds()[:2] * 2
    agents = [replace(exp.agent, alpha=a) for a in (0.3, 0.3, 0.9, 0.9)]
    meta = experiment_metadata(task, exp.agent, EPISODES, exp.seed, seeds, mode="inprocess", label="mixed")
    with Recording(tmp_path / "rec", "mixed", meta) as rec:
        res = run(task, agents, EPISODES, seeds, recorder=rec, snapshot_every=5, return_weights=True)
        # What a SIGKILL would leave: the file as it is before close().
        (path,) = rec.paths
        (tmp_path / "killed.mcap").write_bytes(path.read_bytes())
    (log,) = R.load_logs([tmp_path / "rec"])
    assert log.closed and not log.notes and sorted(log.run_meta) == [0, 1, 2, 3]
    for i in range(4):
        t = log.trials[("", i)]
        np.testing.assert_array_equal(t.steps, res.steps[i])
        np.testing.assert_array_equal(t.returns, res.returns[i])
        assert [s.trial for s in log.weights if s.run == i] == [5, EPISODES]
        np.testing.assert_array_equal(log.last_weights(run=i).weights, res.weights[i])
        rows = log.trajectory("", i, 3)
        assert rows.shape == (res.steps[i, 3] + 1, 4) and rows[-1, 2] == -1
        assert rows[:, 3].sum() == pytest.approx(res.returns[i, 3])
    # The per-run agent records split the file into its two α groups.
    table = C.sweep_table([log], first_n=EPISODES)
    assert [(r.group.alpha, r.runs) for r in table] == [(0.3, 2), (0.9, 2)]
    assert table[1].mean == pytest.approx(res.steps[2:].mean())
    killed = R.load_log(tmp_path / "killed.mcap")
    assert not killed.closed and killed.n_trials == 4 * EPISODES and len(killed.weights) == 8
    assert killed.recovery.startswith(f"recovered {4 * EPISODES} complete trials (4 runs, 8 weight snapshots)")


def test_group_labels_name_only_what_varies_within_a_task():
    def key(task, alpha, **rest):
        return C.GroupKey(task, "replace", 0.9, alpha, tuple(sorted((k, json.dumps(v)) for k, v in rest.items())))

    a, b = key("mountain_car", 0.5, q0=-100.0), key("mountain_car", 0.7, q0=0.0)
    c = key("puddle_world", 0.5, q0=-20.0)
    labels = C.group_labels([a, b, c])
    assert labels == {a: "replace λ=0.9 α=0.5 q0=-100.0", b: "replace λ=0.9 α=0.7 q0=0.0", c: "replace λ=0.9 α=0.5"}


# ----------------------------------------------------------------------------- contract versions


def _write_versioned(path: Path, sweep, version: str | None, run_versions: dict[int, str | None] | None = None):
    """A closed fixture file of 2 runs x 3 trials whose ``sutton_rl`` record says ``version``."""
    meta = fx.metadata_fields(sweep["task"], sweep["agent"], 3, 1, [1, 2], "v")
    if version is None:
        meta.pop(contract.VERSION_KEY)
    else:
        meta[contract.VERSION_KEY] = version
    with fx.FixtureWriter(path, meta) as w:
        for run_, v in (run_versions or {}).items():
            w.write_run_metadata(run_, {**meta, **({} if v is None else {contract.VERSION_KEY: v})})
        for r in range(2):
            for k in range(3):
                w.write_trial(r, k, 10 + k, -10.0 - k, records.GOAL)


@pytest.mark.parametrize("version, shown", [("1", "'1'"), (None, "none"), ("x", "'x'")])
def test_a_recording_of_another_contract_version_is_refused(sweep, tmp_path, version, shown):
    _write_versioned(tmp_path / "old.mcap", sweep, version)
    with pytest.raises(R.LogError) as info:
        R.load_log(tmp_path / "old.mcap")
    text = str(info.value)
    assert "\n" not in text and text.startswith(f"{tmp_path / 'old.mcap'}: ")
    assert f"contract version {shown}" in text and f"speaks version {contract.CONTRACT_VERSION}" in text


def test_analyze_skips_another_version_in_one_line(sweep, tmp_path, capsys):
    _write_versioned(tmp_path / "old.mcap", sweep, "1")
    _write_versioned(tmp_path / "new.mcap", sweep, str(contract.CONTRACT_VERSION))
    assert analyze.main([str(tmp_path / "old.mcap"), "--out", str(tmp_path / "o1"), "--figures", "curves"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and "old.mcap" in err[0] and "contract version '1'" in err[0] and "no readable log" in err[1]
    assert analyze.main([str(tmp_path), "--out", str(tmp_path / "o2"), "--figures", "curves"]) == 0
    cap = capsys.readouterr()
    assert "skipped" in cap.err and "old.mcap" in cap.err
    assert "1 log file(s) read, 1 unreadable; 2 runs in 1 groups" in cap.out


def test_a_run_of_another_versions_learner_is_left_out(sweep, tmp_path):
    _write_versioned(tmp_path / "mixed.mcap", sweep, str(contract.CONTRACT_VERSION),
                     {0: str(contract.CONTRACT_VERSION), 1: "none"})
    log = R.load_log(tmp_path / "mixed.mcap")
    assert sorted(log.trials) == [("", 0)] and log.n_trials == 3
    (note,) = [n for n in log.notes if n.startswith("run 1 left out")]
    assert "contract version 'none'" in note


def test_missing_trials_are_read_and_noted(sweep, tmp_path):
    meta = fx.metadata_fields(sweep["task"], sweep["agent"], 6, 1, [1], "late")
    with fx.FixtureWriter(tmp_path / "late.mcap", meta) as w:
        w.write_run_metadata(0, {**meta, "run": "0", "trials_received": "3", "missing_trials": "0-2"})
        for k in range(3, 6):
            w.write_trial(0, k, 10, -10.0, records.GOAL)
    log = R.load_log(tmp_path / "late.mcap")
    assert log.run_meta[0]["missing_trials"] == [0, 1, 2] and log.run_meta[0]["trials_received"] == 3
    assert "run 0: the recorder never received 3 of its 6 trials (0-2)" in log.notes
    with fx.FixtureWriter(tmp_path / "bad.mcap", meta) as w:
        w.write_run_metadata(0, {**meta, "run": "0", "missing_trials": "2-1"})
    with pytest.raises(R.LogError, match="missing_trials"):
        R.load_log(tmp_path / "bad.mcap")


def test_a_diverged_cell_is_never_the_best_alpha(sweep, tmp_path):
    """Divergence is read from the last weight snapshot, as the sweep's CellResult counts it."""
    for alpha, steps, w in ((0.3, 100, np.zeros((4, 3))), (0.9, 50, np.full((4, 3), np.inf))):
        agent = replace(sweep["agent"], alpha=alpha)
        meta = fx.metadata_fields(sweep["task"], agent, 2, 1, [1, 2], f"a{alpha}")
        with fx.FixtureWriter(tmp_path / f"a{alpha}.mcap", meta) as wr:
            for r in range(2):
                for k in range(2):
                    wr.write_trial(r, k, steps, -float(steps), records.GOAL)
                wr.write_weights(r, 2, w)
    table = C.sweep_table(R.load_logs([tmp_path]), first_n=2)
    assert [(r.group.alpha, r.diverged, r.result().status) for r in table] == [(0.3, 0, "ok"), (0.9, 2, "diverged")]
    (b,) = C.best_alpha(table)
    assert (b.alpha, b.mean, b.diverged_alphas, b.n_alphas) == (0.3, 100.0, 1, 2)
