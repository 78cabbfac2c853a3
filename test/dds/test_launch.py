"""The launch files under the real ``ros2 launch`` (ROS 2 Jazzy: launch 3.4, launch_ros 0.26).

When ``ros2 launch`` runs on this machine (a sourced ROS 2 install), the package is built
with colcon into a temporary install (colcon of this environment, so the nodes run with
the Python that has the package's dependencies) and every launch file is started for
real: it learns (trial summaries arrive on the namespaced topic), honours
``namespace:=``, and stops on SIGINT within 10 s with exit status 0; then 20 more
launches are interrupted at random moments (0.2-2 s after learning began) and none may
log ``FATAL`` or a traceback.  Without ``ros2 launch`` those tests are skipped, saying so.

The static checks at the end need no ROS: every ``PathJoinSubstitution`` element is a
string or a substitution (launch 3.4 refuses a nested list: the bug these files had), and
the pair file declares the documented arguments.
"""

from __future__ import annotations

import ast
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from sutton_rl.processes import Child, start, stop_all

REPO_ROOT = Path(__file__).resolve().parents[2]
LAUNCH_DIR = REPO_ROOT / "launch"
TASKS = ("mountain_car", "puddle_world", "acrobot")
#: (launch file, extra arguments) checked one by one.
LAUNCHES = [("pair.launch.py", ["task:=mountain_car"]), *[(f"{t}.launch.py", []) for t in TASKS]]
STOP_LIMIT_S = 10.0
SHUTDOWNS = 20
LANES = 3  # launches running side by side in the shutdown series
BAD_WORDS = ("FATAL", "Traceback", "RCLError", "Exception in", "process has died")


