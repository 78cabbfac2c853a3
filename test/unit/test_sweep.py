"""The sweep machinery: validation, seeds, resume after SIGKILL, aborted runs, results."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from sutton_rl.core.config import ConfigError
from sutton_rl.core.records import ABORTED, DIVERGED, GOAL, TRUNCATED
from sutton_rl.results.model import CellResult, best_alphas, summarise
from sutton_rl.ros import experiment_manager
from sutton_rl.runner import run
from sutton_rl.sweep.execute import execute
from sutton_rl.sweep.fast import FastBackend
from sutton_rl.sweep.journal import JOURNAL_NAME, Journal
from sutton_rl.sweep.plan import RunOutcome, plan
from sutton_rl.sweep.spec import SweepError, load_sweep, sweep_from_dict

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config"


def _base(**over):
    """A small valid sweep (as a dict) over mountain car's Figure 6 setting."""
    d = {
        "name": "t",
        "tasks": [{"experiment": str(CONFIG / "mountain_car.yaml"), "variant": "figure6"}],
        "traces": ["replace", "accumulate"],
        "lambdas": [0.0, 0.9],
        "alphas": [0.5, 1.0],
        "runs": 3,
        "trials": 4,
        "first_n": 4,
        "max_steps": 1000,
        "seed": 7,
        "batch_runs": 5,
    }
    d.update(over)
    return d


def _without(d, key):
    d = dict(d)
    del d[key]
    return d


def _task(**over):
    t = {"experiment": str(CONFIG / "mountain_car.yaml"), "variant": "figure6"}
    t.update(over)
    return [t]


