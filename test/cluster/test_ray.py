"""Fast mode on Ray gives local fast mode's results and recordings: a local instance, a killed
manager, bad addresses, a node with other versions, and sweeps submitted as Ray jobs
(``--submit``) to two nodes in network namespaces from a third: stopped with ``ray job stop``
and resumed, and with a node killed mid-sweep.

Every Ray process is started here (a local instance by the backend, ``ray start`` nodes by
the tests through :mod:`sutton_rl.processes`) and ended by its PID; the network-namespace
test keeps all its traffic inside namespaces it makes and deletes.  A local Ray instance
takes 5-15 s to start on two loaded cores, so these tests are kept out of ``make test-fast``.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

ray = pytest.importorskip("ray", reason='needs Ray: pip install "sutton_rl[ray]"')

from ray_cluster import (  # noqa: E402  (test/support)
    Namespaces,
    assert_same_records,
    cmdline,
    comm,
    netns_unavailable,
    session_members,
    short_tmp,
    start_node,
    trial_records,
)

from sutton_rl import __version__, contract  # noqa: E402
from sutton_rl.processes import start, stop_all  # noqa: E402
from sutton_rl.ros import experiment_manager  # noqa: E402
from sutton_rl.sweep.journal import JOURNAL_NAME  # noqa: E402
from sutton_rl.sweep.plan import RunOutcome  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
MC = str(ROOT / "config" / "mountain_car.yaml")
#: Four cells, one task each when recording.
TINY = {"name": "tiny", "tasks": [{"experiment": MC, "variant": "figure6"}], "traces": ["replace"],
        "lambdas": [0.9], "alphas": [0.5, 1.0, 1.5, 2.0], "runs": 4, "trials": 5, "max_steps": 2000,
        "seed": 1996, "batch_runs": 8}
#: Long enough to be killed in the middle: 8 cells of 8 runs of 20 trials.
MID = dict(TINY, name="mid", alphas=[0.3, 0.5, 0.7, 0.9, 1.1, 1.3, 1.5, 1.7], runs=8, trials=20)
#: Long enough for `ray job stop` (a CLI that takes seconds to start) to come mid-sweep: 48 cells of 8 runs
#: of 40 trials (MID ran in 6.4 s as a job: over before the stop; 16 cells were over too on a quiet machine
#: once the core was 1.9x faster).
LONG = dict(MID, name="long", lambdas=[0.0, 0.5, 0.9], alphas=[round(0.2 + 0.1 * k, 1) for k in range(16)],
            trials=40)
LONG_RUNS = 3 * 16 * 8
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           RAY_USAGE_STATS_ENABLED="0")
CLI = [sys.executable, "-m", "sutton_rl.apps.cli", "sweep"]


def _file(directory: Path, data: dict) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("sweeps")
    return {"tiny": _file(d, TINY), "mid": _file(d, MID), "long": _file(d, LONG)}


@pytest.fixture(scope="module")
def fast(files, tmp_path_factory) -> dict[str, Path]:
    """Local fast mode's output directory of each sweep (recording on)."""
    out = {}
    for name, f in files.items():
        d = tmp_path_factory.mktemp(f"fast_{name}")
        assert experiment_manager.main([str(f), "--out", str(d), "--quiet", "--no-figures"]) == 0
        out[name] = d
    return out


def _journal(d: Path) -> list[RunOutcome]:
    return [RunOutcome.from_json(line) for line in (d / JOURNAL_NAME).read_text().splitlines()[1:]]


