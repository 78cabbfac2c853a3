"""Graph mode of the sweep gives local fast mode's results, faults included.

Every process is started here (by the backends or the test) and ended by its PID; the
sweep is tiny (1 task, 2 cells, 2 runs, 3 trials) so the file stays well under a minute
and a half on two cores.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.requires_ros

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402

from sutton_rl.core.records import ABORTED  # noqa: E402
from sutton_rl.mcap.reader import load_log  # noqa: E402
from sutton_rl.processes import Child, start, stop_all  # noqa: E402
from sutton_rl.ros import experiment_manager  # noqa: E402
from sutton_rl.ros.graph_backend import GraphBackend, GraphConfig  # noqa: E402
from sutton_rl.ros.graph_pair import Phase  # noqa: E402
from sutton_rl.ros.plant_host import HostSpec, PlantHost  # noqa: E402
from sutton_rl.sweep.execute import execute  # noqa: E402
from sutton_rl.sweep.fast import FastBackend  # noqa: E402
from sutton_rl.sweep.journal import Journal  # noqa: E402
from sutton_rl.sweep.plan import plan  # noqa: E402
from sutton_rl.sweep.spec import SweepError, load_sweep  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
TINY = {
    "name": "tiny",
    "tasks": [{"experiment": str(ROOT / "config" / "mountain_car.yaml"), "variant": "figure6"}],
    "traces": ["replace"], "lambdas": [0.9], "alphas": [0.5, 1.0],
    "runs": 2, "trials": 3, "max_steps": 2000, "seed": 1996, "batch_runs": 8,
}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sweep") / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    return path


@pytest.fixture(scope="module")
def fast_outcomes(tiny) -> dict:
    """Local fast mode's outcome of every run of the tiny sweep, by (cell key, run)."""
    sweep = load_sweep(tiny)
    cells = plan(sweep)
    with FastBackend(threads=1) as fb:
        got = fb.run_batch([c for c in cells for _ in range(sweep.runs)], [i for _ in cells for i in range(sweep.runs)])
    return {(o.cell, o.run): o for o in got}


def _assert_same(outcomes: dict, fast: dict) -> None:
    assert sorted(outcomes) == sorted(fast)
    for k, o in outcomes.items():
        f = fast[k]
        assert o.steps.tolist() == f.steps.tolist(), k
        assert o.returns.tolist() == f.returns.tolist(), k
        assert o.ended.tolist() == f.ended.tolist(), k
        assert (o.seed, o.fingerprint, o.finite) == (f.seed, f.fingerprint, f.finite), k


def _counted(backend, cells: list, runs: list[int], attempts: int = 3) -> dict:
    """``backend.run_batch``, with aborted runs run again from their seeds as ``execute`` does.

    A backend returns an aborted run as such (a lost start state on a loaded machine costs
    its trial, and the run no longer follows its seed); only ``execute`` discards and reruns
    it.  A test that calls the backend directly must do the same, or it compares a discarded
    attempt with fast mode (CI did: steps [0, 0, 0]).
    """
    by_key = {c.key: c for c in cells}
    todo, out = list(zip(cells, runs)), {}
    for _ in range(attempts):
        got = backend.run_batch([c for c, _ in todo], [r for _, r in todo])
        out.update({(o.cell, o.run): o for o in got if not o.aborted})
        todo = [(by_key[o.cell], o.run) for o in got if o.aborted]
        for o in got:
            if o.aborted:  # only the kind a loaded machine explains: a trial whose start state never came
                k = int(np.flatnonzero(o.ended == ABORTED)[0])
                assert o.steps[k] == 0, f"{o.cell} run {o.run}: trial {k} aborted after {o.steps[k]} steps"
        if not todo:
            return out
    raise AssertionError(f"runs still aborted after {attempts} attempts: {todo}")


def _journal(path: Path) -> dict:
    from sutton_rl.sweep.plan import RunOutcome

    lines = path.read_text().splitlines()[1:]
    return {(o.cell, o.run): o for o in map(RunOutcome.from_json, lines)}


def _recorded(directory: Path) -> dict:
    """Per cell label: trial summaries, trajectories, weight snapshots and run records (minus mode/time)."""
    out = {}
    for f in sorted(directory.glob("*.mcap")):
        log = load_log(f)
        trials = {k: (v.trial.tolist(), v.steps.tolist(), v.returns.tolist(), v.end.tolist())
                  for k, v in log.trials.items()}
        traj = {k: log.trajectory(*k) for k in log.trajectory_keys()}
        weights = {(s.run, s.trial): s.weights for s in log.weights}
        runs = {r: {k: v for k, v in m.items() if k not in ("mode", "created")} for r, m in log.run_meta.items()}
        out[log.label] = (trials, traj, weights, runs, log.meta["mode"])
    return out