def _ros2_launch_problem() -> str | None:
    """Why ``ros2 launch`` cannot run here, or None when it can."""
    exe = shutil.which("ros2")
    if exe is None:
        return "no `ros2` on PATH (source a ROS 2 Jazzy install, e.g. /opt/ros/jazzy/setup.bash)"
    try:
        proc = subprocess.run([exe, "launch", "--help"], capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"`ros2 launch --help` did not run: {exc}"
    if proc.returncode != 0:
        return f"`ros2 launch --help` exited {proc.returncode}: {(proc.stderr or proc.stdout).strip()[:200]}"
    return None


_PROBLEM = _ros2_launch_problem()
needs_launch = pytest.mark.skipif(_PROBLEM is not None, reason=f"needs `ros2 launch`: {_PROBLEM}")


@pytest.fixture(scope="module")
def install(tmp_path_factory) -> Path:
    """This package built by colcon (this environment's) into a temporary install base."""
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        pytest.skip(f"needs colcon in {colcon.parent} (pip install -r requirements-dev.txt)")
    base = tmp_path_factory.mktemp("colcon")
    proc = subprocess.run([str(colcon), "--log-base", str(base / "log"), "build", "--paths", str(REPO_ROOT),
                           "--packages-select", "sutton_rl", "--build-base", str(base / "build"),
                           "--install-base", str(base / "install")],
                          cwd=base, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (base / "install" / "local_setup.bash").is_file(), "colcon wrote no local_setup.bash"
    return base / "install"


def _launch(install: Path, name: str, args: list[str], log: Path) -> Child:
    """``ros2 launch sutton_rl NAME ARGS`` in a shell that sourced the install, as a :class:`Child`."""
    script = f'source "{install}/local_setup.bash" && exec ros2 launch sutton_rl {name} {" ".join(args)}'
    return start(["bash", "-c", script], log, cwd=log.parent)


@dataclass
class _Watch:
    """Trial summaries seen on one namespace."""

    ns: str
    seen: list[float] = field(default_factory=list)


@pytest.fixture(scope="module")
def observer(ros_context):
    """An rclpy node of the test's domain that counts trial summaries per namespace."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    from sutton_rl.ros.qos import TRIAL_QOS

    node = rclpy.create_node(f"launch_observer_{os.getpid()}", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)

    def watch(ns: str) -> _Watch:
        w = _Watch(ns)
        node.create_subscription(Float64MultiArray, f"{ns}/trial_summary", lambda m: w.seen.append(time.monotonic()),
                                 TRIAL_QOS)
        return w

    yield watch, executor
    executor.shutdown()
    node.destroy_node()


def _stop_and_check(child: Child) -> tuple[int, float, str]:
    t0 = time.monotonic()
    child.send(signal.SIGINT)  # the process group, as Ctrl-C in a terminal
    try:
        child.wait(timeout=STOP_LIMIT_S + 5)
    except subprocess.TimeoutExpired:
        pass
    took = time.monotonic() - t0
    rc = child.stop(grace=0.0)
    return rc, took, child.output()


@needs_launch
@pytest.mark.parametrize("name, args", LAUNCHES, ids=[n for n, _ in LAUNCHES])
def test_launch_file_learns_in_its_namespace_and_stops_on_sigint(install, observer, tmp_path, name, args) -> None:
    watch, executor = observer
    ns = f"/launch_{os.getpid()}_{name.split('.')[0]}"
    w = watch(ns)
    child = _launch(install, name, [f"namespace:={ns}", "seed:=3", *args], tmp_path / "launch.log")
    try:
        end = time.monotonic() + 90
        while len(w.seen) < 3:
            executor.spin_once(timeout_sec=0.05)
            assert child.poll() is None, f"ros2 launch exited {child.returncode}:\n{child.output()}"
            assert time.monotonic() < end, f"no 3 trial summaries on {ns}/trial_summary in 90 s:\n{child.output()}"
    finally:
        rc, took, out = _stop_and_check(child)
    assert rc == 0, out
    assert took < STOP_LIMIT_S, f"stopped {took:.1f} s after SIGINT:\n{out}"
    assert not [b for b in BAD_WORDS if b in out], out
    assert out.count("process has finished cleanly") == 2, out
    task = next((a.split(":=")[1] for a in args if a.startswith("task:=")), name.split(".")[0])
    assert f"[{ns.strip('/')}.plant]: plant {task}" in out, out  # the plant of the file's task, in the namespace
    print(f"\n{name}: {len(w.seen)} trials learned in {ns}; stopped {took:.2f} s after SIGINT, exit 0")


@needs_launch
def test_twenty_interrupted_launches_log_no_fatal(install, observer, tmp_path) -> None:
    watch, executor = observer
    rng = random.Random(8)
    todo = list(range(SHUTDOWNS))
    running: list[tuple[int, Child, _Watch, list[float]]] = []  # (k, launch, watch, [fire time])
    results: list[tuple[int, int, float, str, float]] = []
    try:
        end = time.monotonic() + 600
        while todo or running:
            assert time.monotonic() < end, "the shutdown series took over 600 s"
            while todo and len(running) < LANES:
                k = todo.pop(0)
                ns = f"/launch_sd{os.getpid()}_{k}"
                child = _launch(install, TASKS[k % 3] + ".launch.py", [f"namespace:={ns}", f"seed:={k}"],
                                tmp_path / f"launch{k}.log")
                running.append((k, child, watch(ns), []))
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            for item in list(running):
                k, child, w, fire = item
                assert child.poll() is None, f"launch {k} exited {child.returncode}:\n{child.output()}"
                if not fire and w.seen:
                    fire.append(now + rng.uniform(0.2, 2.0))
                elif not fire and now - child.started > 120:
                    pytest.fail(f"launch {k} did not learn within 120 s:\n{child.output()}")
                if fire and now >= fire[0]:
                    rc, took, out = _stop_and_check(child)
                    results.append((k, rc, took, out, fire[0] - w.seen[0]))
                    running.remove(item)
    finally:
        stop_all([c for _, c, _, _ in running])
    fatal = [k for k, _, _, out, _ in results if "FATAL" in out]
    bad = [(k, rc, round(took, 2), [b for b in BAD_WORDS if b in out]) for k, rc, took, out, _ in results
           if rc != 0 or took >= STOP_LIMIT_S or any(b in out for b in BAD_WORDS)]
    slowest = max(took for _, _, took, _, _ in results)
    print(f"\n{len(results)} launches interrupted 0.2-2 s after learning began: {len(fatal)} logged FATAL, "
          f"{len(bad)} failed; slowest stop {slowest:.2f} s")
    assert len(results) == SHUTDOWNS
    assert not bad, bad


# -- static checks (no ROS needed) ------------------------------------------------------


def _tree(name: str) -> ast.Module:
    path = LAUNCH_DIR / name
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and (getattr(n.func, "id", None) == name or getattr(n.func, "attr", None) == name)]


@pytest.mark.parametrize("name", sorted(p.name for p in LAUNCH_DIR.glob("*.launch.py")))
def test_path_joins_hold_only_strings_and_substitutions(name: str) -> None:
    for call in _calls(_tree(name), "PathJoinSubstitution"):
        (items,) = call.args
        assert isinstance(items, ast.List), ast.unparse(call)
        for item in items.elts:  # launch 3.4: str or Substitution, never a nested list
            assert isinstance(item, (ast.Constant, ast.Call, ast.Name)), f"{name}: {ast.unparse(call)}"


def test_pair_launch_declares_the_documented_arguments_and_both_nodes() -> None:
    tree = _tree("pair.launch.py")
    arguments = next(n.value for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == "ARGUMENTS")
    assert {"task", "namespace", "mode", "seed", "variant", "params_file", "use_sim_time", "clock_dt",
            "sigterm_timeout"} <= set(
        ast.literal_eval(arguments))
    nodes = _calls(tree, "Node")
    assert sorted(ast.literal_eval(next(k.value for k in n.keywords if k.arg == "executable")) for n in nodes) == [
        "learner", "plant"]
    assert all(any(k.arg == "namespace" for k in n.keywords) for n in nodes)
    for n in nodes:
        keywords = {k.arg: k.value for k in n.keywords}
        params = keywords["parameters"]
        # The arguments' dict first, the params file after it (its values win), use_sim_time in the dict.
        assert isinstance(params, ast.List) and isinstance(params.elts[0], ast.Dict), ast.unparse(n)
        assert ast.unparse(params.elts[-1]) == "*files", ast.unparse(n)
        assert "use_sim_time" in [ast.literal_eval(k) for k in params.elts[0].keys], ast.unparse(n)
        assert ast.unparse(keywords["remappings"]) == "clock", ast.unparse(n)  # /clock:=clock when clock_dt > 0
        # Ctrl-C to SIGTERM over the nodes' own bounded end (launch's default 5 s cut it short under load).
        assert ast.unparse(keywords["sigterm_timeout"]) == "arg('sigterm_timeout')", ast.unparse(n)
    source = ast.unparse(tree)
    assert "[('/clock', 'clock')] if clock_dt > 0 else []" in source
    assert "[params_file] if params_file else []" in source


@pytest.mark.parametrize("task", TASKS)
def test_task_launch_file_includes_the_pair_with_its_task(task: str) -> None:
    tree = _tree(f"{task}.launch.py")
    assigned = {t.id: n.value.value for n in tree.body if isinstance(n, ast.Assign)
                for t in n.targets if isinstance(t, ast.Name) and isinstance(n.value, ast.Constant)}
    assert assigned.get("TASK") == task
    assert (REPO_ROOT / "config" / f"{task}.yaml").is_file()
    source = ast.unparse(tree)
    assert "'pair.launch.py'" in source and "{'task': TASK}" in source
    assert _calls(tree, "IncludeLaunchDescription")