def _assert_equal_to_fast(d: Path, fast_dir: Path) -> None:
    """results.csv and best_alpha.csv byte for byte, the journal run for run, recordings trial for trial."""
    for name in ("results.csv", "best_alpha.csv"):
        assert (d / name).read_bytes() == (fast_dir / name).read_bytes(), name
    want = {(o.cell, o.run): o.to_json() for o in _journal(fast_dir)}
    assert {(o.cell, o.run): o.to_json() for o in _journal(d)} == want
    assert_same_records(trial_records(d / "recordings"), trial_records(fast_dir / "recordings"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ----------------------------------------------------------------------------- a local instance


def test_local_ray_instance_equals_local_fast_mode(files, fast, tmp_path, capsys):
    out = tmp_path / "ray"
    assert experiment_manager.main([str(files["tiny"]), "--ray", "--threads", "2", "--out", str(out),
                                    "--no-figures"]) == 0
    cap = capsys.readouterr()
    assert "16 runs run now" in cap.out and re.search(r"ray: batches per node: \S+ 4\b", cap.out), cap.out
    assert "tiny on ray (1 node, 2 CPUs): 16/16 runs" in cap.err, cap.err
    # Ray's own lines go to a file, named in one line; none reaches the terminal.
    log = re.search(r"on every node; Ray's own log: (\S+)", cap.err)
    assert log and Path(log.group(1)).is_file(), cap.err
    assert "Started a local Ray instance" not in cap.out + cap.err and " INFO " not in cap.out + cap.err, cap
    assert not ray.is_initialized()  # the backend left: the local instance is gone
    _assert_equal_to_fast(out, fast["tiny"])


def test_a_manager_killed_with_sigkill_resumes_to_the_same_results(files, fast, tmp_path, capsys):
    out = tmp_path / "killed"
    journal = out / JOURNAL_NAME
    total = 8 * 8
    child = start([*CLI, str(files["mid"]), "--ray", "--out", str(out), "--quiet", "--no-figures"],
                  tmp_path / "killed.log", env=ENV, cwd=ROOT)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and child.poll() is None:
            if journal.exists() and journal.read_text().count("\n") > 1:
                break
            time.sleep(0.005)
        assert child.poll() is None, f"the sweep ended before it could be killed: {child.output()}"
        child.send(signal.SIGKILL)  # the manager and the Ray instance it started
        child.wait(timeout=60)
    finally:
        child.stop(grace=5.0)
    killed_at = len(_journal(out))
    assert 0 < killed_at < total, killed_at
    end = time.monotonic() + 120  # Ray's workers follow their raylet out: nothing of it stays
    while session_members(child.pid) and time.monotonic() < end:
        time.sleep(0.5)
    assert not session_members(child.pid), [cmdline(p) for p in session_members(child.pid)]

    assert experiment_manager.main([str(files["mid"]), "--ray", "--out", str(out), "--quiet", "--no-figures"]) == 0
    said = capsys.readouterr().out
    done = re.search(r"(\d+) runs run now, (\d+) from the journal", said)
    assert done and int(done.group(1)) + int(done.group(2)) == total and int(done.group(2)) == killed_at, said
    assert not list((out / "recordings").glob("*.part"))
    # A cell journaled before the kill is not run again; a cell not journaled is recorded anew
    # (its old file replaced), so every trial is in the recordings once and equals fast mode's.
    lines = _journal(out)
    assert len(lines) == total and len({(o.cell, o.run) for o in lines}) == total
    _assert_equal_to_fast(out, fast["mid"])


def _descendants(pid: int) -> list[int]:
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            kids.setdefault(int(stat[stat.rindex(")") + 2:].split()[1]), []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        for k in kids.get(todo.pop(), []):
            out.append(k)
            todo.append(k)
    return out


def test_the_backend_retries_a_killed_worker_and_keeps_a_recorded_cell_whole(files, fast, tmp_path):
    from sutton_rl.sweep.plan import plan
    from sutton_rl.sweep.ray_backend import RayBackend, RayConfig
    from sutton_rl.sweep.spec import SweepError, load_sweep

    cells = plan(load_sweep(files["mid"]))
    want = {(o.cell, o.run): o.to_json() for o in _journal(fast["mid"])}
    with RayBackend(RayConfig(cpus=1), recordings=tmp_path / "rec") as be:
        assert be.slots == 2 and be.whole_cells and be.progress_note == " on ray (1 node, 1 CPU)"
        got = be.run_batch([cells[0]] * 8, list(range(8)))  # the plain Backend call
        assert {(o.cell, o.run): o.to_json() for o in got} == {k: v for k, v in want.items() if k[0] == cells[0].key}
        assert len(list((tmp_path / "rec").glob("*.mcap"))) == 1
        # A task's worker process killed while it runs: Ray runs the task again.
        be.submit([cells[1]] * 8, list(range(8)))
        end, killed = time.monotonic() + 120, None
        while killed is None and time.monotonic() < end:
            running = [p for p in _descendants(os.getpid()) if cmdline(p).startswith(f"ray::sweep {cells[1].key}")]
            if running:
                os.kill(running[0], signal.SIGKILL)
                killed = running[0]
            time.sleep(0.01)
        assert killed is not None, "the task never ran"
        _, got = be.collect()
        assert be.last_worker is not None and be.last_worker[1] != killed  # run again by another worker
        assert {(o.cell, o.run): o.to_json() for o in got} == {k: v for k, v in want.items() if k[0] == cells[1].key}
        with pytest.raises(SweepError, match="runs a cell's runs 0..7 together"):
            be.submit([cells[2]] * 2, [0, 1])
    assert not ray.is_initialized()
    be.close()  # idempotent
    assert_same_records(trial_records(tmp_path / "rec"),
                        {k: v for k, v in trial_records(fast["mid"] / "recordings").items()
                         if k in (cells[0].key, cells[1].key)})


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("listening", [False, True], ids=["closed-port", "not-ray"])
def test_an_unreachable_address_is_refused_in_one_line_within_30_s(files, tmp_path, listening):
    """Nothing listens at the address, or something that is not Ray does (where Ray itself would hang)."""
    out = tmp_path / "out"
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        if listening:
            server.listen(16)  # accepts connections (the kernel's backlog) and never answers
        t0 = time.monotonic()
        res = subprocess.run([*CLI, str(files["tiny"]), "--ray", f"127.0.0.1:{server.getsockname()[1]}",
                              "--out", str(out)], env=ENV, cwd=tmp_path, capture_output=True, text=True, timeout=120)
        took = time.monotonic() - t0
    assert res.returncode == 1, res
    assert res.stderr.count("\n") == 1 and "ray:" in res.stderr and "127.0.0.1" in res.stderr, res.stderr
    assert took < 30, took
    assert not out.exists()  # nothing journaled


def _other_version(directory: Path) -> Path:
    """A copy of this sutton_rl that says it is version 0.0.0.other with contract version 99."""
    pkg = directory / "sutton_rl"
    shutil.copytree(ROOT / "sutton_rl", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    init = pkg / "__init__.py"
    init.write_text(re.sub(r"__version__ = .*", "__version__ = '0.0.0.other'", init.read_text()))
    c = pkg / "contract.py"
    c.write_text(re.sub(r"^CONTRACT_VERSION = \d+", "CONTRACT_VERSION = 99", c.read_text(), flags=re.M))
    return directory


def test_a_node_with_another_version_is_refused_naming_both(files, tmp_path):
    fake = _other_version(tmp_path / "other")
    port = _free_port()
    temp = short_tmp("srlv")
    # The dashboard agent's port too: its default (52365) is fixed, and another test session's
    # head on this machine would hold it.
    head = start_node(["--head", f"--port={port}", f"--dashboard-agent-listen-port={_free_port()}",
                       "--node-ip-address=127.0.0.1", "--num-cpus=1",
                       "--include-dashboard=false", f"--temp-dir={temp}"], tmp_path / "head.log",
                      env={"PYTHONPATH": str(fake)})
    try:
        out = tmp_path / "out"
        res = subprocess.run([*CLI, str(files["tiny"]), "--ray", f"127.0.0.1:{port}", "--out", str(out)],
                             env=ENV, cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert res.returncode == 1, res
        err = res.stderr
        assert err.count("\n") == 1, err
        assert "runs sutton_rl 0.0.0.other (contract version 99)" in err, err
        assert f"this manager runs sutton_rl {__version__} (contract version {contract.CONTRACT_VERSION})" in err
        assert not out.exists()
    finally:
        head.stop(grace=15.0, sig=signal.SIGTERM)  # what `ray start --block` ends on
        shutil.rmtree(temp, ignore_errors=True)


# ----------------------------------------------------------------------------- two network stacks


HEAD, WORK, USER = "10.213.0.1", "10.213.0.2", "10.213.0.3"
JOBS = f"http://{HEAD}:8265"
#: The head runs the job's entrypoint (``python -m sutton_rl.apps.cli ...``) with its PATH: this venv's first.
HEAD_ENV = {"PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
            "PYTHONPATH": ENV["PYTHONPATH"]}


@pytest.fixture()
def cluster(tmp_path):
    """A Ray head (its job server on 10.213.0.1:8265) and a worker node (10.213.0.2), each in its own network
    namespace, and a third namespace (10.213.0.3) the sweeps are submitted from."""
    why = netns_unavailable()
    if why:
        pytest.skip(why)
    temps = [short_tmp("srlh"), short_tmp("srlw")]
    nodes = []
    with Namespaces({"head": HEAD, "work": WORK, "user": USER}) as ns:
        try:
            nodes.append(start_node(["--head", "--port=6379", f"--node-ip-address={HEAD}", "--num-cpus=1",
                                     f"--dashboard-host={HEAD}", "--dashboard-port=8265", f"--temp-dir={temps[0]}"],
                                    tmp_path / "head.log", prefix=ns.exec_prefix("head"), env=HEAD_ENV))
            nodes.append(start_node([f"--address={HEAD}:6379", f"--node-ip-address={WORK}", "--num-cpus=1",
                                     f"--temp-dir={temps[1]}"], tmp_path / "work.log", prefix=ns.exec_prefix("work"),
                                    env=HEAD_ENV))
            _wait_for_job_server(ns)
            yield ns
        finally:
            stop_all(nodes, grace=15.0, sig=signal.SIGTERM)  # what `ray start --block` ends on
            ns.close()  # whatever is left inside, by PID; then the namespaces
            for t in temps:
                shutil.rmtree(t, ignore_errors=True)
            # The scratch directory of the task killed with its node (its process is gone now).
            from sutton_rl.sweep.ray_backend import _remove_orphans

            if Path("/dev/shm").is_dir():
                _remove_orphans(Path("/dev/shm"))


def _wait_for_job_server(ns: Namespaces, timeout: float = 120.0) -> None:
    """Until the head's job server answers the submitting namespace (it comes up after 'ray start' says so)."""
    code = f"from ray.job_submission import JobSubmissionClient as C; C({JOBS!r}).list_jobs()"
    end = time.monotonic() + timeout
    while True:
        res = subprocess.run([*ns.exec_prefix("user"), sys.executable, "-c", code], env=ENV, capture_output=True,
                             text=True, timeout=120)
        if res.returncode == 0:
            return
        assert time.monotonic() < end, f"no job server at {JOBS}: {res.stderr[-2000:]}"
        time.sleep(1.0)


def _submit(ns: Namespaces, f: Path, out: Path, log: Path):
    """``sutton-rl sweep F --submit JOBS --out OUT`` from the user's namespace (Ray's token: ~/.ray/auth_token)."""
    return start([*ns.exec_prefix("user"), *CLI, str(f), "--submit", JOBS, "--out", str(out), "--quiet",
                  "--no-figures"], log, env=ENV, cwd=ROOT)


def _job_id(child) -> str:
    end = time.monotonic() + 120
    while time.monotonic() < end:
        m = re.search(r"submitted Ray job (\S+) to", child.output())
        if m:
            return m.group(1)
        assert child.poll() is None, child.output()
        time.sleep(0.05)
    raise AssertionError(f"no job id: {child.output()}")


def _journaled(out: Path) -> int:
    return len(_journal(out)) if (out / JOURNAL_NAME).exists() else 0


def test_sweeps_submitted_as_ray_jobs_across_three_network_stacks(cluster, files, fast, tmp_path):
    from sutton_rl.folder_lock import FolderLock

    ns = cluster
    # 1. Submitted from a third namespace: both nodes run batches, the results are local fast mode's.
    sub = _submit(ns, files["tiny"], tmp_path / "both", tmp_path / "both.log")
    try:
        assert sub.wait(timeout=600) == 0, sub.output()
    finally:
        sub.stop()
    said = sub.output()
    assert re.search(r"Ray job \S+: SUCCEEDED", said) and "16 runs run now" in said, said  # the job's log, followed
    per_node = dict(re.findall(r"(10\.213\.0\.\d) (\d+)", said))
    assert set(per_node) == {HEAD, WORK}, said
    _assert_equal_to_fast(tmp_path / "both", fast["tiny"])

    # 2. `ray job stop` mid-sweep (SIGTERM, SIGKILL 3 s later): the journal holds what completed, the folder's
    #    lock is free, and the same submission resumes to local fast mode's results.
    out = tmp_path / "stopped"
    sub = _submit(ns, files["long"], out, tmp_path / "stopped.log")
    try:
        job = _job_id(sub)
        end = time.monotonic() + 600
        while _journaled(out) < 8 and time.monotonic() < end and sub.poll() is None:
            time.sleep(0.01)
        assert sub.poll() is None and _journaled(out) < LONG_RUNS, sub.output()
        res = subprocess.run([*ns.exec_prefix("user"), str(Path(sys.executable).with_name("ray")), "job", "stop",
                              "--address", JOBS, job], env=ENV, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res
        assert sub.wait(timeout=120) == 1, sub.output()
    finally:
        sub.stop()
    assert re.search(r"Ray job \S+: STOPPED", sub.output()), sub.output()
    # The manager's own stop ran, not the handler ray.init installs (it printed "*** SIGTERM received" and died).
    assert "SIGTERM received" not in sub.output(), sub.output()
    stopped_at = _journaled(out)
    assert 0 < stopped_at < LONG_RUNS, stopped_at
    with FolderLock(out, "test"):  # released by the manager (or by the kernel when it was killed)
        pass
    sub = _submit(ns, files["long"], out, tmp_path / "resumed.log")
    try:
        assert sub.wait(timeout=600) == 0, sub.output()
    finally:
        sub.stop()
    assert f"{LONG_RUNS - stopped_at} runs run now, {stopped_at} from the journal" in sub.output(), sub.output()
    _assert_equal_to_fast(out, fast["long"])

    # 3. The worker node's raylet is killed while it runs a task: Ray runs that task again on the
    #    head, and the results are still local fast mode's, every run journaled once.
    out = tmp_path / "killed"
    sub = _submit(ns, files["mid"], out, tmp_path / "killed.log")
    killed_cell = None
    try:
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and sub.poll() is None and killed_cell is None:
            tasks = [cmdline(p) for p in ns.pids("work") if cmdline(p).startswith("ray::sweep ")]
            if tasks:
                raylet = [p for p in ns.pids("work") if comm(p) == "raylet"]
                assert len(raylet) == 1, raylet
                os.kill(raylet[0], signal.SIGKILL)
                killed_cell = tasks[0].removeprefix("ray::sweep ").strip()
                journaled = _journaled(out)
            time.sleep(0.01)
        assert killed_cell is not None, f"no task ran on the worker node: {sub.output()}"
        assert journaled < 64, "the sweep was over before the node was killed"
        assert sub.wait(timeout=600) == 0, sub.output()
    finally:
        sub.stop()
    lines = _journal(out)
    assert len(lines) == 64 and len({(o.cell, o.run) for o in lines}) == 64
    assert killed_cell in {o.cell for o in lines}
    _assert_equal_to_fast(out, fast["mid"])
