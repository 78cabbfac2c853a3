"""The one lifecycle helper's bounded end: a node program whose end hangs is ended, with every stack.

A process of its own runs :func:`sutton_rl.ros.main.run_node` in its main thread (the only
place the bound is armed) on a node whose ``destroy_node`` blocks, as a Fast DDS deadlock in
entity destruction would (a fresh clone's make test: a learner SIGKILLed 15 s after its
SIGINT, its weights saved), or that hangs after ``run_node`` returned, as the interpreter's
shutdown or a static destructor could.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sutton_rl.ros.main import FLUSH_TIMEOUT_S

ROOT = Path(__file__).resolve().parents[2]

PROGRAM = """\
import ctypes, sys, time
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sutton_rl.ros.main import run_node

block, how, after, bound = float(sys.argv[1]), sys.argv[2], float(sys.argv[3]), float(sys.argv[4])

class Stuck(Node):
    def destroy_node(self):
        print("destroying", flush=True)
        if how == "gil":  # a C call that keeps the GIL, as a deadlock inside the middleware could
            ctypes.PyDLL(None).sleep(int(block))
        else:
            time.sleep(block)
        return super().destroy_node()

status = run_node("stuck", [], lambda ctx: Stuck("stuck_teardown_node", context=ctx), SingleThreadedExecutor,
                  done=lambda _: True, teardown_timeout=None if bound < 0 else bound)
print("returned", flush=True)
time.sleep(after)  # what follows run_node: the interpreter's shutdown, static destructors
sys.exit(status)
"""


def _run(block_s: float, how: str = "python", after_s: float = 0.0,
         bound_s: float = 1.0) -> tuple[subprocess.CompletedProcess, float]:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-c", PROGRAM, str(block_s), how, str(after_s), str(bound_s)], env=env,
                         capture_output=True, text=True, timeout=120)
    return res, time.monotonic() - t0


@pytest.mark.slow  # each waits out the bound and the flush: ~4 s
@pytest.mark.parametrize("how", ["python", "gil"])
def test_a_teardown_that_hangs_ends_with_every_stack_and_status_1(how):
    res, took = _run(block_s=60.0, how=how)
    assert res.returncode == 1, res
    assert "destroying" in res.stdout and "returned" not in res.stdout, res
    assert "Timeout (" in res.stderr and "in destroy_node" in res.stderr, res.stderr
    assert took < FLUSH_TIMEOUT_S + 1.0 + 20, took  # the bound, not the 60 s block


def test_a_process_that_hangs_after_its_teardown_is_ended_by_sigalrm():
    res, took = _run(block_s=0.0, after_s=60.0)
    assert res.returncode == -signal.SIGALRM, res
    assert "returned" in res.stdout and "Timeout" not in res.stderr, res
    assert took < 30, took


@pytest.mark.parametrize("block_s, after_s", [(0.0, 0.0), (0.3, 0.3)])
def test_an_end_within_the_bound_changes_nothing(block_s, after_s):
    res, _ = _run(block_s=block_s, after_s=after_s, bound_s=5.0)
    assert res.returncode == 0, res
    assert "returned" in res.stdout and "Timeout" not in res.stderr, res


@pytest.mark.slow  # a 4 s teardown waited out
def test_unbounded_without_a_timeout():
    """``teardown_timeout`` None (the default: programs whose end writes files) leaves the end as it was."""
    res, _ = _run(block_s=4.0, bound_s=-1.0)
    assert res.returncode == 0 and "Timeout" not in res.stderr, res