def test_graph_mode_equals_fast_mode_trial_for_trial(tiny, fast_outcomes, tmp_path, capsys):
    """`sutton-rl sweep --mode graph --pairs 2`: same journal and same recordings as fast mode."""
    g, f = tmp_path / "graph", tmp_path / "fast"
    assert experiment_manager.main([str(tiny), "--mode", "graph", "--pairs", "2", "--out", str(g),
                                    "--quiet", "--no-figures"]) == 0
    assert "agent steps in" in capsys.readouterr().out
    assert experiment_manager.main([str(tiny), "--out", str(f), "--threads", "1", "--quiet", "--no-figures"]) == 0
    _assert_same(_journal(g / "journal.jsonl"), fast_outcomes)
    rg, rf = _recorded(g / "recordings"), _recorded(f / "recordings")
    assert sorted(rg) == sorted(rf) and len(rg) == 2
    for label in rg:
        tg, jg, wg, mg, mode_g = rg[label]
        tf, jf, wf, mf, mode_f = rf[label]
        assert (mode_g, mode_f) == ("graph", "inprocess")
        assert tg == tf, label
        assert sorted(jg) == sorted(jf) and len(jg) == 6
        for k in jg:
            np.testing.assert_array_equal(jg[k], jf[k])
        assert sorted(wg) == sorted(wf) == [(0, 3), (1, 3)]
        for k in wg:
            np.testing.assert_array_equal(wg[k], wf[k])
        assert mg == mf
    assert len(list((g / "graph_logs").glob("*.log"))) == 4


def test_graph_mode_in_simulated_time_equals_fast_mode(tiny, fast_outcomes, tmp_path):
    """`--clock-dt`: each spawned pair runs on its own <ns>/clock (plant publishes, learner follows); same trials."""
    g = tmp_path / "graph"
    assert experiment_manager.main([str(tiny), "--mode", "graph", "--pairs", "1", "--clock-dt", "0.01", "--out",
                                    str(g), "--no-record", "--quiet", "--no-figures"]) == 0
    _assert_same(_journal(g / "journal.jsonl"), fast_outcomes)
    host_log = (g / "graph_logs" / "w0_plant_host.log").read_text()
    assert "0.01 s a step on /w0/clock" in host_log, host_log


DIVERGING = dict(TINY, name="diverging", traces=["accumulate"], alphas=[2.5], max_steps=5000)


def test_a_diverging_cell_gives_fast_modes_trials_and_verdict_in_graph_mode(tmp_path, capsys):
    """Accumulating traces at α = 2.5: both runs diverge; graph mode journals fast mode's
    per-trial results (the diverged trial and the untaken ones after it) and the cell is
    ``diverged`` with the same row in results.csv."""
    path = tmp_path / "diverging.yaml"
    path.write_text(yaml.safe_dump(DIVERGING))
    g, f = tmp_path / "graph", tmp_path / "fast"
    assert experiment_manager.main([str(path), "--mode", "graph", "--pairs", "1", "--out", str(g), "--no-record",
                                    "--quiet", "--no-figures"]) == 0
    assert experiment_manager.main([str(path), "--out", str(f), "--threads", "1", "--no-record", "--quiet",
                                    "--no-figures"]) == 0
    assert "1 cells diverged" in capsys.readouterr().out
    jg, jf = _journal(g / "journal.jsonl"), _journal(f / "journal.jsonl")
    assert all(4 in o.ended.tolist() for o in jf.values()) and len(jf) == 2  # END_DIVERGED in every run
    _assert_same(jg, jf)
    rows_g = (g / "results.csv").read_text().splitlines()
    assert rows_g == (f / "results.csv").read_text().splitlines()
    assert rows_g[1].endswith(",diverged") and ",inf,nan," in rows_g[1]


def _fault_injector(backend: GraphBackend, fast: dict, done: dict, plant_timeout: float) -> None:
    """Mid-trial (a trial fast mode says is long), freeze a pair's plant past the learner's
    plant_timeout (an aborted trial); once that abort is seen, SIGKILL a learner (a dead pair).
    Each fault is tried again on a later run if the run ended before it struck."""
    end = time.monotonic() + 60
    while time.monotonic() < end and not backend.reassigned:
        for p in list(backend.pairs):
            a = p.attempt
            if p.phase is not Phase.RUNNING or a is None or not p.pids:
                continue
            k = len(a.summaries)
            if k >= a.trials or fast[(a.job.cell.key, a.job.run)].steps[k] < 400:
                continue
            if not backend.aborted_runs:
                os.kill(p.pids["plant_host"], signal.SIGSTOP)
                time.sleep(plant_timeout + 1.0)
                os.kill(p.pids["plant_host"], signal.SIGCONT)
                done.setdefault("stopped", []).append(p.namespace)
                time.sleep(0.5)  # the aborted summary reaches the manager
            else:
                os.kill(p.pids["learner"], signal.SIGKILL)
                done.setdefault("killed", []).append(p.namespace)
                time.sleep(0.5)
            break
        time.sleep(0.005)


