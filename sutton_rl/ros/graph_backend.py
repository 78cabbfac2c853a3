"""Graph mode of the experiment manager: sweep runs on plant/learner node pairs over ROS topics.

:class:`GraphBackend` implements :class:`sutton_rl.sweep.execute.Backend`.  Its workers are **pairs**:
a learner node (``sutton-rl learner``) and a plant in one namespace (``/w0``, ``/w1``, …),
on this machine or any other in the ROS domain.  The backend

* starts ``spawn`` pairs itself (subprocesses, ended by it), or takes the namespaces it is
  given, or discovers pairs (nodes named ``learner`` whose namespace serves ``start_run``);
* gives each pair one run at a time: reseeds the plant for the run (below), sets the
  learner's parameters for the cell and run in one ``set_parameters_atomically`` call on
  ``<ns>/learner`` (alpha, lambda, trace, epsilon, q0, tilings, low, high, hash_size, task,
  seed = the run seed, run = the run index, trials, max_steps = the step cap, …), calls
  ``<ns>/start_run`` and collects ``trial_summary`` (and ``trial_trajectory`` when
  recording) and the final ``weights``;
* returns one :class:`~sutton_rl.sweep.plan.RunOutcome` per run, equal to
  :class:`~sutton_rl.sweep.fast.FastBackend`'s for the same cell and run: the learner and the
  plant use the run seed's streams and the same compiled kernels as the batched runner.

**Reseeding the plant.**  Each run must start the plant's streams and trial count from
the run seed.  A bare plant node (``sutton-rl plant``) does that when its ``seed``
parameter is set.  A pair's plant can also be a :class:`PlantHost` (``sutton-rl
plant_host``), which can also change the task and dynamics between runs:
a small node, ``<ns>/plant_host``, that holds an unchanged
:class:`sutton_rl.ros.plant.PlantNode` (``<ns>/plant``) and builds a fresh one, in the
same process, whenever its parameters ``task``, ``seed``, ``plant`` (dynamics overrides,
JSON) or ``generation`` are set; it announces each new plant on the latched topic
``<ns>/plant_host/ready`` (``std_msgs/String``, JSON ``{generation, task, seed, ok,
error}``).  A new plant in a running process takes ~10 ms; a new plant process ~1.5 s.
A pair whose plant is a bare ``sutton-rl plant`` is reseeded by setting ``seed`` on
``<ns>/plant`` (:data:`~sutton_rl.ros.graph_pair.RESEEDERS`); its task must be the cell's.

**A run is journaled only when it is known to be right.**  A learner fails the trial of a
reset that did not start it as the run's streams say (:mod:`sutton_rl.ros.learner`), so a
retried reset shows as an aborted run.  And for the plants the runner has too (a
registered task), each completed run is **replayed** in the in-process runner (same seed,
same kernels: milliseconds) before it is returned: steps, returns, ends and final weights
must be bit-identical, else the run is discarded and run again (:attr:`GraphBackend.replay_mismatches`
counts them; a run that differs ``MAX_MISMATCHES`` times stops the sweep with the reason).

**Pairs cannot outlive or outnumber their manager.**  Spawned pairs are started with a
parent-death signal (:mod:`sutton_rl.processes`): they get SIGTERM the moment the manager
dies, SIGKILL included (Linux).  Every pair, spawned or not, on this host or another, is
given a lease: the manager publishes on ``<ns>/lease`` every :data:`~sutton_rl.ros.graph_pair.LEASE_PERIOD_S` and
sets the learner's ``lease_timeout`` (``GraphConfig.lease_timeout``), so a run whose
manager died is stopped by its learner within that time, freeing the pair (pairs the
manager did not start are not ended: they are someone else's processes).  A namespace with
more than one ``learner``, ``plant`` or ``plant_host`` node (say a killed manager's
leftovers beside new pairs, or two managers' pairs) is refused as a worker, with the count
in the message: a spawned pair there is replaced in a fresh namespace.

**Faults.**  A run with an aborted trial (``end = 3``) is stopped and returned aborted;
:func:`sutton_rl.sweep.execute.execute` discards it and runs it again from its seed.  A pair that
fails mid-run (its process exited, a service call unanswered, no trial summary within the
timeout) loses its run to another pair, so a run is counted once, when it completes.  A
pair the backend spawned is replaced by a fresh one (in a new namespace, so stale DDS
endpoints of the dead one do not answer for it) up to ``max_respawns`` times.

**Recording.**  With ``recordings`` the backend, like the fast one, records one MCAP file
per cell (label = the cell key, ``mode = graph``) and so runs a cell's runs together
(``whole_cells``).  A run's ``sutton_rl.run`` record, trials and weight snapshots are
written when the run completes; an aborted or reassigned attempt writes nothing, so
every trial in the file is a trial of a counted run, with the values and layout the fast
backend writes for it.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from sutton_rl import contract
from sutton_rl.core.config import agent_to_dict
from sutton_rl.experiment import task_to_dict
from sutton_rl.learner import parameter_defaults
from sutton_rl.processes import Child, start, stop_all
from sutton_rl.ros.graph_pair import (
    CROWDED_S,
    PLANT_SEED_FIX,
    RESEEDERS,
    Attempt,
    Job,
    Pair,
    Phase,
    join,
)
from sutton_rl.ros.plant_host import HOST_NODE, HOST_PROG, HostSpec, PlantHost, plant_host_main  # noqa: F401 - re-exported
from sutton_rl.sweep.fast import recording_files
from sutton_rl.sweep.plan import Cell, RunOutcome
from sutton_rl.sweep.spec import SweepError

#: Slowest lock-step rate (steps/s) allowed for before a trial counts as stalled: the
#: summary timeout of a cell is ``trial_timeout + max_steps / MIN_STEP_RATE``.
MIN_STEP_RATE = 200.0
#: Discovery ends once the pairs found have not changed for this long (s).
GRAPH_SETTLE_S = 1.0
#: A run whose replay differs this many times stops the sweep (the pair's plant is not ours,
#: or not deterministic): rerunning it again would only loop.
MAX_MISMATCHES = 3
_NS = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)+")



# ============================================================================ configuration


@dataclass(frozen=True)
class GraphConfig:
    """How :class:`GraphBackend` finds its pairs and when it gives one up.

    ``spawn`` > 0: start that many local pairs (namespaces ``<prefix>0``, ``<prefix>1``, …);
    else ``namespaces`` (existing pairs); with neither, pairs are discovered: for
    ``discover_s`` seconds at least, then until the set found is settled (with none yet, or
    a learner not yet serving ``start_run``, up to ``ready_timeout`` s more).  A pair is
    given up when it is not ready within ``ready_timeout`` s, a service call is unanswered
    for ``call_timeout`` s, or no trial summary comes for
    ``trial_timeout + max_steps / MIN_STEP_RATE`` s.  ``plant_timeout`` is set on the
    learners (s without a state before a trial is aborted).  ``log_dir``: the spawned
    processes' output goes to ``<log_dir>/<namespace>_<role>.log`` (None: discarded).
    ``lease_timeout``: set on the learners: a run is stopped when the manager's lease is
    not renewed for that long.  ``replay``: check each run of a registered task against the
    in-process runner before it is returned (see the module docstring).
    """

    spawn: int = 0
    namespaces: tuple[str, ...] = ()
    prefix: str = "/w"
    discover_s: float = 3.0
    ready_timeout: float = 60.0
    call_timeout: float = 10.0
    trial_timeout: float = 30.0
    plant_timeout: float = 5.0
    max_respawns: int = 2
    log_dir: str | None = None
    ros_args: tuple[str, ...] = ()
    clock_dt: float = 0.0
    lease_timeout: float = 10.0
    replay: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.spawn, int) or isinstance(self.spawn, bool) or self.spawn < 0:
            raise ValueError(f"GraphConfig.spawn = {self.spawn!r} is not allowed; allowed: an integer >= 0")
        object.__setattr__(self, "namespaces", tuple(self.namespaces))
        if self.spawn and self.namespaces:
            raise ValueError(f"GraphConfig.namespaces = {list(self.namespaces)} is not allowed with spawn = "
                             f"{self.spawn}; allowed: either pairs to start or existing ones")
        for ns in self.namespaces:
            if not isinstance(ns, str) or not _NS.fullmatch(ns):
                raise ValueError(f"GraphConfig.namespaces[] = {ns!r} is not allowed; allowed: an absolute ROS "
                                 "namespace such as /w0 or /hostA/pair1")
        if len(set(self.namespaces)) != len(self.namespaces):
            raise ValueError(f"GraphConfig.namespaces = {list(self.namespaces)} is not allowed; allowed: distinct")
        if not _NS.fullmatch(self.prefix + "0"):
            raise ValueError(f"GraphConfig.prefix = {self.prefix!r} is not allowed; allowed: e.g. /w (-> /w0)")
        for name in ("discover_s", "ready_timeout", "call_timeout", "trial_timeout", "plant_timeout", "lease_timeout"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"GraphConfig.{name} = {v!r} is not allowed; allowed: seconds > 0")
        if not isinstance(self.max_respawns, int) or self.max_respawns < 0:
            raise ValueError(f"GraphConfig.max_respawns = {self.max_respawns!r} is not allowed; "
                             "allowed: an integer >= 0")
        object.__setattr__(self, "ros_args", tuple(self.ros_args))
        v = self.clock_dt
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0 <= v <= 3600:
            raise ValueError(f"GraphConfig.clock_dt = {v!r} is not allowed; allowed: seconds in [0, 3600] "
                             "(0: wall time)")
        if v and not self.spawn:
            raise ValueError(f"GraphConfig.clock_dt = {v!r} is not allowed without spawn; allowed: 0 (pairs this "
                             "manager did not start keep the clock they were started with)")


# ============================================================================ the backend


def _default_log(text: str) -> None:
    print(f"graph: {text}", file=sys.stderr, flush=True)


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    # The directory that holds the sutton_rl package (parents[2] of sutton_rl/ros/this.py): the
    # children run this very code, and no subpackage (sutton_rl/mcap) shadows a library (mcap).
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    if not env.get("AMENT_PREFIX_PATH") and os.path.isdir(os.path.join(sys.prefix, "share", "ament_index")):
        env["AMENT_PREFIX_PATH"] = sys.prefix  # the PyPI ROS wheels: the venv is the ament prefix
    return env


class GraphBackend:
    """Runs sweep runs on plant/learner pairs over ROS; see the module docstring.

    ``recordings``: record every trial, one MCAP file per cell (then :attr:`whole_cells`).
    ``snapshot_every`` is set on the learners.  The constructor waits until the pairs are
    ready (:meth:`wait_ready`) and raises :class:`SweepError` when none is.  Use it as a
    context manager or call :meth:`close` (idempotent): it ends the processes it started.
    """

    name = "graph"

    def __init__(self, config: GraphConfig, recordings: str | Path | None = None, snapshot_every: int = 0,
                 log: Callable[[str], None] | None = None) -> None:
        self.config = config
        self.recordings = None if recordings is None else Path(recordings)
        self.snapshot_every = int(snapshot_every)
        self.whole_cells = self.recordings is not None
        self.deleted_files: list[Path] = []
        self.log = log or _default_log
        self.pairs: list[Pair] = []
        #: Runs taken from a failed pair and given to another; runs stopped for an aborted trial.
        self.reassigned = 0
        self.aborted_runs = 0
        #: Completed runs checked against the in-process runner; those that differed (discarded, run again).
        self.replayed = 0
        self.replay_mismatches = 0
        self._mismatches: dict[tuple[str, int], int] = {}
        self._unreplayed: set[str] = set()
        self._warm = False
        self._closed = False
        self._fatal: SweepError | None = None
        self._queue: deque[Job] = deque()
        self._results: list[RunOutcome] = []
        self._recording: Any = None
        self._run_meta: dict[str, str] = {}
        self._nodes: Counter[tuple[str, str]] = Counter()
        self._nodes_at = -math.inf
        self.context = rclpy.Context()
        rclpy.init(args=["sutton_rl_sweep", *(["--ros-args", *config.ros_args] if config.ros_args else [])],
                   context=self.context)
        try:
            self.node = rclpy.create_node(f"sweep_manager_{os.getpid()}", context=self.context)
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
            if config.spawn:
                for k in range(config.spawn):
                    self.pairs.append(self._spawn(k, 0))
            elif config.namespaces:
                self.pairs = [self._pair(ns) for ns in config.namespaces]
            else:
                self.pairs = [self._pair(ns) for ns in self._discover()]
            self.wait_ready()
        except BaseException:
            self.close()
            raise

    # -- set-up
    def _discover(self) -> list[str]:
        """The namespaces of the pairs in the domain: a learner node whose namespace serves ``start_run``.

        Listens for ``discover_s`` s at least, then until the set found has not changed for
        :data:`GRAPH_SETTLE_S` and every learner the graph names serves ``start_run`` (a
        pair whose services are still being announced is not cut off); with none found yet, or
        with a learner still without ``start_run``, up to ``ready_timeout`` s more.  A freshly
        created participant can need several seconds on a loaded machine before the graph
        names the nodes and services of the others (measured: none within 2 s under CI load).
        """
        start = time.monotonic()
        give_up = start + self.config.discover_s + self.config.ready_timeout
        found: list[str] = []
        changed = start
        waiting_said = pending_said = False
        pending: list[str] = []
        while True:
            self.executor.spin_once(timeout_sec=0.1)
            now = time.monotonic()
            services = {name for name, _ in self.node.get_service_names_and_types()}
            learners = {ns for name, ns in self.node.get_node_names_and_namespaces() if name == "learner"}
            seen = sorted(ns for ns in learners if join(ns, "start_run") in services)
            # A learner the graph names whose start_run is not announced yet: its endpoints
            # arrive after its node name, so it is waited for (up to give_up), not cut off.
            pending = sorted(learners.difference(seen))
            if seen != found:
                found, changed = seen, now
            if now - start < self.config.discover_s:
                continue
            if found and now - changed >= GRAPH_SETTLE_S and (not pending or now >= give_up):
                break
            if found and pending and not pending_said:
                self.log(f"waiting up to {give_up - now:.0f} s more for learners not serving start_run yet: "
                         f"{', '.join(pending)}")
                pending_said = True
            if not found and not waiting_said:
                self.log(f"no worker pair found within {self.config.discover_s:g} s; waiting up to "
                         f"{self.config.ready_timeout:g} s more for one")
                waiting_said = True
            if now >= give_up:
                if found:
                    break
                raise SweepError(f"graph mode: no worker pair found in ROS domain {self.context.get_domain_id()} "
                                 f"within {self.config.discover_s + self.config.ready_timeout:g} s (a learner node "
                                 "whose namespace serves start_run); start pairs (--pairs N) or name them "
                                 "(--namespaces /a,/b)")
        if pending:
            self.log(f"learners without start_run left out: {', '.join(pending)}")
        self.log(f"discovered {len(found)} pairs: {', '.join(found)}")
        return found

    def _spawn(self, slot: int, respawns: int) -> Pair:
        ns = f"{self.config.prefix}{slot}" + (f"_r{respawns}" if respawns else "")
        # Not all digits, so that -p reads it as a string: this process, this namespace.
        instance = f"sweep_{os.getpid()}{ns.replace('/', '_')}"
        py = sys.executable
        # With clock_dt the pair runs in its own simulated time: the plant publishes <ns>/clock,
        # the learner follows it (its liveness timeouts stay on wall time).
        dt = float(self.config.clock_dt)
        sim = (["-p", f"clock_dt:={dt}"], ["-p", "use_sim_time:=true", "-r", "/clock:=clock"]) if dt else ([], [])
        cmds = {
            "plant_host": [py, "-m", "sutton_rl.ros.plant_host", "--ros-args", "-r", f"__ns:={ns}", *sim[0]],
            "learner": [py, "-m", "sutton_rl.apps.cli", "learner", "--ros-args", "-r", f"__ns:={ns}",
                        "-p", "autostart:=false", "-p", f"plant_timeout:={float(self.config.plant_timeout)}",
                        "-p", f"instance:={instance}", *sim[1]],
        }
        procs: dict[str, Child] = {}
        env = _child_env()
        for role, cmd in cmds.items():
            log = (os.devnull if self.config.log_dir is None
                   else Path(self.config.log_dir) / f"{ns.strip('/').replace('/', '_')}_{role}.log")
            # die_with_parent: a manager that dies (even SIGKILLed) takes its pairs with it.
            procs[role] = start(cmd, log, env=env, die_with_parent=True)
        return self._pair(ns, procs=procs, slot=slot, respawns=respawns, instance=instance)

    def _pair(self, ns: str, **kw: Any) -> Pair:
        return Pair(self.node, ns, ready_timeout=self.config.ready_timeout,
                    trajectories=self.recordings is not None, **kw)

    def _graph_nodes(self) -> Counter[tuple[str, str]]:
        """How many nodes of each (name, namespace) the graph has (a list: two of one name count 2)."""
        now = time.monotonic()
        if now - self._nodes_at > 0.1:
            self._nodes = Counter(self.node.get_node_names_and_namespaces())
            self._nodes_at = now
        return self._nodes

    def wait_ready(self) -> None:
        """Spin until no pair is starting; :class:`SweepError` when none is usable."""
        while any(p.phase is Phase.STARTING for p in self.pairs):
            self.executor.spin_once(timeout_sec=0.02)
            now = time.monotonic()
            for p in list(self.pairs):
                if p.phase is Phase.STARTING:
                    self._poll(p, now)
            self._raise_if_stuck()

    # -- the Backend protocol
    def run_batch(self, cells: Sequence[Cell], run_indices: Sequence[int]) -> list[RunOutcome]:
        """Run run ``run_indices[i]`` of ``cells[i]`` on the pairs, concurrently; one outcome each."""
        if self._closed:
            raise SweepError("GraphBackend is closed")
        if len(cells) != len(run_indices):
            raise ValueError(f"{len(cells)} cells for {len(run_indices)} run indices")
        if self.config.replay and not self._warm and cells and cells[0].exp.task.registered:
            # Load the runner's compiled code now, not in the middle of the batch, where the
            # first replay would hold up the spin loop (and the pairs' leases) for seconds.
            from sutton_rl.runner import run

            self._warm = True
            run(cells[0].exp.task, cells[0].exp.agent, 1, [0], threads=1, return_weights=True)
        self._queue = deque(Job(c, int(i)) for c, i in zip(cells, run_indices))
        self._results = []
        want = len(self._queue)
        if self.recordings is not None:
            self._open_recording(cells, run_indices)
        try:
            while len(self._results) < want:
                self.executor.spin_once(timeout_sec=0.01)
                now = time.monotonic()
                for p in list(self.pairs):
                    self._poll(p, now)
                for p in self.pairs:  # after the poll: a pair that looks crowded gets no run
                    if p.phase is Phase.IDLE and self._queue and p.crowded_since is None:
                        self._assign(p, self._queue.popleft())
                if self._fatal is not None:
                    raise self._fatal
                self._raise_if_stuck()
        finally:
            if self._recording is not None:
                self._recording.close()
                self._recording = None
        return self._results

    def close(self) -> None:
        """Stop runs on pairs not ours, end the processes we started, leave the graph (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self.replayed:
            self.log(f"{self.replayed} runs replayed in the in-process runner before they were returned; "
                     f"{self.replay_mismatches} differed (discarded and run again)")
        node = getattr(self, "node", None)
        if node is not None:
            busy = [p for p in self.pairs if not p.procs and p.phase in (Phase.RUNNING, Phase.STARTING_RUN)]
            futures = [p.stop_run.call_async(Trigger.Request()) for p in busy if p.stop_run.service_is_ready()]
            end = time.monotonic() + 2.0
            while futures and not all(f.done() for f in futures) and time.monotonic() < end:
                self.executor.spin_once(timeout_sec=0.05)
        stop_all([proc for p in self.pairs for proc in p.procs.values()])
        for p in self.pairs:
            if node is not None:
                p.close()
        if node is not None:
            self.executor.shutdown()
            node.destroy_node()
        self.context.try_shutdown()

    def __enter__(self) -> GraphBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- recording
    def _open_recording(self, cells: Sequence[Cell], runs: Sequence[int]) -> None:
        from sutton_rl.mcap.metadata import metadata_for_experiment
        from sutton_rl.mcap.recording import Recording

        c0 = cells[0]
        if any(c.key != c0.key for c in cells) or list(runs) != list(range(len(c0.seeds))):
            raise SweepError(f"{c0.key}: a recording backend runs a cell's runs 0..{len(c0.seeds) - 1} together, "
                             f"in order (got {[c.key for c in cells][:3]}..., runs {list(runs)})")
        assert self.recordings is not None
        for stale in recording_files(self.recordings, c0.key):
            stale.unlink()  # an interrupted attempt at this cell: its trials are recorded again
            self.deleted_files.append(stale)
        exp = c0.exp
        self._recording = Recording(self.recordings, c0.key, metadata_for_experiment(exp, mode="graph", label=c0.key))
        # The per-run record the in-process runner writes (sutton_rl.runner._run_recorded).
        self._run_meta = dict(self._recording.metadata)
        self._run_meta.update(task=exp.task.name, task_config=json.dumps(task_to_dict(exp.task)),
                              trials=str(exp.trials), run_seeds=json.dumps(list(c0.seeds)),
                              agent=json.dumps(agent_to_dict(exp.agent)))

    def _record(self, a: Attempt) -> None:
        rec = self._recording
        if rec is None:
            return
        run = a.job.run
        rec.write_run_metadata(run, self._run_meta)
        every = self.snapshot_every
        want = {k for k in range(every, a.trials, every)} if every else set()
        missing = sorted(want - {t for t, _ in a.snapshots})
        if missing:
            # The learner's weights topic keeps one message: two snapshots close together
            # can leave only the later one for us.
            self.log(f"{a.job.name}: weight snapshots after trials {missing} were not received; not recorded")
        snaps = sorted(a.snapshots, key=lambda s: s[0])
        si = 0
        for k, (steps, ret, end) in enumerate(a.summaries):
            rec.write_trial(run, k, steps, ret, end, a.trajectories[k], clamped=a.clamped[k])
            while si < len(snaps) and snaps[si][0] <= k + 1:
                if snaps[si][0] == k + 1:
                    rec.write_weights(run, k + 1, snaps[si][1])
                si += 1

    # -- driving the pairs
    def _assign(self, p: Pair, job: Job) -> None:
        now = time.monotonic()
        p.attempt = Attempt(job, now)
        assert p.reseeder is not None
        send, _ = RESEEDERS[p.reseeder]
        p._old_plant = p.plant_publishers()
        p.future = send(p, job)
        p.phase, p.since, p.deadline = Phase.RESEEDING, now, now + self.config.call_timeout

    def _configure(self, p: Pair, now: float) -> None:
        job = p.attempt.job  # type: ignore[union-attr]
        exp = job.cell.exp
        values = parameter_defaults(exp)
        values.update(seed=int(job.seed), run=int(job.run), plant_timeout=float(self.config.plant_timeout),
                      snapshot_every=self.snapshot_every, lease_timeout=float(self.config.lease_timeout))
        if p.reseeder == "plant_host" and p._old_plant:
            # A plant host builds a new plant per run: the learner's graph may still show the
            # old one when start_run comes (CI lost a trial to a reset sent then).
            values["replaced_writers"] = contract.writer_ids_text(p._old_plant)
        params = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        p.future = p.learner_params.call_async(SetParametersAtomically.Request(parameters=params))
        p.phase, p.since, p.deadline = Phase.CONFIGURING, now, now + self.config.call_timeout

    def _poll(self, p: Pair, now: float) -> None:
        if p.phase is Phase.DEAD:
            return
        why = p.process_exit()
        if why is not None:
            self._fail(p, why)
            return
        p.renew_lease(now)
        phase = p.phase
        # In every phase: a second learner can appear after the pair was found ready (a stray
        # one first, its own a moment later), and two learners on one plant spoil every run.
        # Refused when it lasts CROWDED_S: a plant host's rebuilt plant can be on the graph
        # before the old one is gone (two nodes named 'plant' for an instant; for over 2 s once,
        # under two test suites' load across network namespaces), so while the host rebuilds
        # the plant (the reseed waits for the old plant's state publisher to go) that pair
        # of plants is not counted (the CROWDED_S window starts when the reseed has ended).
        why = p.crowded(self._graph_nodes(), rebuilding=phase is Phase.RESEEDING and p.reseeder == "plant_host")
        if why is None:
            p.crowded_since = None
        else:
            p.crowded_since = now if p.crowded_since is None else p.crowded_since
            if now - p.crowded_since >= CROWDED_S:
                self._fail(p, why, crowded=True)
                return
        if phase is Phase.STARTING:
            if p.ready(self._graph_nodes()):
                p.phase, p.since = Phase.IDLE, now
                self.log(f"pair {p.namespace} ready ({p.reseeder}) after {now - p.started:.1f} s")
            elif p.stray is not None:
                self._fail(p, p.stray, crowded=True)
            elif now > p.deadline:
                self._fail(p, f"not ready within {self.config.ready_timeout:g} s (learner, plant and their "
                              "services/topics not all found)")
        elif phase is Phase.RESEEDING:
            self._poll_reseed(p, now)
        elif phase is Phase.CONFIGURING:
            if p.future is not None and p.future.done():
                result = p.future.result().result
                p.future = None
                if result.successful:
                    p.future = p.start_run.call_async(Trigger.Request())
                    p.phase, p.since, p.deadline = Phase.STARTING_RUN, now, now + self.config.call_timeout
                elif "fixed during a run" in result.reason:
                    self._fail(p, f"its learner is busy with another run ({result.reason})")
                else:
                    older = " (a learner of an older sutton_rl?)" if "undeclared" in result.reason else ""
                    self._fatal = SweepError(f"the learner of {p.namespace} refused the parameters of "
                                             f"{p.attempt.job.name}: {result.reason}{older}")  # type: ignore[union-attr]
            elif now > p.deadline:
                self._fail(p, f"its learner did not answer set_parameters within {self.config.call_timeout:g} s")
        elif phase is Phase.STARTING_RUN:
            if p.future is not None and p.future.done():
                resp = p.future.result()
                p.future = None
                if resp.success:
                    p.phase, p.since = Phase.RUNNING, now
                    p.attempt.progress = now  # type: ignore[union-attr]
                else:
                    self._fail(p, f"its learner refused start_run: {resp.message}")
            elif now > p.deadline:
                self._fail(p, f"its learner did not answer start_run within {self.config.call_timeout:g} s")
        elif phase is Phase.RUNNING:
            self._poll_running(p, now)
        elif phase is Phase.STOPPING:
            if p.future is not None and p.future.done():
                p.future = None
                p.deadline = now + 0.3  # a grace after the answer: the stopped trial's late summary is dropped
            elif p.future is None and now > p.deadline:
                # The aborted run goes back to execute(), which runs it again from its seed.
                a = p.attempt
                p.attempt = None
                p.phase, p.since = Phase.IDLE, now
                self._results.append(a.outcome())  # type: ignore[union-attr]
            elif p.future is not None and now > p.deadline:
                self._fail(p, f"its learner did not answer stop_run within {self.config.call_timeout:g} s")

    def _poll_reseed(self, p: Pair, now: float) -> None:
        assert p.reseeder is not None and p.attempt is not None
        if p.future is not None:
            if p.future.done():
                result = p.future.result().result
                p.future = None
                if not result.successful:
                    fix = f"; {PLANT_SEED_FIX}" if p.reseeder == "plant_parameter" else ""
                    self._fatal = SweepError(f"the plant of {p.namespace} refused seed {p.attempt.job.seed} for "
                                             f"{p.attempt.job.name}: {result.reason}{fix}")
                    return
            elif now > p.deadline:
                self._fail(p, f"its plant did not answer set_parameters within {self.config.call_timeout:g} s")
                return
            else:
                return
        _, done = RESEEDERS[p.reseeder]
        state = done(p)
        if isinstance(state, str):
            self._fatal = SweepError(f"pair {p.namespace}: {state}")
            return
        if not state:
            if now > p.deadline:
                self._fail(p, f"its plant host did not build the plant within {self.config.call_timeout:g} s")
            return
        # The rebuilt plant's state publisher seen here, the old one gone: the learner, which
        # hears the same discovery traffic, finds the new plant when start_run asks for it.
        pubs = p.plant_publishers()
        if (not pubs or pubs & p._old_plant) and now < p.deadline:
            return
        self._configure(p, now)

    def _poll_running(self, p: Pair, now: float) -> None:
        a = p.attempt
        assert a is not None
        if a.aborted:
            self.aborted_runs += 1
            end = a.summaries[-1]
            self.log(f"pair {p.namespace}: trial {len(a.summaries) - 1} of {a.job.name} aborted ({end[0]} steps); "
                     "the run is stopped and run again from its seed")
            p.future = p.stop_run.call_async(Trigger.Request())
            p.phase, p.since, p.deadline = Phase.STOPPING, now, now + self.config.call_timeout
            return
        if a.complete(self.recordings is not None):
            p.attempt = None
            p.phase, p.since = Phase.IDLE, now
            p.runs_done += 1
            outcome = a.outcome()
            if not self._replay_matches(p, a, outcome):
                return
            self._record(a)
            self._results.append(outcome)
            return
        limit = self.config.trial_timeout + (a.job.cell.exp.task.max_steps or 0) / MIN_STEP_RATE
        if now - a.progress > limit:
            self._fail(p, f"no trial summary for {now - a.progress:.1f} s (limit {limit:.0f} s) during {a.job.name}")

    def _replay_matches(self, p: Pair, a: Attempt, outcome: RunOutcome) -> bool:
        """Replay the run in the in-process runner; False (run queued again) when it differs."""
        exp = a.job.cell.exp
        if not self.config.replay or not exp.task.registered:
            if exp.task.name not in self._unreplayed:
                self._unreplayed.add(exp.task.name)
                self.log(f"runs of task {exp.task.name} are not replayed (" +
                         ("replay is off" if not self.config.replay else "not a plant the in-process runner has") + ")")
            return True
        from sutton_rl.runner import run

        res = run(exp.task, exp.agent, exp.trials, [a.job.seed], threads=1, return_weights=True)
        self.replayed += 1
        why = []
        for name, got, want in (("steps", outcome.steps, res.steps[0]), ("returns", outcome.returns, res.returns[0]),
                                ("ends", outcome.ended, res.ended[0])):
            if not np.array_equal(got, want):
                k = int(np.flatnonzero(got != want)[0]) if got.shape == want.shape else 0
                why.append(f"{name} of trial {k}: {got[k] if k < len(got) else '-'} here, "
                           f"{want[k] if k < len(want) else '-'} replayed")
        if a.final is not None and not np.array_equal(a.final.ravel(), res.weights[0].ravel(), equal_nan=True):
            why.append("the final weights")
        if not why:
            return True
        self.replay_mismatches += 1
        key = (a.job.cell.key, a.job.run)
        n = self._mismatches[key] = self._mismatches.get(key, 0) + 1
        self.log(f"pair {p.namespace}: {a.job.name} (seed {a.job.seed}) differs from its replay in the in-process "
                 f"runner ({'; '.join(why[:2])}): discarded, run again ({n} of {MAX_MISMATCHES})")
        if n >= MAX_MISMATCHES:
            self._fatal = SweepError(f"{a.job.name} (seed {a.job.seed}) differed from its replay in the in-process "
                                     f"runner {n} times (last on pair {p.namespace}: {why[0]}): is the pair's plant "
                                     f"the project's {exp.task.name}, with the sweep's dynamics?")
        else:
            self._queue.appendleft(a.job)
        return False

    def _fail(self, p: Pair, why: str, crowded: bool = False) -> None:
        """Give up ``p``: its run goes back to the queue; a spawned pair is replaced if allowed.

        ``crowded``: the namespace holds more than one pair; nothing is asked of its nodes
        (a stop_run would reach every learner there, someone else's too).
        """
        a = p.attempt
        p.attempt, p.future = None, None
        if a is not None:
            self._queue.appendleft(a.job)
            self.reassigned += 1
        p.phase = Phase.DEAD
        self.log(f"pair {p.namespace} failed: {why}" + (f"; {a.job.name} goes to another pair" if a else ""))
        if not p.procs:
            # An existing pair: ask it to stop, in case it is only slow; never used again.
            if not crowded and p.stop_run.service_is_ready():
                p.stop_run.call_async(Trigger.Request())
            return
        stop_all(list(p.procs.values()))
        p.close()
        if p.slot is not None and p.respawns < self.config.max_respawns and not self._closed:
            fresh = self._spawn(p.slot, p.respawns + 1)
            self.pairs[self.pairs.index(p)] = fresh
            self.log(f"pair {p.namespace} replaced by {fresh.namespace}")

    def _raise_if_stuck(self) -> None:
        if all(p.phase is Phase.DEAD for p in self.pairs):
            lost = len(self._queue)
            raise SweepError(f"graph mode: every worker pair failed ({', '.join(p.namespace for p in self.pairs)})"
                             + (f"; {lost} runs not done" if lost else "") + (
                                 f"; process logs in {self.config.log_dir}" if self.config.log_dir else ""))


if __name__ == "__main__":  # the plant host's old address: python -m sutton_rl.ros.graph_backend
    sys.exit(plant_host_main())
