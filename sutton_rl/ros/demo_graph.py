"""The demo's graph: plant, learner and recorder processes over DDS, watched by an observer node.

:func:`run_graph` is what ``sutton-rl demo`` (:mod:`sutton_rl.apps.demo`) runs on a machine
with ROS 2: it starts the three node programs (:mod:`sutton_rl.processes`), waits until they
all see each other, calls the learner's ``start_run``, shows progress from
``trial_summary`` and ends the processes by their PIDs, the learner first, then the
plant and the recorder together.

**The processes cannot outlive the demo, nor its domain.**  They are started with the
parent-death signal (:mod:`sutton_rl.processes`: SIGTERM, their clean end, the moment the
demo dies, SIGKILL included) and with the descriptor of the demo's domain lock, which they
share (:mod:`sutton_rl.ros.domain`): the domain stays reserved until the last of them has
exited, so no other demo or test takes it while they still use it.  Given the demo's
:class:`~sutton_rl.processes.StopSignals`, a signal is put off while they are started and
while they are stopped, so it never leaves one of them unstopped or half started.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import time
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float64MultiArray, Int64MultiArray
from std_srvs.srv import Trigger

from sutton_rl.experiment import ExperimentConfig, find_config
from sutton_rl.processes import Child, StopSignals, start, stop_all
from sutton_rl.ros import domain
from sutton_rl.ros.domain import DomainLock
from sutton_rl.ros.qos import STEP_QOS, TRIAL_QOS


def _python() -> list[str]:
    return [sys.executable, "-m", "sutton_rl.apps.cli"]


#: Endpoints the demo waits for before it starts the run (topics are volatile: a message
#: published before its subscriber is matched is not delivered, so start only when the
#: plant, learner, recorder and this observer all see each other): publishers, subscribers.
_GRAPH = {"state": (1, 2), "reward": (1, 2), "action": (1, 2), "trial_summary": (1, 2), "trial_trajectory": (1, 1)}


def wait_for_graph(node: Any, executor: Any, procs: dict[str, Child], out: Path, timeout: float = 60.0) -> None:
    """Spin ``node`` until plant, learner, recorder and it see each other's endpoints.

    Seeing an endpoint in the graph is not yet being matched with it, and a per-step message
    sent before the recorder's reader is matched is lost to the recording (counted, but
    lost).  So the observer also subscribes to the per-step topics for the wait, with the
    contract's profile, and waits until its own readers are matched with the plant's and the
    learner's writers: the recorder started before it, so its readers are matched by then
    too (the second of slack after covers the order the matches complete in).
    """
    probes = {t: node.create_subscription(Float64MultiArray if t != "action" else Int64MultiArray, t,
                                          lambda _msg: None, STEP_QOS, raw=True) for t in ("state", "reward", "action")}
    end = time.monotonic() + timeout
    try:
        while True:
            missing = [t for t, (pubs, subs) in _GRAPH.items()
                       if node.count_publishers(t) < pubs or node.count_subscribers(t) < subs + (t in probes)]
            missing += [f"{t} (matched)" for t, sub in probes.items() if sub.get_publisher_count() < 1]
            if not missing:
                break
            for name, proc in procs.items():
                if proc.poll() is not None:
                    raise RuntimeError(f"the {name} exited with {proc.returncode}; see {out}/{name}.log")
            if time.monotonic() > end:
                raise RuntimeError(f"the graph was not complete after {timeout:.0f} s (missing: {missing}); "
                                   f"see {out}/*.log")
            executor.spin_once(timeout_sec=0.1)
    finally:
        for sub in probes.values():  # the run's per-step messages are not the observer's to receive
            node.destroy_subscription(sub)
    time.sleep(1.0)  # discovery seen here; give the matches between the other processes a moment


def start_run(node: Any, executor: Any) -> None:
    """Call the learner's ``start_run`` service from ``node``; raise if it fails."""
    client = node.create_client(Trigger, "start_run")
    if not client.wait_for_service(timeout_sec=30.0):
        raise RuntimeError("the learner's start_run service did not appear")
    future = client.call_async(Trigger.Request())
    executor.spin_until_future_complete(future, timeout_sec=30.0)
    if not future.done() or not future.result().success:
        raise RuntimeError(f"start_run failed: {future.result().message if future.done() else 'no answer'}")
    node.destroy_client(client)