def test_aborted_trial_is_rerun_and_a_dead_pair_loses_its_run(tiny, tmp_path):
    path = tmp_path / "faults.yaml"
    path.write_text(yaml.safe_dump({**TINY, "name": "faults", "runs": 4}))
    sweep = load_sweep(path)
    cells = plan(sweep)
    with FastBackend(threads=1) as fb:
        fast = {(o.cell, o.run): o for o in fb.run_batch([c for c in cells for _ in range(sweep.runs)],
                                                         [i for _ in cells for i in range(sweep.runs)])}
    cfg = GraphConfig(spawn=2, plant_timeout=0.7, max_respawns=1, log_dir=str(tmp_path / "logs"))
    logs: list[str] = []
    done: dict = {}
    with GraphBackend(cfg, log=logs.append) as backend, Journal(tmp_path / "out", sweep.name) as journal:
        pids = [pid for p in backend.pairs for pid in p.pids.values()]
        t = threading.Thread(target=_fault_injector, args=(backend, fast, done, cfg.plant_timeout), daemon=True)
        t.start()
        result = execute(sweep, backend, journal)
        t.join(timeout=5)
        pids += [pid for p in backend.pairs for pid in p.pids.values()]
        assert backend.aborted_runs >= 1 and backend.reassigned >= 1, (done, logs)
        assert result.discarded_runs == backend.aborted_runs, logs  # each aborted run was run again
        assert any("failed" in line and done["killed"][-1] in line for line in logs)
        _assert_same(result.outcomes, fast)
    lines = (tmp_path / "out" / "journal.jsonl").read_text().splitlines()[1:]
    assert len(lines) == len(fast)  # every run journaled once: nothing lost or counted twice
    _assert_same(_journal(tmp_path / "out" / "journal.jsonl"), fast)
    for pid in pids:  # every process the backend started is gone
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


