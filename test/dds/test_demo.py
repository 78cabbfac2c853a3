"""The README's main job, end to end: ``sutton-rl demo`` over real DDS, recorded, analysed."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sutton_rl.processes import Child, start
from sutton_rl.ros.domain import DomainLock, lock_dir

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.requires_ros
def test_demo_runs_records_and_draws(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "sutton_rl.apps.cli", "demo", "--trials", "6", "--out", str(out)],
        capture_output=True, text=True, timeout=300, env=env, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "identical steps per trial" in proc.stdout
    assert "6 trials (6 per run)" in proc.stdout, proc.stdout[-2000:]
    assert list((out / "mcap").glob("*.mcap"))
    assert (out / "figures" / "learning_curves_mountain_car.png").stat().st_size > 10_000
    assert (out / "weights.npz").exists()
    assert "did not say" not in proc.stdout and "run ended after" not in proc.stdout, proc.stdout[-2000:]
    assert list((out / "figures").glob("value*.png")), sorted(p.name for p in (out / "figures").iterdir())


def test_demo_inprocess_needs_no_ros(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(
        [sys.executable, "-m", "sutton_rl.apps.cli", "demo", "--inprocess", "--trials", "20", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300, env=env, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "in-process runner: steps per trial, 20 trials" in proc.stdout


# --- The demo stopped by a signal (issue 18, case 8) ---------------------------------------------------------------

#: The demo's line naming its processes and its domain.
_PROCESSES = re.compile(r"processes: plant \(pid (\d+)\), learner \(pid (\d+)\), recorder \(pid (\d+)\); "
                        r"ROS_DOMAIN_ID=(\d+)")
#: Generous bounds for a loaded 2-core machine: the demo's start-up and first trial; its processes' end.
START_S, END_S = 180.0, 60.0
#: Enough trials that the run is still going when the signal comes, during its first trial (the first
#: trials take hundreds of steps, seconds over DDS; the demo's in-process run of them takes a second).
TRIALS = 20
_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _start_time(pid: int) -> int | None:
    """The process's start time (clock ticks since boot: PID reuse proof), None once it has ended.

    Ended: every thread a zombie.  The main thread alone is not enough: it can end first,
    and the process's files (the lock among them) are closed only when its last thread ends.
    """
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        states = []
        for task in Path(f"/proc/{pid}/task").iterdir():
            try:
                t = task.joinpath("stat").read_text()
            except (FileNotFoundError, ProcessLookupError):
                continue
            states.append(t[t.rindex(")") + 2])
    except (FileNotFoundError, ProcessLookupError):
        return None
    if all(state in "ZX" for state in states):
        return None
    return int(stat[stat.rindex(")") + 2:].split()[19])


def _parent(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat[stat.rindex(")") + 2:].split()[1])


def _holders(dom: int) -> list[str]:
    """The processes with the domain's lock file open (for a failure's message)."""
    lock = os.path.realpath(lock_dir() / f"{dom}.lock")
    found = []
    for fd in Path("/proc").glob("[0-9]*/fd/*"):
        try:
            if os.readlink(fd) == lock:
                pid = fd.parts[2]
                found.append(f"{pid}: {Path(f'/proc/{pid}/cmdline').read_bytes().replace(bytes(1), b' ')[:200]!r}")
        except OSError:
            continue
    return found


def _wait_learning(demo: Child, out: Path) -> tuple[dict[str, int], int]:
    """The demo's processes (name -> PID) and domain, once the run's steps are being recorded."""
    end = time.monotonic() + START_S
    while True:
        text = demo.output()
        m = _PROCESSES.search(text)
        if m and (out / "recorder.log").exists() and "first message on /state" in (out / "recorder.log").read_text():
            pids = dict(zip(("plant", "learner", "recorder"), map(int, m.groups()[:3])))
            return pids, int(m.group(4))
        assert demo.poll() is None, f"the demo exited with {demo.returncode} before learning:\n{text[-3000:]}"
        assert time.monotonic() < end, f"no step was recorded within {START_S:g} s:\n{text[-3000:]}"
        time.sleep(0.05)


def _folder_free(out: Path) -> bool:
    """Whether the demo's output folder lock (``sutton_rl.lock``, an flock) could be taken now (then released)."""
    import fcntl

    with open(out / "sutton_rl.lock", "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False
        fcntl.flock(fh, fcntl.LOCK_UN)
        return True


@pytest.mark.requires_ros
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGKILL],
                         ids=lambda s: signal.Signals(s).name)
