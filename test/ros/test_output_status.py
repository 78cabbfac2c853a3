"""A node that could not write an output it was asked for exits with status 3 (issue 18, item 1).

Measured on 7adfb39: a learner whose ``weights_out`` is on a full disk logged ``ERROR cannot
save weights … [Errno 28]``, exited 0, and the weights file that loaded before the run was a
torn zip.  Now the save is atomic (the previous file stays loadable), the failure is one line
naming the path, the free bytes and what, and the program's status is
:data:`sutton_rl.ros.main.EXIT_OUTPUT_FAILED`.  The learner runs through ``run_node``, as its
program does, with a plant node spun beside it on the same private context.
"""

from __future__ import annotations

import contextlib
import errno
import os
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.requires_ros

rclpy = pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "support"))
from small_disk import fill, small_tmpfs  # noqa: E402

from sutton_rl import learner as core_learner  # noqa: E402
from sutton_rl.files import atomic_open  # noqa: E402
from sutton_rl.ros.main import EXIT_OUTPUT_FAILED, output_not_written, run_node  # noqa: E402


def test_run_node_exits_with_the_output_status_after_output_not_written():
    from rclpy.node import Node

    said: list[str] = []

    def make(ctx):
        node = Node("output_status_probe", context=ctx)
        node.get_logger().error = said.append
        output_not_written(node, "cannot write weights to /x/w.npz: No space left on device (0 bytes free); ...")
        return node

    assert run_node("probe", [], make, SingleThreadedExecutor, done=lambda _: True) == EXIT_OUTPUT_FAILED
    assert said == ["cannot write weights to /x/w.npz: No space left on device (0 bytes free); ..."]
    assert run_node("probe", [], lambda ctx: Node("output_status_ok", context=ctx), SingleThreadedExecutor,
                    done=lambda _: True) == 0


def _run_learner(weights_out: Path, said: list[str]) -> int:
    """One 2-trial run of the learner program's run_node, a plant beside it; its exit status."""
    from rclpy.experimental import EventsExecutor

    from sutton_rl.ros import learner as node_learner
    from sutton_rl.ros.plant import PlantNode

    side: list = []

    def make(ctx):
        plant = PlantNode(context=ctx, parameter_overrides=[Parameter("task", value="mountain_car"),
                                                            Parameter("seed", value=3)])
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(plant)
        thread = threading.Thread(target=_spin, args=(ex,), daemon=True)
        thread.start()
        side.extend([plant, ex, thread])
        node = node_learner.LearnerNode(context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in {"seed": 3, "trials": 2, "max_steps": 200, "exit_on_done": True,
                                                "weights_out": str(weights_out)}.items()])
        logger = node.get_logger()
        error = logger.error

        def spy(msg, *a, **k):
            said.append(str(msg))
            return error(msg, *a, **k)

        logger.error = spy
        return node

    try:
        return run_node("sutton-rl learner", [], make, EventsExecutor, done=lambda n: n.finished,
                        finish=node_learner.finish, errors=(ValueError,))
    finally:
        if side:
            plant, ex, thread = side
            ex.shutdown()
            thread.join(10)
            plant.destroy_node()


def _spin(ex) -> None:
    from rclpy.executors import ExternalShutdownException

    with contextlib.suppress(ExternalShutdownException):  # run_node shut the context down: the plant ends too
        ex.spin()


def _loads(path: Path) -> np.ndarray:
    data = np.load(path, allow_pickle=False)
    with data:
        return np.array(data["weights"])


@pytest.mark.slow  # a learner process: ~3 s each
@pytest.mark.parametrize("disk", ["tmpfs", "injected"])
def test_a_full_disk_leaves_the_previous_weights_and_the_learner_exits_3(tmp_path, monkeypatch, disk):
    def full_save(path, what, write):  # the real helper, on a disk that fills during the write
        with atomic_open(path, what) as fh:
            write(fh)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    (tmp_path / "disk").mkdir()
    with small_tmpfs(tmp_path / "disk", 4 << 20) if disk == "tmpfs" else contextlib.nullcontext(tmp_path / "disk") as where:
        weights = where / "w.npz"
        said: list[str] = []
        assert _run_learner(weights, said) == 0, said  # a run that saves: the previous weights
        before = weights.read_bytes()
        previous = _loads(weights)
        if disk == "tmpfs":
            fill(where)
        else:
            monkeypatch.setattr(core_learner, "atomic_write_with", full_save)
        said.clear()
        assert _run_learner(weights, said) == EXIT_OUTPUT_FAILED, said
        (line,) = [s for s in said if "cannot write weights" in s]
        assert line.startswith(f"cannot write weights to {weights}: No space left on device (")
        assert "bytes free" in line and "unchanged" in line and "\n" not in line
        assert weights.read_bytes() == before  # untouched, and loadable
        np.testing.assert_array_equal(_loads(weights), previous)
        assert not [p for p in where.iterdir() if p.name.endswith(".part")]