#: How long the demo waits, after the run, for the recorder to hold every trial.
RECORD_WAIT_S = 60.0
#: The learner's line at the end of a run: ``run R done: N trials`` (the weights are saved by then).
_RUN_DONE = re.compile(r"\brun (\d+) done: (\d+) trials\b")


def run_done(learner: Child) -> tuple[int, int] | None:
    """``(run, trials done)`` once the learner has logged the end of its run, else None."""
    m = _RUN_DONE.search(learner.output())
    return (int(m.group(1)), int(m.group(2))) if m else None


def wait_recorded(procs: dict[str, Child], run: int, trials: int, timeout: float = RECORD_WAIT_S) -> bool:
    """Wait until the recorder says it holds run ``run`` whole (all ``trials``) and its final weights.

    The learner stays up after its run (no ``exit_on_done``) so that its transient-local trial
    history still reaches a recorder that is behind (seconds, on a loaded machine); it is
    stopped only after the recorder's ``run R: all N trials recorded`` and its first (with
    ``snapshot_every`` 0, the only) ``weights`` message.  After ``timeout`` s, or when the
    learner or the recorder is gone, the demo goes on and says so; the recording then lists
    the trials it lacks (``missing_trials``).
    """
    want = (f"run {run}: all {trials} trials recorded", "first message on /weights")
    end = time.monotonic() + timeout
    while not all(line in procs["recorder"].output() for line in want):
        gone = [name for name in ("learner", "recorder") if procs[name].poll() is not None]
        if gone or time.monotonic() > end:
            why = f"the {' and the '.join(gone)} exited" if gone else f"not within {timeout:g} s"
            print(f"demo: the recorder did not say '{want[0]}' ({why}); the recording lists what it lacks")
            return False
        time.sleep(0.1)
    return True


def choose_domain() -> DomainLock:
    """The demo's ROS domain: reserved on this machine and checked to have no other nodes.

    ``ROS_DOMAIN_ID`` from the environment is taken if it is free of other nodes (else
    another is chosen, and said); without it, the first free id (:func:`sutton_rl.ros.domain.reserve`).
    The chosen id is put into ``os.environ`` for the processes the demo starts.
    """
    given = os.environ.get("ROS_DOMAIN_ID", "").strip()
    ids = domain.candidates()
    if given.isdigit():
        ids = [int(given)] + [d for d in ids if d != int(given)]
    lock = domain.reserve(ids, log=lambda line: print(f"demo: {line}"))
    if given and given != str(lock.domain):
        print(f"demo: ROS_DOMAIN_ID={given} is taken here; the demo uses {lock.domain}")
    os.environ["ROS_DOMAIN_ID"] = str(lock.domain)
    return lock


