"""One learner per namespace, across processes (issue 18), with DDS discovery and leases as they are.

* Two learner processes started at once in one namespace (both up before their plant is), on
  one plant: each sees the other and waits ``OTHER_LEARNER_WAIT_S`` for it to leave; the first whose wait ends
  refuses its run in one line (exit status 4 with ``exit_on_done``) and leaves, and the other
  then runs alone, or refuses too: never do two learners step the plant.
* A learner restarted while its SIGKILLed predecessor is still listed (a killed node stays
  on the graph of those who knew it until its DDS lease ends, about 20 s here; this test's
  observer still lists it): the new process never discovered the dead one, so its run
  begins at once and goes on whole.

Both scenarios run side by side, in namespaces of their own, so the test takes one wait, and in
a domain of their own: in the session's domain, after the DDS tests before it, the observer once
did not list a twin in 60 s (CI, with both twins up).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

from sutton_rl.processes import start, stop_all

REPO_ROOT = Path(__file__).resolve().parents[2]
TRIALS = 3


def _cli() -> list[str]:
    return [sys.executable, "-m", "sutton_rl.apps.cli"]


def _learner(ns: str, log: Path, trials: int):
    return start([*_cli(), "learner", "--ros-args", "-r", f"__ns:={ns}", "-p", "config_file:=mountain_car.yaml",
                  "-p", f"trials:={trials}", "-p", "exit_on_done:=true"], log, cwd=REPO_ROOT)


def _plant(ns: str, log: Path):
    return start([*_cli(), "plant", "--ros-args", "-r", f"__ns:={ns}", "-p", "max_steps:=30"], log, cwd=REPO_ROOT)


def test_a_second_learner_is_refused_and_a_killed_ones_successor_waits_for_its_lease(own_domain, tmp_path) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    from sutton_rl.ros.discovery import OTHER_LEARNER_WAIT_S
    from sutton_rl.ros.learner import EXIT_REFUSED
    from sutton_rl.ros.qos import TRIAL_QOS

    pid = os.getpid()
    twins, heir = f"/one{pid}_twins", f"/one{pid}_heir"
    ros_context = rclpy.Context()
    rclpy.init(context=ros_context, domain_id=own_domain)
    node = executor = None
    summaries: dict[str, list[int]] = {twins: [], heir: []}
    children = []
    try:
        node = rclpy.create_node(f"one_learner_observer_{pid}", context=ros_context)
        executor = SingleThreadedExecutor(context=ros_context)
        executor.add_node(node)
        for ns in summaries:
            node.create_subscription(Float64MultiArray, f"{ns}/trial_summary",
                                     lambda m, ns=ns: summaries[ns].append(int(m.data[1])), TRIAL_QOS)
        children.append(_plant(heir, tmp_path / "plant_heir.log"))
        first = start([*_cli(), "learner", "--ros-args", "-r", f"__ns:={heir}", "-p", "config_file:=mountain_car.yaml",
                       "-p", "trials:=0"], tmp_path / "first.log", cwd=REPO_ROOT)
        children.append(first)
        end = time.monotonic() + 90
        while not summaries[heir]:
            assert time.monotonic() < end, f"the first learner did not learn:\n{first.output()}"
            assert first.poll() is None, first.output()
            executor.spin_once(timeout_sec=0.05)
        a, b = _learner(twins, tmp_path / "a.log", TRIALS), _learner(twins, tmp_path / "b.log", TRIALS)
        children += [a, b]
        first.send(signal.SIGKILL)  # no word to the graph: it stays listed until its lease ends
        first.wait(10)
        killed_at = time.monotonic()
        heir_learner = _learner(heir, tmp_path / "heir.log", TRIALS)
        children.append(heir_learner)
        # Did the observer still list the killed learner after the heir's run began?  Two
        # entries then are the killed one and the heir (a killed node cannot come back).
        listed_dead = False
        seen = {"most listed": 0, "run began after the kill (s)": None}  # for the message if not

        def look() -> None:
            nonlocal listed_dead
            executor.spin_once(timeout_sec=0.05)
            if not listed_dead and "plant found" in heir_learner.output():  # its run began (its own log)
                if seen["run began after the kill (s)"] is None:
                    seen["run began after the kill (s)"] = round(time.monotonic() - killed_at, 1)
                count = node.get_node_names_and_namespaces().count(("learner", heir))
                seen["most listed"] = max(seen["most listed"], count)
                listed_dead = count >= 2

        # "At once" means both are up before their plant: a twin started later than the other's
        # whole run (a loaded machine's process start) would find no one to wait for, rightly.
        end = time.monotonic() + 60
        while node.get_node_names_and_namespaces().count(("learner", twins)) < 2:
            assert time.monotonic() < end and a.poll() is None and b.poll() is None, (
                node.get_node_names_and_namespaces(), [t.output() for t in (a, b)])
            look()
        children.append(_plant(twins, tmp_path / "plant_twins.log"))
        end = time.monotonic() + OTHER_LEARNER_WAIT_S + 60
        while any(c.poll() is None for c in (a, b, heir_learner)):
            assert time.monotonic() < end, "\n".join(c.output()[-1500:] for c in (a, b, heir_learner))
            look()
    finally:
        stop_all(children)
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        ros_context.try_shutdown()

    # Each twin waits for the other; the first whose wait ends refuses its run and exits,
    # and then the other may see it leave and run (or refuse too, if their waits ended together).
    refused = [t for t in (a, b) if t.returncode == EXIT_REFUSED]
    assert refused, [t.output() for t in (a, b)]
    for twin in (a, b):
        out = twin.output()
        assert "another learner serves start_run in " + twins in out, out
        if twin in refused:
            assert f"run 0 refused: another learner serves start_run in {twins}: {twins}/learner" in out, out
        else:
            assert twin.returncode == 0 and "the other learner left this namespace" in out, out
    assert summaries[twins] == ([] if len(refused) == 2 else list(range(TRIALS))), summaries[twins]
    out = heir_learner.output()
    assert heir_learner.returncode == 0, out
    assert listed_dead, ("the observer never listed the killed learner and the heir at once after the heir's run "
                         f"began (learners listed in its namespace, and when the run began): {seen}")
    assert "another learner" not in out, out
    # The heir's trials come last, whole (the killed learner's summaries, still in flight at its
    # kill, arrive before them: the observer spins only in the loop above).
    assert summaries[heir][-TRIALS:] == list(range(TRIALS)), (
        summaries[heir], out)