def test_a_signalled_demo_takes_its_processes_and_keeps_its_domain_until_they_are_gone(tmp_path, sig):
    """Any signal, SIGKILL included, ends the plant, learner and recorder; the domain stays locked until then.

    SIGINT (Ctrl-C: the terminal signals the demo's process group, its processes lead their
    own sessions), SIGTERM and SIGHUP end the demo in order: its processes are gone when it
    exits, it says in one line what it kept, its status is 128 + the signal.  After SIGKILL
    they end by the parent-death signal.  Either way the recording is closed, the weights are
    saved, and the domain lock is not free while any of them lives, and free once they are gone.
    """
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), PYTHONUNBUFFERED="1")
    out = tmp_path / "demo"
    demo = start([sys.executable, "-m", "sutton_rl.apps.cli", "demo", "--trials", str(TRIALS), "--out", str(out)],
                 tmp_path / "demo.out", env=env, cwd=ROOT)
    pids: dict[str, int] = {}
    born: dict[str, int | None] = {}
    try:
        pids, dom = _wait_learning(demo, out)
        born = {name: _start_time(pid) for name, pid in pids.items()}
        assert all(born.values()) and {_parent(pid) for pid in pids.values()} == {demo.pid}, (pids, born)
        assert "done:" not in (out / "learner.log").read_text(), "the run ended before the signal: raise TRIALS"
        assert not DomainLock.is_free(dom)

        def alive() -> list[str]:
            return [name for name, pid in pids.items() if _start_time(pid) == born[name]]

        demo.send(sig)  # the demo's process group: the demo alone (as a terminal's Ctrl-C reaches it)
        end = time.monotonic() + END_S
        while True:
            # First the lock and the demo, then its processes: one alive now was alive then.
            free, folder_free = DomainLock.is_free(dom), _folder_free(out)
            demo_gone = demo.poll() is not None
            living = alive()
            assert not (free and living), f"the domain lock was free while the {living} still ran"
            assert not (folder_free and living), f"the folder's lock was free while the {living} still wrote into it"
            assert not (demo_gone and living and sig != signal.SIGKILL), f"the demo exited before its {living}"
            if demo_gone and not living:
                break
            assert time.monotonic() < end, f"still running {END_S:g} s after {sig!r}: {living}, demo {demo.poll()}"
            time.sleep(0.02)
        assert DomainLock.is_free(dom), _holders(dom)
        text = demo.output()
        if sig == signal.SIGKILL:
            assert demo.returncode == -signal.SIGKILL
        else:
            assert demo.returncode == 128 + sig, text[-3000:]
            name = signal.Signals(sig).name
            said = [line for line in text.splitlines() if line.startswith(f"demo: stopped by {name}")]
            assert len(said) == 1 and "kept: the recording " in said[0] and "the weights " in said[0], text[-3000:]
            assert "Traceback" not in text, text[-3000:]
        recordings = list((out / "mcap").glob("*.mcap"))
        assert len(recordings) == 1 and recordings[0].read_bytes().endswith(_MCAP_MAGIC), recordings  # closed
        assert (out / "weights.npz").stat().st_size > 0  # the stopped run's, saved by the learner's clean end
    finally:
        demo.stop(grace=10.0)
        for name, pid in pids.items():  # the old code's orphans: they would learn on for minutes
            if _start_time(pid) == born.get(name):
                os.kill(pid, signal.SIGKILL)
