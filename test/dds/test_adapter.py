"""The topic adapter over DDS: the stand-in robot's own topics served as a contract plant.

``test/support/standin_robot.py`` is mountain car behind ``sensor_msgs/JointState``,
``geometry_msgs/Twist``, ``std_srvs/Empty`` and its own ``/clock``; ``sutton-rl adapter`` with
``config/adapters/standin_mountain_car.yaml`` makes it a plant. Checked here:

* ``check-plant`` passes it: lock-step (the stand-in stepped per command) and real-time
  (the stand-in free-running, the adapter at ``rate_hz`` on the stand-in's ``/clock`` with
  ``use_sim_time:=true``), every rule PASS;
* the learner with ``config/standin_mountain_car.yaml`` learns it, with the built-in reward
  and with a Python reward function: the last 10 of 100 trials at most 200 steps, and every
  trial's steps those of the in-process runner's mountain car with the same seed (the
  stand-in draws the plant node's start states), so nothing is lost or reordered on the way;
* a reward function that raises and a robot topic that stops mid-trial each abort that
  trial (one line naming the function or the topic), and the run goes on; an adapter started
  before its robot serves ``reset`` only once the robot is found, so no trial is lost to it;
* a bad adapter file is refused in one line (exit 2).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.requires_ros

pytest.importorskip("rclpy")
pytest.importorskip("geometry_msgs")

from pair_run import CLI, ROOT, run_pair  # noqa: E402

from sutton_rl.contract import END_ABORTED, END_GOAL, END_TRUNCATED, PLANT_RULES  # noqa: E402
from sutton_rl.experiment import find_config, load_experiment  # noqa: E402
from sutton_rl.processes import start, stop_all  # noqa: E402

SUPPORT = ROOT / "test" / "support"
ROBOT = [sys.executable, str(SUPPORT / "standin_robot.py"), "--ros-args"]
ADAPTER_FILE = ROOT / "config" / "adapters" / "standin_mountain_car.yaml"
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(SUPPORT), os.environ.get("PYTHONPATH", "")]))
MC_BOUNDS = ["-p", "n_actions:=3", "-p", "low:=[-1.2,-0.07]", "-p", "high:=[0.5,0.07]"]


def _adapter_file(tmp: Path, name: str, **changes) -> Path:
    """The stand-in's adapter file with ``changes`` (a key set to None is removed)."""
    data = yaml.safe_load(ADAPTER_FILE.read_text())
    for key, value in changes.items():
        if value is None:
            data.pop(key, None)
        else:
            data[key] = value
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _adapter(config: Path, *extra: str) -> list[str]:
    return [*CLI, "adapter", "--ros-args", "-p", f"config_file:={config}", *extra]


def _wait_for(proc, text: str, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while text not in proc.output():
        assert time.monotonic() < deadline and proc.poll() is None, proc.output()[-2000:]
        time.sleep(0.1)


def _learn(tmp: Path, name: str, config: Path, robot_params: list[str], learner_params: list[str], trials: int,
           robot_late: bool = False):
    """Run the stand-in and the adapter + learner pair for ``trials`` trials; (PairRun, robot log).

    ``robot_late``: the stand-in is started only once the adapter logs that it is waiting for it
    (otherwise at once, and both take seconds to come up).
    """
    ns = f"/adapter_{name}_{os.getpid()}"
    tmp = tmp / name
    tmp.mkdir()
    robot_cmd = [*ROBOT, *robot_params, "-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock"]
    robots, done = [], threading.Event()

    def start_robot() -> None:
        log = tmp / "plant.log"
        while robot_late and not done.wait(0.1):
            if log.exists() and "waiting for the robot (" in log.read_text():
                break
        if not done.is_set():
            robots.append(start(robot_cmd, tmp / "robot.log", env=ENV, cwd=ROOT))

    thread = threading.Thread(target=start_robot)
    thread.start()
    try:
        run = run_pair(tmp, ns, _adapter(config, "-r", f"/clock:={ns}/clock"),
                       ["-p", "config_file:=standin_mountain_car.yaml", *learner_params], trials, timeout=300)
    finally:
        done.set()
        thread.join()
        stop_all(robots)
    assert robots, "the stand-in was never started"
    return run, robots[0].output()


def test_check_plant_passes_the_adapter_lockstep_and_realtime(tmp_path):
    realtime = _adapter_file(tmp_path, "realtime", mode="realtime")
    cases = {  # name -> (robot parameters, adapter file, adapter parameters, checker parameters)
        "lockstep": ([], ADAPTER_FILE, [], []),
        "realtime": (["-p", "mode:=free", "-p", "speed:=2.0"], realtime, ["-p", "use_sim_time:=true"],
                     ["-p", "steps:=20"]),
    }
    procs = []
    try:
        for name, (robot, config, params, _) in cases.items():
            ns = f"/adapter_chk_{name}_{os.getpid()}"
            remap = ["-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock"]
            procs.append(start([*ROBOT, *robot, *remap], tmp_path / f"{name}.robot.log", env=ENV, cwd=ROOT))
            procs.append(start([*_adapter(config, *params), *remap], tmp_path / f"{name}.adapter.log",
                               env=ENV, cwd=ROOT))

        def check(name: str) -> subprocess.CompletedProcess:
            # wait: the robot and the adapter start with it, and the adapter serves reset once it finds the robot.
            cmd = [*CLI, "check-plant", "--ros-args", "-r", f"__ns:=/adapter_chk_{name}_{os.getpid()}",
                   *MC_BOUNDS, "-p", "wait:=60.0", *cases[name][3]]
            return subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=180)

        with ThreadPoolExecutor(2) as pool:
            results = dict(zip(cases, pool.map(check, cases)))
    finally:
        stop_all(procs)
    rules = {r.id for r in PLANT_RULES}
    for name, proc in results.items():
        got = {}
        for line in proc.stdout.splitlines():
            parts = line.split(maxsplit=2)
            if len(parts) >= 2 and parts[1] in rules:
                got[parts[1]] = parts[0]
        want = {r: "INFO" if r == "rate" else "PASS" for r in rules}
        assert got == want and proc.returncode == 0, f"{name}:\n{proc.stdout}{proc.stderr}"
        mode = "real-time" if name == "realtime" else "lock-step"
        assert f": {mode}, 3 trials" in proc.stdout.splitlines()[0], proc.stdout


