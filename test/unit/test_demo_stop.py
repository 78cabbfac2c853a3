"""``sutton-rl demo`` ended by a signal: one line naming what this run wrote, status 128 + the signal."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from sutton_rl.apps.demo import ended_in_order


def _demo_writing(out: Path):
    """A stand-in for the demo: writes a recording, weights and a log, then is signalled by SIGINT (Ctrl-C)."""
    def demo(stop) -> int:
        (out / "mcap").mkdir()
        (out / "mcap" / "demo_1.mcap").write_bytes(b"x")
        (out / "weights.npz").write_bytes(b"x")
        (out / "learner.log").write_text("x")
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)  # not reached
        return 0
    return demo


def test_ctrl_c_says_in_one_line_what_was_kept_and_exits_130(tmp_path, capsys):
    old = tmp_path / "figures"
    old.mkdir()
    (old / "from_an_earlier_run.png").write_bytes(b"x")
    os.utime(old / "from_an_earlier_run.png", (time.time() - 3600,) * 2)  # not this run's: not named
    assert ended_in_order(tmp_path, _demo_writing(tmp_path)) == 130
    lines = capsys.readouterr().out.splitlines()
    assert lines == [f"demo: stopped by SIGINT; kept: the recording {tmp_path / 'mcap' / 'demo_1.mcap'}; "
                     f"the weights {tmp_path / 'weights.npz'}; the log {tmp_path / 'learner.log'}"]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=lambda s: signal.Signals(s).name)
def test_a_signal_before_anything_was_written_says_so(tmp_path, capsys, sig):
    def demo(stop) -> int:
        os.kill(os.getpid(), sig)
        time.sleep(5)
        return 0

    assert ended_in_order(tmp_path, demo) == 128 + sig
    assert capsys.readouterr().out == (f"demo: stopped by {signal.Signals(sig).name} before it wrote anything "
                                       f"into {tmp_path}\n")


def test_a_demo_that_ends_by_itself_keeps_its_status(tmp_path, capsys):
    assert ended_in_order(tmp_path, lambda stop: 1) == 1
    assert capsys.readouterr().out == ""
