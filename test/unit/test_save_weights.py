"""A failed or killed ``save_weights`` leaves the previous weights loadable (issue 18, measured case 1).

On 7adfb39 ``save_weights`` opened ``weights_out`` in place (``open(path, "wb")``, then
``np.savez``): a full disk or a kill during the save left a torn zip where loadable weights
had been.  Here: a disk that fills (a real small tmpfs, and a failure injected between the
write and the rename) and a SIGKILL in the middle of the write.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sutton_rl import files
from sutton_rl.experiment import load_experiment
from sutton_rl.files import WriteFailed
from sutton_rl.learner import LearnerConfig, load_weights, save_weights

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "support"))
from small_disk import fill, small_tmpfs  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _cfg() -> LearnerConfig:
    exp = load_experiment(str(ROOT / "config" / "mountain_car.yaml"))
    return LearnerConfig(task=exp.task, agent=exp.agent)


def test_a_failure_between_write_and_rename_leaves_the_previous_weights(tmp_path, monkeypatch):
    cfg = _cfg()
    path = tmp_path / "w.npz"
    old = np.arange(12.0).reshape(4, 3)
    save_weights(str(path), old, cfg)

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(files.os, "replace", full)
    with pytest.raises(WriteFailed) as err:
        save_weights(str(path), old + 1, cfg)
    monkeypatch.undo()
    assert str(err.value).startswith(f"cannot write weights to {path}: No space left on device (")
    np.testing.assert_array_equal(load_weights(str(path), (4, 3)), old)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.npz"]


def test_a_full_tmpfs_leaves_the_previous_weights(tmp_path):
    cfg = _cfg()
    big = np.random.default_rng(1).standard_normal((40_000, 3))  # ~1 MB: does not fit in what is left
    with small_tmpfs(tmp_path / "disk", 2 << 20) as disk:
        path = disk / "w.npz"
        save_weights(str(path), big, cfg)
        fill(disk)
        with pytest.raises(WriteFailed) as err:
            save_weights(str(path), big + 1, cfg)
        assert "No space left on device" in str(err.value) and "bytes free" in str(err.value)
        assert err.value.errno == errno.ENOSPC
        np.testing.assert_array_equal(load_weights(str(path), big.shape), big)
        assert not [p for p in disk.iterdir() if p.name.endswith(".part")]


KILLED = """\
import sys, time
import numpy as np
from sutton_rl.experiment import load_experiment
from sutton_rl.learner import LearnerConfig, save_weights

exp = load_experiment(sys.argv[2])

def slow_savez(fh, **arrays):  # the first bytes of the zip, then the kill comes
    fh.write(b"PK\\x03\\x04" + bytes(20000))
    fh.flush()
    print("writing", flush=True)
    time.sleep(60)

np.savez = slow_savez
save_weights(sys.argv[1], np.full((4, 3), 7.0), LearnerConfig(task=exp.task, agent=exp.agent))
"""


def test_a_kill_during_the_save_leaves_the_previous_weights(tmp_path):
    cfg = _cfg()
    path = tmp_path / "w.npz"
    old = np.arange(12.0).reshape(4, 3)
    save_weights(str(path), old, cfg)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", KILLED, str(path), str(ROOT / "config" / "mountain_car.yaml")], stdout=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 60
        line = proc.stdout.readline()
        assert line.strip() == "writing" and time.monotonic() < deadline
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
    np.testing.assert_array_equal(load_weights(str(path), (4, 3)), old)
    # A killed writer leaves its temporary file (named for its target), never a torn target.
    assert [p.name for p in tmp_path.iterdir() if p.name != "w.npz"] == [
        p.name for p in tmp_path.glob(".w.npz.*" + files.PART_SUFFIX)]
