"""One worker pair of graph mode, seen from the manager: its phase, its run, its readiness, its reseeding.

A pair is a learner node and a plant (a bare plant node or a plant host) in one namespace.
:class:`Pair` holds the manager's clients, subscriptions and lease publisher for it, the
:class:`Attempt` at the run it was given (validated trial messages only: a malformed one
changes nothing), and the checks that say whether the pair is ready and alone in its
namespace.  :data:`RESEEDERS` says how its plant is given a run's seed.  What the pairs
are for, and how runs move between them, is :mod:`sutton_rl.ros.graph_backend`'s.
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
from rcl_interfaces.srv import GetParameters, SetParametersAtomically
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from sutton_rl.core.records import ABORTED, DIVERGED, SUMMARY_FIELDS
from sutton_rl.processes import Child
from sutton_rl.ros.discovery import writer_ids
from sutton_rl.ros.learner import LEASE_TOPIC
from sutton_rl.ros.plant_host import HOST_NODE, HOST_PROG
from sutton_rl.ros.qos import LATCHED_QOS, STEP_QOS, TRIAL_QOS
from sutton_rl.sweep.plan import Cell, RunOutcome

#: The weights are read with a volatile reader: the latched snapshot of an earlier run
#: (another sweep's) must not be taken for this run's.
WEIGHTS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
#: How often the manager renews its lease on each pair (``<ns>/lease``).
LEASE_PERIOD_S = 0.5
#: Nodes of a pair that must be alone in its namespace, and how long two may be seen before
#: the pair is refused (a rebuilt plant overlaps the old one on the graph for a moment).
SINGLE_NODES = ("learner", "plant", HOST_NODE)
CROWDED_S = 2.0


def join(ns: str, name: str) -> str:
    """``<ns>/<name>``, for the root namespace too."""
    return f"{ns.rstrip('/')}/{name}"


class Phase(Enum):
    """Where a pair is, seen from the manager."""

    STARTING = "starting"  # spawned or found, its services/topics not all there yet
    IDLE = "idle"
    RESEEDING = "reseeding"  # a fresh plant with the run seed is being built
    CONFIGURING = "configuring"  # the learner's parameters are being set
    STARTING_RUN = "starting_run"
    RUNNING = "running"
    STOPPING = "stopping"  # an aborted trial: the run is being stopped
    DEAD = "dead"


#: Phases in which a pair's trial messages belong to its attempt: a short first trial can
#: end before the start_run answer is in.
_COLLECTING = frozenset({Phase.STARTING_RUN, Phase.RUNNING, Phase.STOPPING})


@dataclass
class Job:
    """One run of one cell: what a pair is given at a time."""

    cell: Cell
    run: int

    @property
    def seed(self) -> int:
        return self.cell.seeds[self.run]

    @property
    def name(self) -> str:
        return f"run {self.run} of {self.cell.key}"


class Attempt:
    """What one pair collected for one run so far."""

    def __init__(self, job: Job, now: float) -> None:
        self.job = job
        self.trials = job.cell.exp.trials
        self.summaries: list[tuple[int, float, int]] = []  # (steps, return, end) by trial
        self.clamped: list[int] = []  # the summaries' clamped counts, by trial
        self.trajectories: dict[int, np.ndarray] = {}
        self.snapshots: list[tuple[int, np.ndarray]] = []
        self.final: np.ndarray | None = None
        self.progress = now  # when the last trial ended (or the run started)

    @property
    def aborted(self) -> bool:
        return any(end == ABORTED for _, _, end in self.summaries)

    @property
    def diverged(self) -> bool:
        """The learner ended the run early with a ``diverged`` trial (the kernel's verdict)."""
        return bool(self.summaries) and self.summaries[-1][2] == DIVERGED

    def complete(self, trajectories: bool) -> bool:
        n = len(self.summaries) if self.diverged else self.trials  # a diverged run ends at that trial
        if self.final is None and self.diverged:  # its final weights come as the snapshot after that trial
            self.final = next((w for t, w in reversed(self.snapshots) if t == n), None)
        return (len(self.summaries) == n and self.final is not None
                and (not trajectories or len(self.trajectories) == n))

    def outcome(self) -> RunOutcome:
        """The run's outcome; trials it did not reach count as aborted (as diverged after a diverged one)."""
        n = self.trials
        steps = np.zeros(n, dtype=np.int64)
        rets = np.zeros(n, dtype=np.float64)
        ended = np.full(n, DIVERGED if self.diverged else ABORTED, dtype=np.int8)
        for k, (s, r, e) in enumerate(self.summaries[:n]):
            steps[k], rets[k], ended[k] = s, r, e
        finite = self.final is None or bool(np.isfinite(self.final).all())
        c = self.job.cell
        return RunOutcome(c.key, c.fingerprint, self.job.run, self.job.seed, steps, rets, ended, finite)


def _array(msg: Float64MultiArray) -> tuple[np.ndarray, np.ndarray]:
    """``(header, payload)`` of a trajectory/weights message, the payload shaped by its layout.

    ``ValueError`` when the layout does not fit the data (the message is then dropped).
    """
    data = np.asarray(msg.data, dtype=np.float64)
    off = int(msg.layout.data_offset)
    if off > len(data):
        raise ValueError(f"data_offset {off} past {len(data)} values")
    dims = [int(d.size) for d in msg.layout.dim]
    payload = data[off:]
    if len(dims) >= 2 and dims[1] > 0:
        payload = payload.reshape(-1, dims[1])  # ValueError when it does not divide
    return data[:off], payload


def _integral(values: Any) -> bool:
    """Every value is a finite integer (a key or a code that is read with ``int``)."""
    return all(math.isfinite(v) and v == int(v) for v in values)


class Pair:
    """The manager's handle on one pair: its clients, subscriptions, processes and run.

    Read :attr:`namespace`, :attr:`phase`, :attr:`pids`, :attr:`trials_seen`; the backend
    drives the rest.
    """

    def __init__(self, node: Node, namespace: str, *, ready_timeout: float, trajectories: bool,
                 procs: Mapping[str, Child] | None = None, slot: int | None = None, respawns: int = 0,
                 instance: str | None = None) -> None:
        self.node = node
        #: The label given to the learner this backend started (its ``instance`` parameter);
        #: None for a pair not ours. A learner answering with another is a stray one.
        self.instance = instance
        self.instance_ok = instance is None
        self.stray: str | None = None  # why the namespace's learner is not ours, once known
        self._instance_future: Future | None = None
        self.namespace = namespace
        self.procs: dict[str, Child] = dict(procs or {})
        self.slot = slot
        self.respawns = respawns
        self.phase = Phase.STARTING
        self.reseeder: str | None = None
        self.attempt: Attempt | None = None
        self.runs_done = 0
        self.started = self.since = time.monotonic()
        self.deadline = self.since + ready_timeout
        self.future: Future | None = None
        self.host_generation = -1
        self.host_report: dict[str, Any] = {}
        self._want_generation = -1
        self._old_plant: set[bytes] = set()
        ns = namespace
        self.learner_params = node.create_client(SetParametersAtomically, join(ns, "learner/set_parameters_atomically"))
        self.learner_get = node.create_client(GetParameters, join(ns, "learner/get_parameters"))
        self.host_params = node.create_client(
            SetParametersAtomically, join(ns, f"{HOST_NODE}/set_parameters_atomically"))
        self.plant_params = node.create_client(SetParametersAtomically, join(ns, "plant/set_parameters_atomically"))
        self.start_run = node.create_client(Trigger, join(ns, "start_run"))
        self.stop_run = node.create_client(Trigger, join(ns, "stop_run"))
        self.subs = [
            node.create_subscription(Float64MultiArray, join(ns, "trial_summary"), self._on_summary, TRIAL_QOS),
            node.create_subscription(Float64MultiArray, join(ns, "weights"), self._on_weights, WEIGHTS_QOS),
        ]
        if trajectories:
            self.subs.append(node.create_subscription(Float64MultiArray, join(ns, "trial_trajectory"),
                                                      self._on_trajectory, TRIAL_QOS))
        self._ready_sub = node.create_subscription(String, join(ns, f"{HOST_NODE}/ready"), self._on_ready,
                                                   LATCHED_QOS)
        self.lease = node.create_publisher(String, join(ns, LEASE_TOPIC), STEP_QOS)
        self.lease_sent = -math.inf
        self.crowded_since: float | None = None  # since when the namespace shows more than one pair

    # -- what tests and logs read
    @property
    def pids(self) -> dict[str, int]:
        """PIDs of the processes the backend started for this pair (empty for an existing pair)."""
        return {k: p.pid for k, p in self.procs.items()}

    @property
    def trials_seen(self) -> int:
        """Trial summaries of the run in progress received so far."""
        return len(self.attempt.summaries) if self.attempt is not None else 0

    # -- incoming messages
    def _on_summary(self, msg: Float64MultiArray) -> None:
        a = self.attempt
        d = msg.data
        # Validated before anything is read from it: a malformed summary changes nothing.
        if a is None or self.phase not in _COLLECTING or len(d) != len(SUMMARY_FIELDS) \
                or not _integral(v for name, v in zip(SUMMARY_FIELDS, d) if name != "return") or int(d[0]) != a.job.run:
            return
        if int(d[1]) != len(a.summaries):  # a duplicate, or a late one of a stopped attempt
            return
        a.summaries.append((int(d[2]), float(d[3]), int(d[4])))
        a.clamped.append(int(d[5]))
        a.progress = time.monotonic()

    def _run_payload(self, msg: Float64MultiArray) -> tuple[Attempt, int, np.ndarray] | None:
        """``(attempt, trial, rows)`` of a ``[run, trial]``-headed message of the attempt's run, else None.

        None (the message is dropped) outside a collecting phase, for a layout that does not
        fit its data, a header that is not two integers, another run, or rows not 2-D.
        """
        a = self.attempt
        if a is None or self.phase not in _COLLECTING:
            return None
        try:
            head, rows = _array(msg)
        except ValueError:
            return None
        if len(head) == 2 and _integral(head) and int(head[0]) == a.job.run and rows.ndim == 2:
            return a, int(head[1]), rows
        return None

    def _on_trajectory(self, msg: Float64MultiArray) -> None:
        got = self._run_payload(msg)
        if got is not None and 0 <= got[1] < got[0].trials:
            a, trial, rows = got
            a.trajectories.setdefault(trial, rows.copy())

    def _on_weights(self, msg: Float64MultiArray) -> None:
        got = self._run_payload(msg)
        if got is not None:
            a, trial, w = got
            a.snapshots.append((trial, w.copy()))
            if trial == a.trials:
                a.final = w.copy()

    def _on_ready(self, msg: String) -> None:
        try:
            report = json.loads(msg.data)
            gen = int(report["generation"])
        except (ValueError, KeyError, TypeError, OverflowError):
            return
        if not isinstance(report, dict):
            return
        if gen >= self.host_generation:
            self.host_generation, self.host_report = gen, report

    # -- readiness
    def crowded(self, nodes: Counter[tuple[str, str]], rebuilding: bool = False) -> str | None:
        """Why the namespace is not one pair's (more than one learner, plant or plant host), or None.

        ``rebuilding``: the pair's plant host is building the plant the manager asked for, so
        two nodes named ``plant`` are the old one and the new: the graph drops the old one
        when the news of its end arrives, which took over 2 s (``CROWDED_S``) under load.
        """
        ns = self.namespace
        extra = {name: nodes[(name, ns)] for name in SINGLE_NODES
                 if nodes[(name, ns)] > 1 and not (rebuilding and name == "plant")}
        if not extra:
            return None
        counts = ", ".join(f"{n} nodes named {name!r}" for name, n in extra.items())
        return (f"namespace {ns} has {counts}: not one pair (a killed manager's pairs, or another manager's, "
                "in the same namespace?); refused as a worker")

    def ready(self, nodes: Counter[tuple[str, str]]) -> bool:
        """Every service and topic of the pair is there (``nodes``: the graph's (name, namespace) counts)."""
        ns = self.namespace
        if ("learner", ns) not in nodes:
            return False
        if (HOST_NODE, ns) in nodes:
            if self.host_generation < 0 or not self.host_params.service_is_ready():
                return False
            self.reseeder = "plant_host"
        elif ("plant", ns) in nodes:
            if not self.plant_params.service_is_ready():
                return False
            self.reseeder = "plant_parameter"
        else:
            return False
        clients = (self.learner_params, self.start_run, self.stop_run)
        if not (all(c.service_is_ready() for c in clients) and all(s.get_publisher_count() > 0 for s in self.subs)):
            return False
        return self._our_learner()

    def _our_learner(self) -> bool:
        """A pair we started is ready only once its learner says it is ours (its ``instance``).

        With the same node name in the same namespace, a stray learner (a killed manager's, say)
        looks like ours on the graph, and ours can appear seconds later on a loaded machine:
        until then the stray one would be the pair's.  Asked whenever the namespace shows one
        learner; an answer with another label sets :attr:`stray`.
        """
        if self.instance_ok:
            return True
        f = self._instance_future
        if f is None:
            if not self.learner_get.service_is_ready():
                return False
            self._instance_future = self.learner_get.call_async(GetParameters.Request(names=["instance"]))
            return False
        if not f.done():
            return False
        self._instance_future = None
        result = f.result()
        got = result.values[0].string_value if result is not None and len(result.values) == 1 else ""
        if got == self.instance:
            self.instance_ok = True
            return True
        self.stray = (f"namespace {self.namespace} has a learner this manager did not start (its instance is "
                      f"{got!r}, ours {self.instance!r}: a killed manager's pair, or another manager's?); "
                      "refused as a worker")
        return False

    def plant_publishers(self) -> set[bytes]:
        """GIDs of the publishers on ``<ns>/state`` (to tell a rebuilt plant from the old one)."""
        return writer_ids(self.node, join(self.namespace, "state"))

    def process_exit(self) -> str | None:
        """Why a spawned process of this pair has ended, or None while all run."""
        for role, p in self.procs.items():
            rc = p.poll()
            if rc is not None:
                return f"its {role} process (pid {p.pid}) exited with status {rc}"
        return None

    def renew_lease(self, now: float) -> None:
        """Publish the manager's lease on ``<ns>/lease`` when it is due (every :data:`LEASE_PERIOD_S`)."""
        if now - self.lease_sent >= LEASE_PERIOD_S:
            self.lease_sent = now
            self.lease.publish(String(data=self.node.get_fully_qualified_name()))

    def close(self) -> None:
        """Destroy this pair's clients, subscriptions and lease publisher (idempotent)."""
        node = self.node
        for c in (self.learner_params, self.learner_get, self.host_params, self.plant_params,
                  self.start_run, self.stop_run):
            node.destroy_client(c)
        for s in [*self.subs, self._ready_sub]:
            node.destroy_subscription(s)
        self.subs = []
        node.destroy_publisher(self.lease)


# ============================================================================ reseeding


def _host_reseed(pair: Pair, job: Job) -> Future:
    """Ask the pair's plant host for a fresh plant with the run's seed (and the cell's task)."""
    pair._want_generation = max(pair.host_generation, pair._want_generation) + 1
    task = job.cell.exp.task
    params = [Parameter("task", value=task.name), Parameter("seed", value=int(job.seed)),
              Parameter("plant", value=json.dumps(dict(task.plant))),
              Parameter("generation", value=pair._want_generation)]
    request = SetParametersAtomically.Request(parameters=[p.to_parameter_msg() for p in params])
    return pair.host_params.call_async(request)


def _host_done(pair: Pair) -> bool | str:
    if pair.host_generation < pair._want_generation:
        return False
    if not pair.host_report.get("ok", False):
        return f"the plant host could not build the plant: {pair.host_report.get('error')}"
    return True


def _parameter_reseed(pair: Pair, job: Job) -> Future:
    """Set ``seed`` on the plant node itself (works once the plant node takes a new seed between runs)."""
    msg = Parameter("seed", value=int(job.seed)).to_parameter_msg()
    return pair.plant_params.call_async(SetParametersAtomically.Request(parameters=[msg]))


def _parameter_done(pair: Pair) -> bool | str:
    return True


#: How a pair's plant is given the run seed: (send the request, is the new plant there).
#: ``plant_host``: a :class:`PlantHost` builds a new plant node; ``plant_parameter``: the
#: plant node's own ``seed`` parameter (read-only in sutton_rl_env/plant_node.py today).
RESEEDERS: dict[str, tuple[Callable[[Pair, Job], Future], Callable[[Pair], bool | str]]] = {
    "plant_host": (_host_reseed, _host_done),
    "plant_parameter": (_parameter_reseed, _parameter_done),
}

PLANT_SEED_FIX = (
    "the plant refused a new seed (a plant whose seed cannot change between runs): start the "
    f"pair's plant as a plant host ('{HOST_PROG} --ros-args -r __ns:=<ns>', which the sweep "
    "reseeds per run), or a plant node of this version (its seed restarts its streams)")
