"""``sutton_rl.processes.start(die_with_parent=True)``: a child that cannot outlive its parent (Linux)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sutton_rl import processes

pytestmark = pytest.mark.skipif(processes.PARENT_DEATH_SIGNAL is None, reason="no prctl(PR_SET_PDEATHSIG) here")

ROOT = Path(__file__).resolve().parents[2]
# A parent that starts a sleeping child with the option given, prints its PID, and sleeps.
PARENT = """
import sys, time
from sutton_rl.processes import start
child = start([sys.executable, "-c", "import time; time.sleep(120)"], None, die_with_parent=sys.argv[1] == "1")
print(child.pid, flush=True)
time.sleep(120)
"""


def _running(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "State:\tZ" not in status  # a zombie has ended


# die=False waits the full 10 s in which the child must not end: make test only.
@pytest.mark.parametrize("die", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_a_child_started_to_die_with_its_parent_ends_when_the_parent_is_killed(die):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    parent = subprocess.Popen([sys.executable, "-c", PARENT, "1" if die else "0"], stdout=subprocess.PIPE,
                              text=True, env=env)
    child = int(parent.stdout.readline())
    try:
        assert _running(child)
        parent.kill()  # SIGKILL: nothing of the parent runs any more
        parent.wait(timeout=30)
        end = time.monotonic() + 10
        while _running(child) and time.monotonic() < end:
            time.sleep(0.05)
        assert _running(child) is (not die)
    finally:
        if _running(child):
            os.kill(child, signal.SIGKILL)
        parent.stdout.close()


def test_the_signal_is_requested_in_the_child():
    code = "import ctypes; v = ctypes.c_int(); ctypes.CDLL(None).prctl(2, ctypes.byref(v)); print(v.value)"
    with processes.start([sys.executable, "-c", code], None, die_with_parent=True) as c:
        c.wait(timeout=30)
    assert int(c.output().strip()) == processes.PARENT_DEATH_SIGNAL == signal.SIGTERM
    with processes.start([sys.executable, "-c", code], None) as c:
        c.wait(timeout=30)
    assert int(c.output().strip()) == 0


# A parent that takes a domain lock, starts a sleeping child with it (parent-death signal, the lock's descriptor),
# prints the child's PID, and sleeps: the demo's processes and its domain lock (sutton_rl/ros/demo_graph.py).
LOCKING_PARENT = """
import sys, time
from sutton_rl.processes import start
from sutton_rl.ros.domain import DomainLock
lock = DomainLock.try_take(int(sys.argv[1]))
child = start([sys.executable, "-c", "import time; time.sleep(120)"], None, die_with_parent=True,
              pass_fds=(lock.fileno(),))
print(child.pid, flush=True)
time.sleep(120)
"""


def test_a_lock_shared_with_a_child_is_held_until_the_child_has_died_with_its_parent():
    from sutton_rl.ros.domain import DomainLock, lock_dir

    domain = 10_000_000 + os.getpid()  # outside the ids any ROS process takes: no one else's lock
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    parent = subprocess.Popen([sys.executable, "-c", LOCKING_PARENT, str(domain)], stdout=subprocess.PIPE,
                              text=True, env=env)
    child = int(parent.stdout.readline())
    try:
        assert not DomainLock.is_free(domain)
        os.kill(child, signal.SIGSTOP)  # stopped, the child cannot act on SIGTERM yet: the parent is gone before
        end = time.monotonic() + 10
        while "State:\tT" not in Path(f"/proc/{child}/status").read_text():  # the stop is delivered, not just sent
            assert time.monotonic() < end
            time.sleep(0.01)
        parent.kill()
        parent.wait(timeout=30)
        time.sleep(0.2)
        assert _running(child) and not DomainLock.is_free(domain)  # the parent's descriptor is closed, not the child's
        os.kill(child, signal.SIGCONT)  # now the parent-death signal it holds ends it
        end = time.monotonic() + 10
        while _running(child) and time.monotonic() < end:
            assert not DomainLock.is_free(domain) or not _running(child)
            time.sleep(0.02)
        assert not _running(child)
        end = time.monotonic() + 10  # a zombie main thread: the files close with the last thread
        while not DomainLock.is_free(domain) and time.monotonic() < end:
            time.sleep(0.02)
        assert DomainLock.is_free(domain)
    finally:
        if _running(child):
            os.kill(child, signal.SIGKILL)
        parent.stdout.close()
        (lock_dir() / f"{domain}.lock").unlink(missing_ok=True)