BAD = {
    "unknown top-level key": (_base(lamdas=[0.5]), ["lamdas", "unknown key"]),
    "unknown task key": (_base(tasks=_task(varient="x")), ["varient", "unknown key"]),
    "empty lambda grid": (_base(lambdas=[]), ["lambdas", "non-empty"]),
    "empty alpha grid": (_base(alphas=[]), ["alphas", "non-empty"]),
    "empty trace grid": (_base(traces=[]), ["traces", "non-empty"]),
    "no tasks": (_base(tasks=[]), ["tasks", "non-empty"]),
    "lambda above 1": (_base(lambdas=[0.5, 1.5]), ["lambdas", "1.5", "[0, 1]"]),
    "lambda below 0": (_base(lambdas=[-0.1]), ["lambdas", "-0.1", "[0, 1]"]),
    "alpha zero": (_base(alphas=[0.0, 0.5]), ["alpha", "0.0", "> 0"]),
    "alpha negative": (_base(alphas=[-1]), ["alpha", "-1", "> 0"]),
    "per-lambda alphas missing a lambda": (_base(alphas={0.0: [0.5]}), ["alphas", "0.9", "non-empty"]),
    "per-lambda alphas for an unswept lambda": (_base(alphas={0.0: [0.5], 0.9: [1], 0.5: [1]}),
                                                ["alphas", "0.5", "lambda"]),
    "unknown trace": (_base(traces=["replacing"]), ["traces", "replacing", "accumulate"]),
    "unknown variant": (_base(tasks=_task(variant="figure9")), ["variant", "figure9", "figure6"]),
    "missing experiment file": (_base(tasks=_task(experiment="nope.yaml")), ["experiment", "nope.yaml"]),
    "missing step cap": (_without(_base(), "max_steps"), ["max_steps", "required"]),
    "step cap zero": (_base(max_steps=0), ["max_steps", "0", "[1, 1000000000]"]),
    "missing runs": (_without(_base(), "runs"), ["runs", "required"]),
    "first_n above trials": (_base(first_n=10), ["first_n", "10", "trials = 4"]),
    "unknown measure": (_base(measure="time"), ["measure", "time", "cost"]),
    "unknown capped policy": (_base(capped="drop"), ["capped", "drop", "count_as_cap"]),
    "duplicate alpha": (_base(alphas=[0.5, 0.5]), ["alphas", "distinct"]),
    "duplicate task label": (_base(tasks=_task() + _task()), ["label", "mountain_car", "unique"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_sweeps_are_refused_naming_the_problem(case):
    data, words = BAD[case]
    with pytest.raises(ConfigError) as err:
        sweep_from_dict(data, ROOT)
    msg = str(err.value)
    for w in words:
        assert w in msg, f"{case}: {w!r} not in {msg!r}"


def test_cli_refuses_bad_file_and_graph_mode(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(_base(lambdas=[2.0])))
    assert experiment_manager.main([str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "lambdas" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # refused before anything ran
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump(_base()))
    assert experiment_manager.main([str(good), "--mode", "graph", "--out", str(tmp_path / "o")]) == 2
    assert "--pairs N" in capsys.readouterr().err


def test_repository_sweep_files_load():
    grids = {}
    for f in sorted(CONFIG.glob("sweep_*.yaml")):
        s = load_sweep(f)
        grids[s.name] = s
    fig6 = [grids["figure6_mountain_car"], grids["figure6_puddle_world"]]
    for s in fig6:
        assert s.traces == ("accumulate", "replace") and s.runs == 30
        assert s.lambdas == (0.0, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 0.99, 1.0)
        assert all(len(a) >= 6 for _, a in s.alphas)
    assert fig6[0].tasks[0].first_n == 20 and fig6[1].tasks[0].first_n == 40
    assert fig6[1].tasks[0].measure == "cost"


# ----------------------------------------------------------------------------- seeds and batching


def test_seeds_follow_run_seeds_and_cells_agree_alone_and_in_a_sweep(tmp_path):
    sweep = sweep_from_dict(_base(), ROOT)
    cells = plan(sweep)
    assert len(cells) == 8
    assert all(c.seeds == tuple(c.exp.run_seeds()) for c in cells)
    assert all(c.exp.task.max_steps == 1000 and c.exp.trials == 4 for c in cells)
    with FastBackend() as be, Journal(tmp_path / "all", "t") as j:
        full = execute(sweep, be, j)
    # One cell alone (its own one-cell sweep, one run per batch) == the same cell inside the sweep.
    one = sweep_from_dict(_base(traces=["accumulate"], lambdas=[0.9], alphas=[1.0], batch_runs=1), ROOT)
    with FastBackend(threads=1) as be, Journal(tmp_path / "one", "t") as j:
        alone = execute(one, be, j)
    key = "mountain_car/accumulate/lambda=0.9/alpha=1.0"
    for i in range(3):
        a, b = alone.outcomes[(key, i)], full.outcomes[(key, i)]
        assert a.seed == b.seed
        np.testing.assert_array_equal(a.steps, b.steps)
        np.testing.assert_array_equal(a.returns, b.returns)
    # ...and equal to the runner called directly with the run's seed.
    c = next(c for c in cells if c.key == key)
    direct = run(c.exp.task, c.exp.agent, c.exp.trials, [c.seeds[2]])
    np.testing.assert_array_equal(direct.steps[0], full.outcomes[(key, 2)].steps)


# ----------------------------------------------------------------------------- resume after SIGKILL


def _journal_runs(path: Path) -> dict[tuple[str, int], list[int]]:
    lines = path.read_text().splitlines()[1:]
    out = {}
    for line in lines:
        d = json.loads(line)
        out[(d["cell"], d["run"])] = d["steps"]
    return out


@pytest.mark.slow  # a sweep killed and resumed in processes
@pytest.mark.parametrize("record", [False, True], ids=["no-record", "record"])
def test_resume_after_sigkill_equals_uninterrupted(tmp_path, record):
    """kill -9 mid-sweep, rerun the same command: nothing completed is redone, the results are
    those of an uninterrupted sweep, and (recording) every trial is recorded exactly once."""
    data = _base(runs=16, trials=12, first_n=12, max_steps=2000, batch_runs=2, lambdas=[0.5, 0.9], record=record)
    f = tmp_path / "sweep.yaml"
    f.write_text(yaml.safe_dump(data))
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "sutton_rl.apps.cli", "sweep", str(f), "--out", str(out), "--no-figures", "--quiet"]
    total = 8 * 16
    recs = out / "recordings"

    def far_enough() -> bool:
        if record:  # a recording sweep journals whole cells: kill while the second is recorded
            return len(list(recs.glob("*.mcap"))) >= 2
        return journal.exists() and journal.read_text().count("\n") >= 1 + 6

    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    journal = out / JOURNAL_NAME
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if far_enough():
                break
            time.sleep(0.005)
        assert proc.poll() is None, f"the sweep ended before it could be killed: {proc.stderr.read()!r}"
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    killed_at = len(_journal_runs(journal))
    assert 0 < killed_at < total, killed_at
    left = len(list(recs.glob("*.mcap"))) - killed_at // 16  # files of cells not journaled
    with open(journal, "a") as fh:  # a write torn by the kill
        fh.write('{"cell": "mountain_car/replace/lambda=0.5/alpha=0.5", "fp": "12')
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert f"{total - killed_at} runs run now, {killed_at} from the journal" in res.stdout
    assert "1 torn journal line cut off" in res.stdout
    resumed = _journal_runs(journal)
    assert len(resumed) == total and journal.read_text().count("\n") == 1 + total  # nothing redone

    # The uninterrupted sweep, in-process, not recording, batched differently.
    with FastBackend() as be, Journal(tmp_path / "straight", "t") as j:
        straight = execute(sweep_from_dict(dict(data, batch_runs=64), ROOT), be, j)
    assert resumed == {k: [int(v) for v in o.steps] for k, o in straight.outcomes.items()}
    got = json.loads((out / "results.json").read_text())
    want = summarise(straight.cells, straight.outcomes, 16)
    # exactly equal; JSON writes a diverged cell's inf mean as null
    assert [c["mean"] for c in got["cells"]] == [r.mean if math.isfinite(r.mean) else None for r in want]
    if record:
        from sutton_rl.mcap.reader import load_logs
        from sutton_rl.results.curves import collect_runs

        files = sorted(recs.glob("*.mcap"))
        assert len(files) == 8  # one per cell: the interrupted cell's file was replaced
        if left:
            assert f"({left} left by an interrupted attempt deleted and re-recorded)" in res.stdout
        runs = collect_runs(load_logs(files))
        assert len(runs) == total
        for r in runs:
            key = f"mountain_car/{r.group.trace}/lambda={r.group.lam!r}/alpha={r.group.alpha!r}"
            n = len(r.trials.trial)  # a run ends at a diverged trial: the later ones are not run
            assert n == 12 or (n < 12 and r.trials.end[-1] == DIVERGED), (key, r.run, n)
            assert list(r.trials.trial) == list(range(n))  # every trial exactly once
            assert [int(v) for v in r.trials.steps] + [0] * (12 - n) == resumed[(key, r.run)]


# ----------------------------------------------------------------------------- aborted runs


class FakeBackend:
    """Deterministic outcomes from the seed; aborts chosen (cell key, run) pairs a set number of times."""

    name = "fake"

    def __init__(self, abort: dict[tuple[str, int], int], whole_cells: bool = False) -> None:
        self.whole_cells = whole_cells
        self.abort = dict(abort)
        self.calls: list[tuple[str, int]] = []

    def run_batch(self, cells, run_indices):
        out = []
        for c, i in zip(cells, run_indices):
            self.calls.append((c.key, i))
            n = c.exp.trials
            steps = np.array([(c.seeds[i] + k) % 97 + 1 for k in range(n)], dtype=np.int64)
            ended = np.full(n, GOAL, dtype=np.int8)
            if self.abort.get((c.key, i), 0) > 0:
                self.abort[(c.key, i)] -= 1
                ended[1] = ABORTED
            out.append(RunOutcome(c.key, c.fingerprint, i, c.seeds[i], steps, -steps.astype(float), ended))
        return out

    def close(self):
        pass


def test_aborted_runs_are_discarded_and_rerun_from_their_seed(tmp_path):
    sweep = sweep_from_dict(_base(), ROOT)
    key = "mountain_car/replace/lambda=0.9/alpha=0.5"
    be = FakeBackend({(key, 1): 1})
    with Journal(tmp_path, "t") as j:
        done = execute(sweep, be, j)
    assert done.discarded_runs == 1 and be.calls.count((key, 1)) == 2
    assert not done.outcomes[(key, 1)].aborted
    lines = [json.loads(x) for x in (tmp_path / JOURNAL_NAME).read_text().splitlines()[1:]]
    assert len(lines) == 24 and ABORTED not in {e for d in lines for e in d["ended"]}
    assert done.outcomes[(key, 1)].seed == plan(sweep)[0].seeds[1]

    with Journal(tmp_path / "again", "t") as j, pytest.raises(SweepError, match="aborted 3 times"):
        execute(sweep, FakeBackend({(key, 0): 5}), j)

    # A backend that records whole cells: the cell with the aborted run is redone whole.
    be = FakeBackend({(key, 2): 1}, whole_cells=True)
    with Journal(tmp_path / "whole", "t") as j:
        done = execute(sweep, be, j)
    assert done.discarded_runs == 3 and all(be.calls.count((key, i)) == 2 for i in range(3))
    assert len(be.calls) == 24 + 3 and len(done.outcomes) == 24 and not any(o.aborted for o in done.outcomes.values())


def test_journal_stale_and_corrupt_lines(tmp_path):
    sweep = sweep_from_dict(_base(), ROOT)
    with Journal(tmp_path, "t") as j:
        execute(sweep, FakeBackend({}), j)
    # Another step cap: another setting; the old lines are ignored, every run is redone.
    other = sweep_from_dict(_base(max_steps=999), ROOT)
    with Journal(tmp_path, "t") as j:
        again = execute(other, FakeBackend({}), j)
    assert again.stale_lines == 24 and again.new_runs == 24
    text = (tmp_path / JOURNAL_NAME).read_text().splitlines()
    (tmp_path / JOURNAL_NAME).write_text("\n".join(text[:3] + ["garbage"] + text[3:]) + "\n")
    with pytest.raises(SweepError, match="line 4"):
        Journal(tmp_path, "t")


# ----------------------------------------------------------------------------- results


def _cell(task="mc", trace="replace", lam=0.9, alpha=0.5, mean=100.0, diverged=0, runs=30):
    return CellResult(f"{task}/{trace}/lambda={lam}/alpha={alpha}", task, trace, lam, alpha, "steps", 20, runs,
                      mean, 1.0, 0, 0, runs * 20, diverged, runs * 20)


def test_best_alpha_table():
    rows = [
        _cell(alpha=0.2, mean=300), _cell(alpha=0.5, mean=150), _cell(alpha=1.0, mean=120),
        _cell(alpha=1.5, mean=90, diverged=2),  # lowest but diverged: not the best
        _cell(lam=0.0, alpha=0.2, mean=200), _cell(lam=0.0, alpha=0.5, mean=250),  # best at the low edge
        _cell(trace="accumulate", alpha=0.5, mean=math.nan, diverged=30),
        _cell(trace="accumulate", alpha=1.0, mean=5000, diverged=30),
    ]
    best = {(b.trace, b.lam): b for b in best_alphas(rows)}
    b = best[("replace", 0.9)]
    assert (b.alpha, b.mean, b.diverged_alphas, b.n_alphas, b.at_edge) == (1.0, 120, 1, 4, False)
    b = best[("replace", 0.0)]
    assert (b.alpha, b.mean, b.at_edge) == (0.2, 200, True)
    b = best[("accumulate", 0.9)]
    assert b.alpha is None and b.diverged_alphas == 2


def test_summarise_measure_sem_and_capped_counts():
    sweep = sweep_from_dict(_base(runs=2, trials=4, first_n=3, traces=["replace"], lambdas=[0.9], alphas=[0.5]),
                            ROOT)
    (c,) = plan(sweep)
    mk = lambda i, steps, ended, finite=True: RunOutcome(  # noqa: E731
        c.key, c.fingerprint, i, c.seeds[i], np.array(steps), -np.array(steps, float), np.array(ended, np.int8),
        finite)
    outcomes = {(c.key, 0): mk(0, [10, 20, 1000, 5], [GOAL, GOAL, TRUNCATED, GOAL]),
                (c.key, 1): mk(1, [30, 40, 50, 1000], [GOAL, GOAL, GOAL, TRUNCATED], False)}
    (r,) = summarise([c], outcomes, 2)
    per_run = np.array([(10 + 20 + 1000) / 3, (30 + 40 + 50) / 3])
    assert r.mean == pytest.approx(per_run.mean())
    assert r.sem == pytest.approx(per_run.std(ddof=1) / math.sqrt(2))
    assert (r.capped, r.capped_all, r.measured_trials, r.diverged, r.status) == (1, 2, 6, 1, "diverged")


def test_diverging_cell_is_reported_not_crashing(tmp_path):
    """Accumulating traces with α = 1.2 at λ = 1 blow up: weights inf/NaN, trials run to the cap."""
    sweep = sweep_from_dict(_base(traces=["accumulate"], lambdas=[1.0], alphas=[1.2], trials=3, first_n=3,
                                  max_steps=400), ROOT)
    with FastBackend() as be, Journal(tmp_path, "t") as j:
        done = execute(sweep, be, j)
    (r,) = summarise(done.cells, done.outcomes, 3)
    assert r.diverged > 0 and r.status == "diverged" and r.capped > 0
    (b,) = best_alphas([r])
    assert b.alpha is None


def test_cli_end_to_end_writes_results(tmp_path, capsys):
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(_base(runs=2)))
    out = tmp_path / "o"
    assert experiment_manager.main([str(f), "--out", str(out), "--quiet", "--no-figures"]) == 0
    text = capsys.readouterr().out
    assert "best α" in text and "16 runs run now" in text
    doc = json.loads((out / "results.json").read_text())
    assert len(doc["cells"]) == 8 and len(doc["best_alpha"]) == 4
    assert (out / "results.csv").read_text().count("\n") == 9
    assert len(list((out / "recordings").glob("*.mcap"))) == 8 and "recordings: 8 MCAP files" in text
    # A second run finds everything in the journal.
    assert experiment_manager.main([str(f), "--out", str(out), "--quiet", "--no-figures"]) == 0
    assert "0 runs run now, 16 from the journal" in capsys.readouterr().out
    assert experiment_manager.main([str(f), "--out", str(out), "--quiet", "--no-figures", "--fresh"]) == 0
    assert "16 runs run now, 0 from the journal" in capsys.readouterr().out


def test_progress_line_is_throttled():
    import io

    from sutton_rl.sweep.execute import Progress

    t = [0.0]
    buf = io.StringIO()
    p = Progress(10, stream=buf, interval=0.5, clock=lambda: t[0])
    for k in range(5):
        t[0] = 0.1 * k
        p.update(1, 1000, 10)
    assert buf.getvalue().count("\n") == 1  # one line in 0.4 s
    t[0] = 1.0
    p.update(1, 1000, 10)
    p.finish()
    last = buf.getvalue().splitlines()[-1]
    assert "6/10 runs" in last and "ETA" in last and "agent-steps/s" in last


def test_unknown_task_in_the_base_experiment_is_refused(tmp_path):
    exp = yaml.safe_load((CONFIG / "mountain_car.yaml").read_text())
    exp["task"]["name"] = "pole_cart"
    f = tmp_path / "pole_cart.yaml"
    f.write_text(yaml.safe_dump(exp))
    with pytest.raises(ConfigError) as err:
        sweep_from_dict(_base(tasks=[{"experiment": str(f), "variant": "figure6"}]), ROOT)
    msg = str(err.value)
    assert "task.name" in msg and "pole_cart" in msg and "mountain_car" in msg and "tasks[0]" in msg
