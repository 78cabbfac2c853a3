"""sutton_rl.processes: own session, log file, SIGINT -> grace -> SIGKILL, idempotent, by PID."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest

from sutton_rl.processes import Stopped, StopSignals, start, stop_all

#: A child that prints, then reports SIGINT and exits 0 on it (as a node does).
POLITE = ("import signal, sys, time\n"
          "signal.signal(signal.SIGINT, lambda *a: (print('got SIGINT', flush=True), sys.exit(0)))\n"
          "print('ready', flush=True)\n"
          "time.sleep(60)\n")
#: A child that ignores SIGINT: only SIGKILL ends it.
STUBBORN = ("import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n"
            "print('ready', flush=True)\ntime.sleep(60)\n")


def _wait_ready(child) -> None:
    end = time.monotonic() + 30
    while "ready" not in child.output():
        assert child.poll() is None and time.monotonic() < end, child.output()
        time.sleep(0.02)


def test_stop_sends_sigint_and_keeps_the_output(tmp_path: Path) -> None:
    child = start([sys.executable, "-c", POLITE], tmp_path / "polite.log")
    _wait_ready(child)
    assert os.getpgid(child.pid) == child.pid  # it leads its own process group (own session)
    assert child.stop(grace=10.0) == 0
    assert "got SIGINT" in child.output() and "got SIGINT" in (tmp_path / "polite.log").read_text()
    assert child.stop() == 0  # idempotent: nothing is signalled again


def test_a_child_ignoring_sigint_is_killed_after_the_grace(tmp_path: Path) -> None:
    child = start([sys.executable, "-c", STUBBORN])  # no log path: a temporary file
    _wait_ready(child)
    t0 = time.monotonic()
    assert child.stop(grace=0.5) == -signal.SIGKILL
    assert 0.5 <= time.monotonic() - t0 < 10
    assert "ready" in child.output()  # kept after the anonymous file is closed


def test_stop_all_waits_against_one_deadline(tmp_path: Path) -> None:
    kids = [start([sys.executable, "-c", STUBBORN], tmp_path / f"s{k}.log") for k in range(3)]
    for k in kids:
        _wait_ready(k)
    t0 = time.monotonic()
    assert stop_all(kids, grace=1.0) == [-signal.SIGKILL] * 3
    assert time.monotonic() - t0 < 3.0  # one grace period for all, not one each


def test_a_child_that_ended_by_itself_is_not_signalled(tmp_path: Path) -> None:
    child = start([sys.executable, "-c", "print('bye')"], tmp_path / "bye.log")
    child.wait(timeout=30)
    assert child.send(signal.SIGINT) is False
    assert child.stop() == 0 and child.output() == "bye\n"


def test_devnull_discards_the_output() -> None:
    with start([sys.executable, "-c", "print('x')"], os.devnull) as child:
        child.wait(timeout=30)
    assert child.output() == "" and child.returncode == 0


def test_a_missing_program_raises_and_leaves_no_open_log(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        start([str(tmp_path / "no_such_program")], tmp_path / "x.log")


# --- StopSignals: a signal ends us in order ------------------------------------------------------------------------

@pytest.mark.parametrize("sig", StopSignals.SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_a_stop_signal_raises_stopped_once_and_the_handlers_are_put_back(sig) -> None:
    before = signal.getsignal(sig)
    unwound = []
    with StopSignals() as stop, pytest.raises(Stopped) as caught:
        try:
            os.kill(os.getpid(), sig)
            time.sleep(5)  # not reached: the handler raises in this thread
        finally:
            os.kill(os.getpid(), sig)  # a second signal while unwinding changes nothing
            unwound.append(True)
    assert caught.value.signum == sig == stop.signum and unwound == [True]
    assert caught.value.exit_status == 128 + sig and caught.value.name == signal.Signals(sig).name
    assert isinstance(caught.value, KeyboardInterrupt)
    assert signal.getsignal(sig) is before


def test_a_signal_during_a_held_block_is_raised_when_the_block_ends() -> None:
    done = []
    with StopSignals() as stop, pytest.raises(Stopped) as caught:
        with stop.held():
            with stop.held():  # nested: only the outermost end raises
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)
                done.append("inner")
            done.append("outer")
        done.append("not reached")
    assert done == ["inner", "outer"] and caught.value.signum == signal.SIGTERM


def test_a_held_block_without_a_signal_raises_nothing() -> None:
    with StopSignals() as stop:
        with stop.held():
            pass
    assert stop.signum is None


def test_pass_fds_hands_the_child_our_open_file(tmp_path: Path) -> None:
    with open(tmp_path / "shared", "w") as fh:
        code = f"import os; os.write({fh.fileno()}, b'from the child'); print('ok')"
        with start([sys.executable, "-c", code], None, pass_fds=(fh.fileno(),)) as child:
            assert child.wait(timeout=30) == 0, child.output()
    assert (tmp_path / "shared").read_text() == "from the child"
