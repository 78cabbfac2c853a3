"""A managed learner process driven from another process, as ``ros2 lifecycle set`` drives it (issue 20).

The test calls the learner's ``~/change_state`` and ``~/get_state`` services
(``lifecycle_msgs``), which is all ``ros2 lifecycle set``/``get`` do, so CI tests it without
the ROS tools; where ``ros2`` is installed, ``ros2 lifecycle set`` itself drives a second one.
Both nodes also take ``--ros-args --params-file`` with per-node sections and a ``/**``
section, and neither warns about the other's parameters.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sutton_rl.processes import start, stop_all

REPO_ROOT = Path(__file__).resolve().parents[2]

PARAMS = """\
/**:
  ros__parameters:
    seed: 3
    config_file: mountain_car.yaml
    trials: 0
/**/plant:
  ros__parameters:
    max_steps: 40
/**/learner:
  ros__parameters:
    managed: true
    alpha: 0.25
    weights_out: {weights}
"""


def _cli() -> list[str]:
    return [sys.executable, "-m", "sutton_rl.apps.cli"]


def _call(node, executor, srv_type, name: str, request, timeout: float = 20.0):
    client = node.create_client(srv_type, name)
    try:
        assert client.wait_for_service(timeout_sec=timeout), f"no {name}"
        future = client.call_async(request)
        end = time.monotonic() + timeout
        while not future.done():
            assert time.monotonic() < end, f"{name}: no answer"
            executor.spin_once(timeout_sec=0.05)
        return future.result()
    finally:
        node.destroy_client(client)


def test_a_managed_learner_process_through_change_state_and_get_state(ros_context, tmp_path) -> None:
    import rclpy
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger

    from sutton_rl.ros.qos import TRIAL_QOS

    ns = f"/managed{os.getpid()}"
    weights = tmp_path / "w.npz"
    params = tmp_path / "params.yaml"
    params.write_text(PARAMS.format(weights=weights))
    node = rclpy.create_node(f"lifecycle_driver_{os.getpid()}", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    summaries: list[int] = []
    node.create_subscription(Float64MultiArray, f"{ns}/trial_summary", lambda m: summaries.append(int(m.data[1])),
                             TRIAL_QOS)
    common = ["--ros-args", "-r", f"__ns:={ns}", "--params-file", str(params)]
    plant = start([*_cli(), "plant", *common], tmp_path / "plant.log", cwd=REPO_ROOT)
    learner = start([*_cli(), "learner", *common], tmp_path / "learner.log", cwd=REPO_ROOT)

    def state() -> str:
        return _call(node, executor, GetState, f"{ns}/learner/get_state", GetState.Request()).current_state.label

    def change(label: str) -> bool:
        request = ChangeState.Request(transition=Transition(label=label))
        return _call(node, executor, ChangeState, f"{ns}/learner/change_state", request).success

    def spin_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)

    try:
        assert state() == "unconfigured"
        refused = _call(node, executor, Trigger, f"{ns}/start_run", Trigger.Request())
        assert not refused.success and "managed and unconfigured" in refused.message
        assert change("configure") and state() == "inactive"
        assert change("activate") and state() == "active"
        end = time.monotonic() + 60
        while len(summaries) < 3:
            assert time.monotonic() < end, learner.output()
            assert learner.poll() is None, learner.output()
            executor.spin_once(timeout_sec=0.05)
        assert change("deactivate") and state() == "inactive"
        spin_for(0.5)
        paused = len(summaries)
        spin_for(2.0)
        assert len(summaries) == paused, "a paused learner went on"
        assert change("activate")
        end = time.monotonic() + 60
        while len(summaries) < paused + 2:
            assert time.monotonic() < end, learner.output()
            executor.spin_once(timeout_sec=0.05)
        assert change("shutdown")
        assert learner.wait(20) == 0, learner.output()
    finally:
        stop_all([learner, plant])
        executor.shutdown()
        node.destroy_node()
    out, plant_out = learner.output(), plant.output()
    assert summaries == list(range(len(summaries)))
    for text in (out, plant_out):
        assert "ignoring parameters" not in text, text  # the /** section's values of the other node
    assert "alpha=0.25" in out and "seed=3" in out, out  # the learner's own section and the shared one
    assert "max_steps 40" in plant_out, plant_out
    with np.load(weights) as data:
        assert data["weights"].any()


@pytest.mark.skipif(shutil.which("ros2") is None, reason="the ROS 2 command line tools (ros2lifecycle) are not "
                    "installed; the services they call are tested above")
def test_ros2_lifecycle_set_drives_a_managed_learner(tmp_path) -> None:
    ns = f"/managed_cli{os.getpid()}"
    learner = start([*_cli(), "learner", "--ros-args", "-r", f"__ns:={ns}", "-p", "managed:=true"],
                    tmp_path / "learner.log", cwd=REPO_ROOT)
    try:
        def ros2(*args: str) -> str:
            # --no-daemon: no ros2 daemon is left behind (every process a test starts, it ends).
            return subprocess.run(["ros2", *args, "--no-daemon"], capture_output=True, text=True, timeout=60,
                                  check=True).stdout

        end = time.monotonic() + 30
        while "unconfigured" not in (got := subprocess.run(["ros2", "lifecycle", "get", f"{ns}/learner", "--no-daemon"],
                                                           capture_output=True, text=True, timeout=60).stdout):
            assert time.monotonic() < end, got + learner.output()
            time.sleep(0.5)
        assert "Transitioning successful" in ros2("lifecycle", "set", f"{ns}/learner", "configure")
        assert "inactive" in ros2("lifecycle", "get", f"{ns}/learner")
        assert "Transitioning successful" in ros2("lifecycle", "set", f"{ns}/learner", "shutdown")
        assert learner.wait(20) == 0, learner.output()
    finally:
        stop_all([learner])