def run_graph(exp: ExperimentConfig, args: Any, out: Path, stop: StopSignals | None = None,
              keep_fds: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Plant + learner + recorder as processes over DDS; returns (steps, ended) per trial.

    ``args``: the demo's options (``seed``, ``trials``, ``timeout``).  The processes run in
    a domain of the demo's own (:func:`choose_domain`), held until they are gone.  ``stop``:
    the caller's signal handling, whose signals are put off while the processes are started
    and stopped (see the module docstring).  ``keep_fds``: more descriptors the processes inherit
    (the demo's folder lock: held until the last of them has exited, as the domain's is).
    """
    with choose_domain() as lock:
        return _run_graph(exp, args, out, lock, stop, keep_fds)


def _held(stop: StopSignals | None) -> AbstractContextManager[None]:
    return contextlib.nullcontext() if stop is None else stop.held()


def _run_graph(exp: ExperimentConfig, args: Any, out: Path, lock: DomainLock,
               stop: StopSignals | None, keep_fds: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    task, seed, trials = exp.task.name, args.seed, args.trials
    cfg = str(find_config(f"{task}.yaml"))
    rec_dir = out / "mcap"
    rec_dir.mkdir(parents=True, exist_ok=True)
    cmds = {
        "recorder": _python() + ["record", "--ros-args", "-p", f"directory:={rec_dir}", "-p", "label:=demo"],
        "plant": _python() + ["plant", "--ros-args", "-p", f"task:={task}", "-p", f"seed:={seed}"],
        "learner": _python()
        + [
            "learner", "--ros-args", "-p", f"config_file:={cfg}", "-p", f"trials:={trials}",
            "-p", f"seed:={seed}", "-p", f"weights_out:={out / 'weights.npz'}", "-p", "autostart:=false",
        ],
    }
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("demo_observer", context=ctx)
    summaries: list[list[float]] = []
    node.create_subscription(Float64MultiArray, "trial_summary", lambda m: summaries.append(list(m.data)), TRIAL_QOS)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    procs: dict[str, Child] = {}
    try:
        with _held(stop):  # all three or none: a signal now is raised once they are started
            for name in ("recorder", "learner", "plant"):
                procs[name] = start(cmds[name], out / f"{name}.log", die_with_parent=True,
                                    pass_fds=(lock.fileno(), *keep_fds))
        print(f"processes: plant (pid {procs['plant'].pid}), learner (pid {procs['learner'].pid}), "
              f"recorder (pid {procs['recorder'].pid}); ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, logs in {out}/")
        wait_for_graph(node, executor, procs, out)
        start_run(node, executor)
        t0, shown = time.monotonic(), -1
        tty = sys.stdout.isatty()
        done, look_at = None, 0.0
        while len(summaries) < trials:
            executor.spin_once(timeout_sec=0.1)
            if time.monotonic() >= look_at:  # the learner's log, twice a second (not per message)
                done, look_at = run_done(procs["learner"]), time.monotonic() + 0.5
            if procs["learner"].poll() is not None or done is not None:
                # The learner died, or its run ended short (diverged, stopped): give in-flight
                # summaries a moment, then stop waiting.
                end = time.monotonic() + 2.0
                while len(summaries) < trials and time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.1)
                break
            if time.monotonic() - t0 > args.timeout:
                raise RuntimeError(f"the demo took longer than --timeout {args.timeout} s; see {out}/*.log")
            if len(summaries) != shown and summaries:
                shown = len(summaries)
                steps_done = sum(s[2] for s in summaries)
                line = (f"  trial {shown:4d}/{trials}  last {int(summaries[-1][2]):5d} steps  "
                        f"{steps_done / (time.monotonic() - t0):7.0f} steps/s")
                print("\r" + line if tty else line, end="" if tty else "\n", flush=True)
        print()
        if procs["learner"].poll() is not None:
            raise RuntimeError(f"the learner exited with {procs['learner'].returncode} before the run was over; "
                               f"see {out}/learner.log")
        end = time.monotonic() + 30.0
        while done is None and procs["learner"].poll() is None and time.monotonic() < end:
            time.sleep(0.1)  # the run's last summary comes just before the learner's line
            done = run_done(procs["learner"])
        if done is not None and done[1] == trials:
            wait_recorded(procs, *done)
        else:
            print(f"demo: the run ended after {len(summaries)} of {trials} trials; see {out}/learner.log")
    finally:
        # Learner first (its transient-local trial history has reached the recorder: see
        # wait_recorded), then the other two together, by their PIDs; a signal now waits until they are gone.
        with _held(stop):
            if "learner" in procs:
                procs["learner"].stop(grace=10.0)
            stop_all([procs[name] for name in ("plant", "recorder") if name in procs], grace=10.0)
            executor.shutdown()
            node.destroy_node()
            rclpy.shutdown(context=ctx)
    arr = np.array(sorted(summaries, key=lambda s: s[1]))
    return arr[:, 2].astype(int), arr[:, 4].astype(int)