class _Procs:
    """Processes a test starts itself (:mod:`sutton_rl.processes`: own session, log file, ended by PID)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[Child] = []
        self.env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))

    def start(self, name: str, *args: str) -> Child:
        self.procs.append(start([sys.executable, "-m", *args], self.tmp / f"{name}.log", env=self.env, cwd=ROOT))
        return self.procs[-1]

    def close(self) -> None:
        stop_all(self.procs, grace=15.0)


def test_existing_pairs_by_namespace_and_by_discovery(tiny, fast_outcomes, tmp_path, own_domain):
    """Pairs started elsewhere (here: by the test): one with a plant host, one with a bare plant node.

    In a domain of its own: a learner an earlier test SIGKILLed stays on the graph until its
    lease ends, and discovery would count it.
    """
    procs = _Procs(tmp_path)
    try:
        learner = ["sutton_rl.apps.cli", "learner", "--ros-args", "-p", "autostart:=false", "-r"]
        procs.start("ext0_learner", *learner, "__ns:=/ext0")
        procs.start("ext0_host", "sutton_rl.ros.plant_host", "--ros-args", "-r", "__ns:=/ext0")
        procs.start("ext1_learner", *learner, "__ns:=/ext1")
        procs.start("ext1_plant", "sutton_rl.apps.cli", "plant", "--ros-args", "-r", "__ns:=/ext1")
        sweep = load_sweep(tiny)
        cells = plan(sweep)
        batch = ([c for c in cells for _ in range(sweep.runs)], [i for _ in cells for i in range(sweep.runs)])
        with GraphBackend(GraphConfig(namespaces=("/ext0",)), log=lambda _: None) as backend:
            _assert_same(_counted(backend, *batch), fast_outcomes)
            assert backend.pairs[0].runs_done == 4 and not backend.pairs[0].pids
        with GraphBackend(GraphConfig(namespaces=("/ext1",)), log=lambda _: None) as backend:
            # A bare plant node is reseeded through its seed parameter between runs.
            _assert_same(_counted(backend, *batch), fast_outcomes)
        # Both pairs are up now (each has served runs; discovery does not wait for processes
        # still starting: CI once ran discovery while /ext1's learner was importing).  Found
        # however slowly a fresh participant learns the graph (CI once saw none in 2 s); a node
        # named learner that never serves start_run is waited for up to ready_timeout, then
        # named and left out.
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        fake = rclpy.create_node("learner", namespace="/not_a_pair", context=ctx)
        try:
            logs: list[str] = []
            t0 = time.monotonic()
            with GraphBackend(GraphConfig(discover_s=3.0, ready_timeout=4.0), log=logs.append) as backend:
                assert sorted(p.namespace for p in backend.pairs) == ["/ext0", "/ext1"]
                assert {p.namespace: p.reseeder for p in backend.pairs} == {"/ext0": "plant_host",
                                                                          "/ext1": "plant_parameter"}
            assert time.monotonic() - t0 >= 7.0
            assert any("learners without start_run left out: /not_a_pair" in line for line in logs), logs
            assert any("for learners not serving start_run yet: /not_a_pair" in line for line in logs), logs
        finally:
            fake.destroy_node()
            rclpy.shutdown(context=ctx)
        assert all(p.poll() is None for p in procs.procs), "pairs not ours are left running"
    finally:
        procs.close()


def test_discovery_waits_for_a_first_pair_then_refuses_in_one_line(own_domain):
    """No pair in the domain: discovery listens past ``discover_s``, then refuses, naming what to do."""
    logs: list[str] = []
    t0 = time.monotonic()
    with pytest.raises(SweepError, match=rf"no worker pair found in ROS domain {own_domain} within 2\.5 s.*--pairs N"):
        GraphBackend(GraphConfig(discover_s=0.5, ready_timeout=2.0, prefix="/nobody"), log=logs.append)
    assert time.monotonic() - t0 >= 2.5
    assert any("waiting up to 2 s more" in line for line in logs), logs


def test_a_pair_that_appears_late_is_still_discovered(tiny, fast_outcomes, tmp_path, own_domain):
    """The pair starts after discovery began, and is found within ready_timeout; its runs are right."""
    procs = _Procs(tmp_path)
    try:
        result: dict = {}

        def discover() -> None:
            try:
                with GraphBackend(GraphConfig(discover_s=0.5, ready_timeout=60.0), log=lambda _: None) as backend:
                    result["pairs"] = [p.namespace for p in backend.pairs]
                    sweep = load_sweep(tiny)
                    cells = plan(sweep)
                    result["outcomes"] = _counted(backend, [c for c in cells for _ in range(sweep.runs)],
                                                  [i for _ in cells for i in range(sweep.runs)])
            except BaseException as exc:  # reported below, in the test's thread
                result["error"] = exc

        t = threading.Thread(target=discover, daemon=True)
        t.start()
        time.sleep(1.5)  # discovery has found nothing by now
        procs.start("late_learner", "sutton_rl.apps.cli", "learner", "--ros-args", "-p", "autostart:=false",
                    "-r", "__ns:=/late")
        procs.start("late_host", "sutton_rl.ros.plant_host", "--ros-args", "-r", "__ns:=/late")
        t.join(timeout=120)
        assert not t.is_alive() and "error" not in result, result.get("error")
        assert result["pairs"] == ["/late"]
        _assert_same(result["outcomes"], fast_outcomes)
    finally:
        procs.close()


def test_cli_options_are_checked_before_anything_runs(tiny, tmp_path, capsys):
    out = tmp_path / "o"
    assert experiment_manager.main([str(tiny), "--pairs", "2", "--out", str(out)]) == 2
    assert "--mode graph" in capsys.readouterr().err
    assert experiment_manager.main([str(tiny), "--mode", "graph", "--namespaces", "w0", "--out", str(out)]) == 2
    assert "namespace" in capsys.readouterr().err
    assert experiment_manager.main([str(tiny), "--mode", "graph", "--out", str(out)]) == 2
    assert "--pairs N" in capsys.readouterr().err
    assert not out.exists()  # refused before anything ran


def test_plant_host_rebuilds_its_plant_from_the_seed():
    from rclpy.experimental import EventsExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    ex = EventsExecutor(context=ctx)
    host = PlantHost(context=ctx)
    ex.add_node(host)
    try:
        host.apply(ex)
        first = host.plant
        assert first is not None and first.config.seed == 0
        first.core.reset()  # the old plant's streams move on...
        ok = host.set_parameters_atomically([Parameter("seed", value=77), Parameter("generation", value=1)])
        assert ok.successful
        host.apply(ex)
        assert host.plant is not first and host.plant.config.seed == 77 and host.plant.core.trial == -1
        bad = host.set_parameters_atomically([Parameter("plant", value='{"gravity": "x"}')])
        assert not bad.successful and "gravity" in bad.reason
        with pytest.raises(ValueError, match="puddles|scalar"):
            HostSpec(task="puddle_world", overrides={"puddles": []})
    finally:
        ex.shutdown()
        host.destroy_node()
        rclpy.shutdown(context=ctx)