def test_the_learner_learns_the_standin_through_the_adapter(tmp_path, monkeypatch):
    """Built-in reward and a Python reward function, at once: each 100 trials, the runner's steps exactly."""
    monkeypatch.setenv("PYTHONPATH", ENV["PYTHONPATH"])  # run_pair's processes: the reward module is found
    from sutton_rl.runner import run as run_inprocess

    exp = load_experiment(find_config("standin_mountain_car.yaml"))
    mc = load_experiment(find_config("mountain_car.yaml"))
    want = run_inprocess(mc.task, exp.agent, exp.trials, [exp.seed]).steps[0].tolist()
    function = _adapter_file(tmp_path, "function", reward={"function": "standin_reward:mountain_car"}, goal=None)
    seed = ["-p", f"seed:={exp.seed}"]
    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(lambda a: _learn(tmp_path, a[0], a[1], seed, [], exp.trials),
                             [("builtin", ADAPTER_FILE), ("function", function)]))
    for name, (run, _) in zip(("builtin", "function"), runs):
        print(f"{name}: {sum(run.steps)} steps in 100 trials, last 10 {run.steps[-10:]}")
        assert max(run.steps[-10:]) <= 200, (name, run.steps)
        assert run.steps == want, (name, run.steps, want)
        assert set(run.ends) == {END_GOAL}, (name, run.ends)
        assert run.run_config["interface"] == {"obs_dim": 2, "n_actions": 3}


def test_a_raising_reward_and_a_silent_topic_abort_their_trial_and_the_run_goes_on(tmp_path, monkeypatch):
    """Trial 0: the reward function raises at step 30; trial 1: joint_states stops at its step ~30 (the
    stand-in's physics step 60). Each is aborted with one line naming it; trials 2 and 3 run. The stand-in
    is started after the adapter, which waits for it."""
    monkeypatch.setenv("PYTHONPATH", ENV["PYTHONPATH"])
    config = _adapter_file(tmp_path, "faults", reward={"function": "standin_reward:raises_once"}, goal=None,
                           plant_timeout=1.0)
    run, robot_log = _learn(tmp_path, "faults", config, ["-p", "silent_step:=60"],
                            ["-p", "max_steps:=100", "-p", "plant_timeout:=2.5"], 4, robot_late=True)
    # The adapter came up first: it served reset only once the robot was found, so no trial was lost to it.
    assert "robot found: serving" in run.plant_log and "no start state" not in run.plant_log, run.plant_log[-3000:]
    assert run.ends[:2] == [END_ABORTED, END_ABORTED], (run.ends, run.plant_log[-3000:])
    assert set(run.ends[2:]) <= {END_GOAL, END_TRUNCATED} and min(run.steps[2:]) > 0, run.ends
    assert "trial 0 aborted at step 29: reward function standin_reward:raises_once raised RuntimeError: " \
           "a bug in the user's reward at step 30" in run.plant_log, run.plant_log[-3000:]
    ns = f"/adapter_faults_{os.getpid()}"
    assert f"trial 1 aborted at step 29: topic {ns}/joint_states silent for" in run.plant_log, run.plant_log[-3000:]
    assert "goes silent" in robot_log


@pytest.mark.parametrize("change, line", [
    ({"observation": ["joint_states.positon[0]"]},
     "observation[0] = 'joint_states.positon[0]' is invalid: sensor_msgs/msg/JointState has no field 'positon' "
     "(did you mean 'position'?)"),
    ({"topics": {"joint_states": {"type": "sensor_msgz/msg/JointState"}, "cmd_vel": {"type": "geometry_msgs/msg/Twist"}}},
     "topics.joint_states.type = 'sensor_msgz/msg/JointState' is invalid: an installed message type"),
    ({"reward": {"function": "no_such_package.rewards:mountain_car"}},
     "reward.function = 'no_such_package.rewards:mountain_car' is invalid: cannot import no_such_package.rewards"),
], ids=["field", "type", "function"])
def test_a_bad_adapter_file_is_refused_in_one_line(tmp_path, change, line):
    config = _adapter_file(tmp_path, "bad", **change)
    proc = subprocess.run([*_adapter(config)], capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and line in lines[0], proc.stderr
