"""The Ray backend without a Ray cluster: refusals, the task's work on a node, concurrent execution.

What a Ray task runs (:func:`sutton_rl.sweep.ray_backend.run_batch_here`) is run here in
this process; the executor's concurrent path is driven by a fake backend that finishes its
batches out of order.  The tests with Ray instances and clusters are in ``test/cluster``.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from sutton_rl import __version__, contract
from sutton_rl.mcap.reader import load_log
from sutton_rl.ros import experiment_manager
from sutton_rl.sweep import ray_backend
from sutton_rl.sweep.execute import execute
from sutton_rl.sweep.fast import FastBackend, recording_files
from sutton_rl.sweep.journal import Journal
from sutton_rl.sweep.plan import RunOutcome, plan
from sutton_rl.sweep.ray_backend import RayConfig, check_address, encode_batch, run_batch_here, version_problem
from sutton_rl.sweep.spec import SweepError, load_sweep, sweep_from_dict

ROOT = Path(__file__).resolve().parents[2]
TINY = {
    "name": "tiny",
    "tasks": [{"experiment": str(ROOT / "config" / "mountain_car.yaml"), "variant": "figure6"}],
    "traces": ["replace"], "lambdas": [0.9], "alphas": [0.5, 1.0],
    "runs": 2, "trials": 3, "max_steps": 2000, "seed": 1996, "batch_runs": 1,
}


@pytest.fixture()
def tiny(tmp_path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    return path


def _all_runs(sweep):
    cells = plan(sweep)
    return [c for c in cells for _ in range(sweep.runs)], [i for _ in cells for i in range(sweep.runs)]


def _same(a: RunOutcome, b: RunOutcome) -> bool:
    return (a.cell, a.run, a.seed, a.fingerprint, a.finite) == (b.cell, b.run, b.seed, b.fingerprint, b.finite) and \
        a.steps.tolist() == b.steps.tolist() and a.returns.tolist() == b.returns.tolist() and \
        a.ended.tolist() == b.ended.tolist()


# ----------------------------------------------------------------------------- refusals


def test_without_ray_the_option_is_refused_in_one_line_naming_the_extra(tiny, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ModuleNotFoundError
    out = tmp_path / "out"
    assert experiment_manager.main([str(tiny), "--ray", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and 'pip install "sutton_rl[ray]"' in err, err
    assert not out.exists()  # refused before anything ran or was journaled


@pytest.mark.parametrize("argv, words", [
    (["--ray", "nonsense"], ["'nonsense'", "HOST:PORT", "auto"]),
    (["--ray", "10.0.0.1:99999"], ["10.0.0.1:99999", "HOST:PORT"]),
    (["--ray", "http://10.0.0.1:6379"], ["http://", "HOST:PORT"]),
    (["--ray", "ray://10.0.0.1:10001"], ["Ray Client (ray://) is not supported", "--submit http://HEAD:8265"]),
    (["--submit", "http://10.0.0.1:8265", "--out", "runs/x"], ["absolute path on the head", "'runs/x'"]),
    (["--submit", "http://10.0.0.1:8265"], ["absolute path on the head", "None"]),
    (["--submit", "10.0.0.1:8265", "--out", "/nonexistent/x"], ["http://HEAD:8265"]),
    (["--submit", "http://10.0.0.1:8265", "--out", "/nonexistent/x", "--ray", "auto"],
     ["--ray is not an option of --submit"]),
    (["--submit", "http://10.0.0.1:8265", "--out", "/nonexistent/x", "--threads", "2"],
     ["--threads is not an option"]),
    (["--submitted-by", "0.0.0.other/99"], ["submitting machine runs sutton_rl 0.0.0.other (contract version 99)",
                                            f"this head runs sutton_rl {__version__}"]),
    (["--ray", "auto", "--threads", "2"], ["cpus = 2", "ray start --num-cpus", "local Ray instance"]),
    (["--ray", "--mode", "graph", "--pairs", "2"], ["--ray is an option of --mode fast"]),
    (["--ray", "--pairs", "2"], ["--mode graph"]),
])
def test_bad_ray_options_are_refused_before_anything_runs(tiny, tmp_path, capsys, argv, words):
    out = tmp_path / "out"
    where = [] if "--submit" in argv else ["--out", str(out)]  # --submit's cases give their own --out
    assert experiment_manager.main([str(tiny), *argv, *where, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    for w in words:
        assert w in err, (w, err)
    assert not out.exists()


def test_the_file_after_a_bare_ray_option_is_the_sweep_file(tiny, capsys):
    assert experiment_manager.main(["--ray", str(tiny), "--plan"]) == 0
    assert "2 cells x 2 runs = 4 runs" in capsys.readouterr().out


def test_addresses_and_config_fields():
    for ok in ("local", "auto", "10.0.0.1:6379", "head.example:6379", "[::1]:6379"):
        assert check_address(ok) == ok
    for bad in ("", "10.0.0.1", "10.0.0.1:0", ":6379", "ray://10.0.0.1:10001", "ray://", "-a:1", "a b:1"):
        with pytest.raises(ValueError, match="allowed|not supported; from outside the cluster submit"):
            check_address(bad)
    with pytest.raises(ValueError, match="cpus = 0"):
        RayConfig(cpus=0)
    with pytest.raises(ValueError, match="connect_timeout"):
        RayConfig(address="auto", connect_timeout=0)
    with pytest.raises(ValueError, match="prefetch"):
        RayConfig(prefetch=0)
    assert RayConfig(cpus=2).cpus == 2


def test_the_node_parameter_is_checked_like_the_option():
    with pytest.raises(ValueError, match="parameter ray = 'x:y' .* allowed: empty"):
        experiment_manager.ManagerParams(sweep="s.yaml", ray="x:y")
    with pytest.raises(ValueError, match="parameter ray = 'ray://h:1' .*--submit http://HEAD:8265"):
        experiment_manager.ManagerParams(sweep="s.yaml", ray="ray://h:1")
    p = experiment_manager.ManagerParams(sweep="s.yaml", ray="10.0.0.1:6379")
    assert p.options(()).ray == "10.0.0.1:6379"
    assert experiment_manager.ManagerParams(sweep="s.yaml").options(()).ray is None
    assert "ray" in experiment_manager.PARAMETER_DOCS


def test_a_ray_client_address_is_refused_in_one_line_naming_submit(tiny, tmp_path, capsys):
    """Ray Client is retired: ``--ray ray://...`` is refused before anything runs, pointing to ``--submit``."""
    out = tmp_path / "out"
    assert experiment_manager.main([str(tiny), "--ray", "ray://10.0.0.1:10001", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--submit http://HEAD:8265 --out /ABS/PATH" in err, err
    assert not out.exists()


def test_a_submitted_job_carries_the_sweep_and_its_relative_experiment_files(tmp_path):
    """The job's working folder holds the sweep file and the experiment files it names relatively, in their
    layout; the entrypoint runs the manager on the head with --ray auto and the submitter's versions."""
    from sutton_rl.sweep import ray_jobs

    src = tmp_path / "src"
    (src / "sweeps").mkdir(parents=True)
    (src / "exp").mkdir()
    (src / "exp" / "mc.yaml").write_bytes((ROOT / "config" / "mountain_car.yaml").read_bytes())
    data = dict(TINY, tasks=[{"experiment": "../exp/mc.yaml", "variant": "figure6"},
                             {"experiment": str(ROOT / "config" / "puddle_world.yaml"), "variant": "figure6"}])
    (src / "sweeps" / "s.yaml").write_text(yaml.safe_dump(data))
    into = tmp_path / "job"
    into.mkdir()
    rel = ray_jobs.working_dir(src / "sweeps" / "s.yaml", into)
    assert rel == "sweeps/s.yaml"
    assert sorted(str(p.relative_to(into)) for p in into.rglob("*.yaml")) == ["exp/mc.yaml", "sweeps/s.yaml"]
    assert plan(load_sweep(into / rel)) == plan(load_sweep(src / "sweeps" / "s.yaml"))  # the same cells, seeds
    cmd = ray_jobs.entrypoint(rel, "/data/out dir", ["--quiet"])
    assert cmd == ("python -m sutton_rl.apps.cli sweep sweeps/s.yaml --out '/data/out dir' --ray auto "
                   f"--submitted-by {__version__}/{contract.CONTRACT_VERSION} --quiet")
    with pytest.raises(ValueError, match="absolute path"):
        ray_jobs.check_submit("http://h:8265", "out")


def test_a_node_with_other_versions_is_named_with_both():
    mine = {"ip": "10.0.0.2", "host": "b", "version": __version__, "contract_version": contract.CONTRACT_VERSION}
    assert version_problem(mine) is None
    other = version_problem(dict(mine, version="9.9.9"))
    assert "node 10.0.0.2 (b) runs sutton_rl 9.9.9" in other and f"this manager runs sutton_rl {__version__}" in other
    contract_other = version_problem(dict(mine, contract_version=contract.CONTRACT_VERSION + 1))
    assert f"contract version {contract.CONTRACT_VERSION + 1}" in contract_other
    assert f"(contract version {contract.CONTRACT_VERSION})" in contract_other
    missing = version_problem(dict(mine, version=None, error="ModuleNotFoundError: No module named 'sutton_rl'"))
    assert "cannot import sutton_rl" in missing and ray_backend.EXTRA in missing


def test_help_and_fast_mode_never_import_ray(tiny, tmp_path):
    code = (
        "import sys\n"
        "from sutton_rl.apps import cli\n"
        "cli.main(['--help'])\n"
        "from sutton_rl.ros import experiment_manager as em\n"
        f"assert em.main([{str(tiny)!r}, '--out', {str(tmp_path / 'o')!r}, '--quiet', '--no-figures']) == 0\n"
        "bad = sorted(m for m in sys.modules if m == 'ray' or m.startswith(('ray.', 'rclpy')))\n"
        "assert not bad, bad\n"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr


# ----------------------------------------------------------------------------- a task's work


def test_a_task_gives_local_fast_modes_outcomes_and_recordings(tiny, tmp_path):
    sweep = load_sweep(tiny)
    cells, runs = _all_runs(sweep)
    with FastBackend(threads=2) as fb:
        fast = {(o.cell, o.run): o for o in fb.run_batch(cells, runs)}
    reply = run_batch_here(encode_batch(cells, runs, record=False, snapshot_every=0), tmp_path)
    assert reply["refused"] is None and (reply["version"], reply["contract_version"]) == (
        __version__, contract.CONTRACT_VERSION)
    got = [RunOutcome.from_json(line) for line in reply["outcomes"]]
    assert len(got) == len(fast) and all(_same(o, fast[(o.cell, o.run)]) for o in got)

    # Recording: a whole cell's files come back as bytes; the scratch directory is gone.
    c = plan(sweep)[1]
    with FastBackend(threads=1, recordings=tmp_path / "local") as fb:
        fb.run_batch([c, c], [0, 1])
    reply = run_batch_here(encode_batch([c, c], [0, 1], record=True, snapshot_every=0), tmp_path / "scratch")
    assert list((tmp_path / "scratch").iterdir()) == []
    (name, data), = reply["files"][c.key]
    (tmp_path / "remote").mkdir()
    (tmp_path / "remote" / name).write_bytes(data)
    local, remote = (load_log(recording_files(tmp_path / d, c.key)[0]) for d in ("local", "remote"))
    assert sorted(local.trials) == sorted(remote.trials) and len(local.trials) == 2
    for r in local.trials:
        for field in ("trial", "steps", "returns", "end"):
            np.testing.assert_array_equal(getattr(local.trials[r], field), getattr(remote.trials[r], field))
    assert local.trajectory_keys() == remote.trajectory_keys() and len(local.trajectory_keys()) == 6
    for k in local.trajectory_keys():
        np.testing.assert_array_equal(local.trajectory(*k), remote.trajectory(*k))
    assert [(s.run, s.trial) for s in local.weights] == [(s.run, s.trial) for s in remote.weights]
    for a, b in zip(local.weights, remote.weights):
        np.testing.assert_array_equal(a.weights, b.weights)


def test_a_task_deletes_what_killed_tasks_left_in_its_scratch_directory(tiny, tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    orphan = tmp_path / f"{ray_backend.SCRATCH_PREFIX}{dead.pid}-abc"
    alive = tmp_path / f"{ray_backend.SCRATCH_PREFIX}{os.getpid()}-def"
    for d in (orphan, alive):
        d.mkdir()
        (d / "x.mcap").write_bytes(b"partial")
    c = plan(load_sweep(tiny))[0]
    reply = run_batch_here(encode_batch([c, c], [0, 1], record=True, snapshot_every=0), tmp_path)
    assert len(reply["files"][c.key]) == 1
    assert not orphan.exists() and alive.exists()
    left = sorted(p.name for p in tmp_path.glob(ray_backend.SCRATCH_PREFIX + "*"))
    assert left == [alive.name]  # the task's own directory is gone too


def test_a_task_refuses_a_cell_its_code_fingerprints_otherwise(tiny):
    sweep = load_sweep(tiny)
    c = dataclasses.replace(plan(sweep)[0], fingerprint="0" * 16)
    reply = run_batch_here(encode_batch([c], [0], record=False, snapshot_every=0))
    assert reply["outcomes"] == [] and "fingerprint" in reply["refused"] and "0" * 16 in reply["refused"]


# ----------------------------------------------------------------------------- concurrent execution


class OutOfOrderBackend:
    """A :class:`~sutton_rl.sweep.execute.ConcurrentBackend` finishing the newest batch first."""

    name = "out-of-order"
    whole_cells = False
    slots = 3

    def __init__(self, tamper: str | None = None) -> None:
        self.fast = FastBackend(threads=1)
        self.pending: dict[int, tuple[list, list]] = {}
        self.most = 0
        self.submitted = 0
        self.tamper = tamper

    def submit(self, cells, run_indices):
        self.submitted += 1
        token = ("batch", self.submitted)  # any hashable token
        self.pending[token] = (list(cells), list(run_indices))
        self.most = max(self.most, len(self.pending))
        return token

    def collect(self):
        token = list(self.pending)[-1]
        got = self.fast.run_batch(*self.pending.pop(token))
        if self.tamper is not None:
            got = [dataclasses.replace(o, fingerprint=self.tamper) for o in got]
        return token, got

    def run_batch(self, cells, run_indices):
        raise AssertionError("a concurrent backend is driven through submit/collect")

    def close(self):
        self.fast.close()


def test_a_concurrent_backend_keeps_its_slots_full_and_gives_the_serial_results(tmp_path):
    sweep = sweep_from_dict(dict(TINY, alphas=[0.5, 1.0, 1.5], runs=3), ROOT)
    with FastBackend(threads=1) as fb, Journal(tmp_path / "serial", "t") as j:
        serial = execute(sweep, fb, j)
    be = OutOfOrderBackend()
    with Journal(tmp_path / "conc", "t") as j:
        conc = execute(sweep, be, j)
    assert be.most == 3 and conc.new_runs == 9
    assert sorted(conc.outcomes) == sorted(serial.outcomes)
    assert all(_same(conc.outcomes[k], serial.outcomes[k]) for k in serial.outcomes)
    assert (tmp_path / "conc" / "journal.jsonl").read_text().count("\n") == 1 + 9


def test_an_outcome_with_another_fingerprint_is_not_journaled(tmp_path):
    sweep = sweep_from_dict(TINY, ROOT)
    with Journal(tmp_path / "j", "t") as j, pytest.raises(SweepError, match="fingerprint f{16}.*not journaled"):
        execute(sweep, OutOfOrderBackend(tamper="f" * 16), j)
    assert (tmp_path / "j" / "journal.jsonl").read_text().count("\n") == 1  # the header only
