"""Fast mode on a Ray cluster: each batch of runs is one Ray task running the fast runner.

``sutton-rl sweep FILE --ray [ADDRESS]`` runs the sweep with :class:`RayBackend`: with no
address (or ``local``) on a Ray instance it starts on this machine, with ``auto`` or
``HOST:PORT`` on a cluster already running (``ray start --head`` on one machine, ``ray start
--address=HEAD:6379`` on each of the others), from a machine of the cluster: from anywhere
else the sweep is submitted as a Ray job (``--submit``, :mod:`sutton_rl.sweep.ray_jobs`), which
runs this same command on the head.  Ray Client (``ray://``) is refused, pointing to
``--submit``.  Ray is an optional extra (``pip install "sutton_rl[ray]"``) and is imported only
here, only when a :class:`RayBackend` is made, so fast mode and ``sutton-rl --help`` never
import it.  Ray's own log goes to a file (:func:`_log_ray_to_file`), not the user's terminal.

What runs where:

* **A task** (:func:`_run_task`) gets a batch as plain data (each cell's experiment in
  :func:`~sutton_rl.experiment.experiment_to_dict` form, its task label, measure and
  fingerprint, and the run indices), rebuilds the cells with the node's own code
  (:func:`~sutton_rl.sweep.plan.cell_for`, so another version of the code shows as another
  fingerprint) and runs them through :class:`~sutton_rl.sweep.fast.FastBackend` on one core:
  the code local fast mode runs, so the results are local fast mode's.  It returns the
  outcomes as journal lines, the node's sutton_rl and contract versions and, when
  recording, the bytes of the cell's MCAP files (written to a temporary directory on the
  node and deleted there): recordings travel through Ray's object store, so the nodes
  need no shared directory.
* **The manager** (this process) keeps the journal: :func:`~sutton_rl.sweep.execute.execute`
  keeps :attr:`RayBackend.slots` tasks in flight and journals each batch as it finishes,
  after checking that every outcome carries its cell's fingerprint and that the node runs
  this manager's versions; it writes a recorded cell's files into the recording directory
  (each atomically, :mod:`sutton_rl.files`: a ``.part`` file renamed) before the cell is journaled.  A cell
  the journal does not hold complete is run again and its old files replaced, as in local
  fast mode, so a manager killed even by SIGKILL resumes exactly.
* **Ray** schedules the tasks on the cluster's cores and retries a task whose worker
  process or node died (:attr:`RayConfig.max_retries` times), on another node if its own is
  gone.  A task that raises (a bug, not a lost node) is not retried: the sweep stops with
  its error.

Before anything runs, an address is checked: a ``HOST:PORT`` must accept a TCP connection
within 5 s, and then a separate process (:data:`PROBE_CODE`) must connect to the cluster
within :attr:`RayConfig.connect_timeout` seconds, or it is killed: Ray itself keeps retrying
an address where no cluster answers, for minutes.  Then every node of the cluster is asked
for its sutton_rl and contract versions by a task pinned to it; a node that differs (or
cannot import sutton_rl) is refused, naming both versions.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sutton_rl import __version__, contract
from sutton_rl.files import PART_SUFFIX, WriteFailed, atomic_write_bytes
from sutton_rl.sweep.fast import FastBackend, recording_files
from sutton_rl.sweep.plan import Cell, RunOutcome
from sutton_rl.sweep.spec import SweepError

#: How to install Ray for this package (named by every refusal for want of it).
EXTRA = 'pip install "sutton_rl[ray]"'
#: ``--ray`` with no address: a Ray instance started on this machine for the sweep.
LOCAL = "local"
#: Suffix of a recording file while the manager writes it (renamed when complete).
PART = PART_SUFFIX
#: A task's scratch directory on its node: ``sutton_rl-ray-<pid>-<random>``.
SCRATCH_PREFIX = "sutton_rl-ray-"

_HOST = r"[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?|\[[0-9A-Fa-f:.]+\]"
_ADDRESS = re.compile(rf"(?P<host>{_HOST}):(?P<port>[0-9]{{1,5}})")
#: Ray Client's address form, retired: refused naming ``--submit``.
CLIENT_SCHEME = "ray://"


class RayUnavailable(SweepError):
    """Ray is not installed here (the message names the extra that installs it)."""


def check_address(address: str) -> str:
    """``address`` if it is one :class:`RayConfig` takes; ``ValueError`` naming the forms allowed."""
    if address.startswith(CLIENT_SCHEME):
        raise ValueError(f"--ray {address}: Ray Client (ray://) is not supported; from outside the cluster submit "
                         "the sweep as a Ray job: --submit http://HEAD:8265 --out /ABS/PATH (docs/SWEEPS.md)")
    m = _ADDRESS.fullmatch(address)
    if address in (LOCAL, "auto") or (m is not None and 0 < int(m.group("port")) < 65536):
        return address
    raise ValueError(f"--ray address {address!r} is not allowed; allowed: nothing or 'local' (a Ray instance on "
                     "this machine), 'auto' (the cluster this machine belongs to), HOST:PORT (a cluster's head, "
                     "e.g. 10.0.0.1:6379, from a machine of the cluster)")


@dataclass(frozen=True)
class RayConfig:
    """Where and how the Ray backend runs, validated once.

    ``address``: :data:`LOCAL` (start a Ray instance here, with ``cpus`` CPUs, default all),
    ``auto`` or ``HOST:PORT`` (a cluster running already: its nodes' CPUs are what their
    ``ray start --num-cpus`` gave, so ``cpus`` must be None).
    ``connect_timeout``: seconds for an address to answer; ``probe_timeout``: seconds for
    every node to report its versions; ``max_retries``: how often Ray retries a task whose
    worker or node died; ``prefetch``: tasks in flight per CPU (one more waits while one
    runs, so a core never idles between tasks).
    """

    address: str = LOCAL
    cpus: int | None = None
    connect_timeout: float = 20.0
    probe_timeout: float = 180.0
    max_retries: int = 3
    prefetch: int = 2

    def __post_init__(self) -> None:
        """Check every field; ``ValueError`` names the field, its value and what is allowed."""
        check_address(self.address)
        if self.cpus is not None:
            if self.address != LOCAL:
                raise ValueError(f"cpus = {self.cpus} is not allowed with the cluster at {self.address}; allowed: "
                                 "none (each node gives its CPUs with 'ray start --num-cpus N'); --threads sets the "
                                 "CPUs of a local Ray instance only")
            if isinstance(self.cpus, bool) or not isinstance(self.cpus, int) or self.cpus < 1:
                raise ValueError(f"cpus = {self.cpus!r} is not allowed; allowed: an integer >= 1, or none for all")
        for name in ("connect_timeout", "probe_timeout"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v < 86400):
                raise ValueError(f"{name} = {v!r} is not allowed; allowed: seconds > 0")
        for name, low in (("max_retries", 0), ("prefetch", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} = {v!r} is not allowed; allowed: an integer >= {low}")


# ============================================================================ on a node


def encode_batch(cells: Sequence[Cell], run_indices: Sequence[int], record: bool, snapshot_every: int) -> dict:
    """A batch as plain data (no class of ours crosses to a node that may run other code)."""
    from sutton_rl.experiment import experiment_to_dict

    index: dict[str, int] = {}
    table: list[dict[str, Any]] = []
    items = []
    for c, run in zip(cells, run_indices):
        if c.key not in index:
            index[c.key] = len(table)
            table.append({"task": c.task, "first_n": c.first_n, "measure": c.measure, "fingerprint": c.fingerprint,
                          "experiment": experiment_to_dict(c.exp)})
        items.append((index[c.key], int(run)))
    return {"version": __version__, contract.VERSION_KEY: contract.CONTRACT_VERSION, "cells": table, "items": items,
            "record": bool(record), "snapshot_every": int(snapshot_every)}


def _node_identity() -> dict[str, Any]:
    ip = ""
    try:
        import ray

        ip = ray.util.get_node_ip_address()
    except Exception:  # outside a Ray worker (a unit test calling run_batch_here)
        pass
    return {"version": __version__, contract.VERSION_KEY: contract.CONTRACT_VERSION, "host": socket.gethostname(),
            "ip": ip, "pid": os.getpid()}


def run_batch_here(batch: Mapping[str, Any], scratch: str | Path | None = None) -> dict[str, Any]:
    """Run an :func:`encode_batch` batch in this process; what a Ray task returns.

    The cells are rebuilt with this process's code.  A cell whose fingerprint comes out
    other than the manager's is not run: the reply says so (``refused``), and the
    manager refuses the node.  Recordings go to a fresh directory under ``scratch``
    (default: the system's temporary directory) and come back as ``files``:
    ``[(file name, bytes), ...]`` per cell key; the directories a killed task left there
    (its process gone) are deleted first.
    """
    from sutton_rl.core.config import ConfigError
    from sutton_rl.experiment import experiment_from_dict
    from sutton_rl.sweep.plan import cell_for

    reply: dict[str, Any] = dict(_node_identity(), outcomes=[], files={}, refused=None, wall_s=0.0)
    t0 = time.perf_counter()
    cells: list[Cell] = []
    for d in batch["cells"]:
        try:
            cell = cell_for(str(d["task"]), experiment_from_dict(d["experiment"]), int(d["first_n"]), str(d["measure"]))
        except (ConfigError, KeyError, TypeError, ValueError) as exc:
            reply["refused"] = f"cannot build cell {d.get('task')!r}: {exc}"
            return reply
        if cell.fingerprint != d["fingerprint"]:
            reply["refused"] = (f"{cell.key}: fingerprint {cell.fingerprint} here, {d['fingerprint']} on the manager "
                                "(another version of the code gives other results)")
            return reply
        cells.append(cell)
    run_cells = [cells[k] for k, _ in batch["items"]]
    runs = [int(r) for _, r in batch["items"]]
    if scratch is not None:
        Path(scratch).mkdir(parents=True, exist_ok=True)
    _remove_orphans(Path(scratch or tempfile.gettempdir()))
    tmp = Path(tempfile.mkdtemp(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-", dir=scratch)) if batch["record"] else None
    try:
        with FastBackend(threads=1, recordings=tmp, snapshot_every=int(batch["snapshot_every"])) as fb:
            got = fb.run_batch(run_cells, runs)
        reply["outcomes"] = [o.to_json() for o in got]
        if tmp is not None:
            for key in dict.fromkeys(c.key for c in run_cells):
                reply["files"][key] = [(p.name, p.read_bytes()) for p in recording_files(tmp, key)]
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    reply["wall_s"] = time.perf_counter() - t0
    return reply


def _remove_orphans(scratch: Path) -> None:
    """Delete the scratch directories of tasks whose process is gone (a worker killed mid-task)."""
    for d in scratch.glob(SCRATCH_PREFIX + "*-*"):
        pid = d.name[len(SCRATCH_PREFIX):].split("-", 1)[0]
        if not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(d, ignore_errors=True)
        except PermissionError:  # alive, someone else's
            pass


def _run_task(batch: Mapping[str, Any]) -> dict[str, Any]:
    """The Ray task: one batch on one core of the node Ray picked (see :func:`run_batch_here`)."""
    scratch = "/dev/shm" if os.access("/dev/shm", os.W_OK) else None  # the files live a moment: keep them in memory
    return run_batch_here(batch, scratch)


def _version_probe() -> Callable[[], dict[str, Any]]:
    """A function Ray ships by value (it is local): it runs even where sutton_rl is missing or other."""

    def probe() -> dict[str, Any]:
        import os
        import socket

        out: dict[str, Any] = {"host": socket.gethostname(), "pid": os.getpid(), "version": None,
                               "contract_version": None, "error": None}
        try:
            import ray

            out["ip"] = ray.util.get_node_ip_address()
        except Exception:
            out["ip"] = ""
        try:
            import sutton_rl
            from sutton_rl import contract as c

            out["version"] = getattr(sutton_rl, "__version__", None)
            out["contract_version"] = getattr(c, "CONTRACT_VERSION", None)
            out["path"] = os.path.dirname(sutton_rl.__file__)
        except Exception as exc:  # noqa: BLE001 - whatever it is, the node cannot run the sweep
            out["error"] = f"{type(exc).__name__}: {exc}"
        return out

    return probe


def version_problem(report: Mapping[str, Any]) -> str | None:
    """Why a node's report (its versions) rules it out, naming both versions; None if it matches."""
    where = f"node {report.get('ip') or '?'} ({report.get('host') or '?'})"
    mine = f"this manager runs sutton_rl {__version__} (contract version {contract.CONTRACT_VERSION})"
    if report.get("error"):
        return f"{where} cannot import sutton_rl ({report['error']}); {mine}: install it there ({EXTRA})"
    theirs = (report.get("version"), report.get(contract.VERSION_KEY))
    if theirs != (__version__, contract.CONTRACT_VERSION):
        return (f"{where} runs sutton_rl {theirs[0]} (contract version {theirs[1]}); {mine}: "
                "install the same sutton_rl on every node")
    return None


# ============================================================================ the manager's side

#: Run in a child process by :meth:`RayBackend._probe_address`: connect, say so, leave.
PROBE_CODE = """\
import logging, sys
import ray
ray.init(address=sys.argv[1], logging_level=logging.ERROR, log_to_driver=False)
print("connected", flush=True)
ray.shutdown()
"""


#: The manager's Ray log (Ray's own lines, which do not go to the user's terminal): a new file
#: ``sutton_rl-ray-<random>.log`` in the temporary directory, named in one line.
RAY_LOG_PREFIX = "sutton_rl-ray-"


def _log_ray_to_file() -> Path:
    """Send the ``ray`` logger (what ``ray.init`` and the driver print) to a new temporary file; its path."""
    fd, name = tempfile.mkstemp(prefix=RAY_LOG_PREFIX, suffix=".log")
    os.close(fd)
    handler = logging.FileHandler(name, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logger = logging.getLogger("ray")
    for h in list(logger.handlers):
        logger.removeHandler(h)
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    logger.propagate = False
    return Path(name)


def _reclaim_stop_signals() -> None:
    """Put the program's own SIGTERM/SIGINT handlers back over those ``ray.init`` installed in C.

    Ray's driver installs a failure handler for SIGTERM that prints a stack and ends the
    process at once (measured: ``ray job stop`` killed the manager with ``*** SIGTERM received
    ***``), so the program's own stop (:class:`sutton_rl.processes.StopSignals`: Ray left and
    the lock released in order) never ran.  Python still holds its handler: installing it
    again puts it in front.  Nothing happens outside the main thread or without a Python handler.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return
    for sig in (signal.SIGTERM, signal.SIGINT):
        handler = signal.getsignal(sig)
        if callable(handler):
            signal.signal(sig, handler)


def _last_error_line(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    errors = [ln for ln in lines if re.match(r"[A-Za-z_.]*(Error|Exception)\b", ln)]
    return (errors or lines or ["no output"])[-1][:300]


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[-1] if text else ''}"[:400]


class RayBackend:
    """Fast mode on Ray: implements :class:`~sutton_rl.sweep.execute.Backend` with ``submit``/``collect``.

    Connects (or starts a local instance) and checks every node's versions when made;
    :class:`RayUnavailable` without Ray, :class:`SweepError` for an address that does not
    answer or a node that runs other versions (one line each; nothing has run then).
    ``recordings``: the directory each recorded cell's MCAP files are written to (None: no
    recording).  ``log`` gets one line saying where the sweep runs once connected (default:
    standard error).
    """

    name = "ray"

    def __init__(self, config: RayConfig, recordings: str | Path | None = None, snapshot_every: int = 0,
                 log: Callable[[str], None] | None = None) -> None:
        self.config = config
        self.recordings = None if recordings is None else Path(recordings)
        self.snapshot_every = int(snapshot_every)
        self.whole_cells = self.recordings is not None
        self.log = log or (lambda line: print(f"ray: {line}", file=sys.stderr))
        self.deleted_files: list[Path] = []
        #: Node address -> batches it returned (what ran where).
        self.batches_by_node: dict[str, int] = {}
        #: ``(node address, process id)`` of the worker that ran the batch collected last.
        self.last_worker: tuple[str, int] | None = None
        self.nodes: list[dict[str, Any]] = []
        self.cpus = 0.0
        self._pending: dict[Any, tuple[int, list[str]]] = {}
        self._next = 0
        self._ray: Any = None
        self._task: Any = None
        try:
            import ray
        except ModuleNotFoundError as exc:
            raise RayUnavailable(f"--ray needs Ray, which is not installed here (Python module {exc.name}): "
                                 f"{EXTRA}") from None
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage report leaves the machine
        self.log_file = _log_ray_to_file()
        self._connect(ray)
        _reclaim_stop_signals()
        self._ray = ray
        try:
            self._task = ray.remote(max_retries=config.max_retries, num_cpus=1)(_run_task)
            self._check_nodes()
            where = ("a Ray instance on this machine" if config.address == LOCAL
                     else f"the Ray cluster at {config.address}")
            self.log(f"{where}{self.progress_note.removeprefix(' on ray')}: sutton_rl {__version__} "
                     f"(contract version {contract.CONTRACT_VERSION}) on every node; Ray's own log: {self.log_file}")
            if self.recordings is not None and self.recordings.is_dir():
                for part in self.recordings.glob("*" + PART):
                    part.unlink()  # a manager killed while writing a file: the cell is redone
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ connecting

    def _connect(self, ray: Any) -> None:
        """Probe the address (not for a local instance), then ``ray.init``; :class:`SweepError` in one line."""
        config = self.config
        if config.address != LOCAL:
            self._probe_address()
        # configure_logging=False: Ray keeps the file handler set up by _log_ray_to_file.
        common = {"logging_level": logging.INFO, "log_to_driver": False, "configure_logging": False}
        try:
            if config.address == LOCAL:
                ray.init(address="local", num_cpus=config.cpus, include_dashboard=False, **common)
            else:
                ray.init(address=config.address, **common)
        except Exception as exc:  # noqa: BLE001 - Ray raises many kinds; the user gets one line
            try:
                ray.shutdown()  # what a failed connect left set up
            except Exception:  # noqa: BLE001, S110 - nothing was connected: nothing to end
                pass
            raise SweepError(f"ray: cannot connect to {config.address}: {_one_line(exc)}") from None

    def _probe_address(self) -> None:
        from sutton_rl.processes import start

        t = self.config.connect_timeout
        m = _ADDRESS.fullmatch(self.config.address)
        if m is not None:  # a host and port: is anything listening there? (Ray would retry for minutes)
            host, port = m.group("host").strip("[]"), int(m.group("port"))
            try:
                socket.create_connection((host, port), timeout=min(5.0, t)).close()
            except OSError as exc:
                raise SweepError(f"ray: no Ray cluster at {self.config.address}: {exc.strerror or exc}; start one "
                                 "('ray start --head') or give the head's address") from None
        child = start([sys.executable, "-c", PROBE_CODE, self.config.address],
                      env=dict(os.environ, RAY_USAGE_STATS_ENABLED=os.environ.get("RAY_USAGE_STATS_ENABLED", "0")))
        try:
            child.wait(timeout=t)
        except Exception:  # subprocess.TimeoutExpired: no answer in time (Ray would keep trying)
            child.stop(grace=0.0)
            raise SweepError(f"ray: no Ray cluster answered at {self.config.address} within {t:g} s; start one "
                             "('ray start --head') or give the head's address") from None
        out = child.output()
        child.stop(grace=0.0)
        if child.returncode != 0 or "connected" not in out.splitlines():
            raise SweepError(f"ray: cannot connect to {self.config.address}: {_last_error_line(out)}")

    def _check_nodes(self) -> None:
        ray = self._ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        alive = [n for n in ray.nodes() if n.get("Alive")]
        self.cpus = float(ray.cluster_resources().get("CPU", 0.0))
        if self.cpus < 1:
            raise SweepError(f"ray: the cluster at {self.config.address} has no CPU to run tasks on")
        if self.config.address == LOCAL:
            # This interpreter started the instance: its workers run this very code (each task
            # reply is checked all the same).
            self.nodes = [{"ip": n.get("NodeManagerAddress", ""), "host": socket.gethostname(),
                           "version": __version__, contract.VERSION_KEY: contract.CONTRACT_VERSION} for n in alive]
            return
        probe = ray.remote(num_cpus=0, max_retries=1)(_version_probe())
        refs = {probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote():
                n for n in alive}
        ready, missing = ray.wait(list(refs), num_returns=len(refs), timeout=self.config.probe_timeout)
        if missing:
            slow = ", ".join(refs[r].get("NodeManagerAddress", "?") for r in missing)
            raise SweepError(f"ray: node(s) {slow} did not report their sutton_rl version within "
                             f"{self.config.probe_timeout:g} s")
        for r in ready:
            try:
                report = ray.get(r)
            except Exception as exc:  # noqa: BLE001
                raise SweepError(f"ray: node {refs[r].get('NodeManagerAddress', '?')} could not run a task: "
                                 f"{_one_line(exc)}") from None
            problem = version_problem(report)
            if problem is not None:
                raise SweepError(f"ray: {problem}")
            self.nodes.append(report)

    # ------------------------------------------------------------------ the backend

    @property
    def slots(self) -> int:
        """Batches :func:`~sutton_rl.sweep.execute.execute` keeps in flight: ``prefetch`` per CPU of the cluster."""
        return max(1, int(self.cpus)) * self.config.prefetch

    @property
    def progress_note(self) -> str:
        """What the progress line says about where the sweep runs."""
        n = len(self.nodes)
        return f" on ray ({n} node{'s' if n != 1 else ''}, {self.cpus:g} CPU{'s' if self.cpus != 1 else ''})"

    def submit(self, cells: Sequence[Cell], run_indices: Sequence[int]) -> int:
        """Start one Ray task for the batch; its token for :meth:`collect`."""
        if self._ray is None:
            raise SweepError("RayBackend is closed")
        if len(cells) != len(run_indices):
            raise ValueError(f"{len(cells)} cells for {len(run_indices)} run indices")
        if self.whole_cells:
            by_cell: dict[str, list[int]] = {}
            for c, i in zip(cells, run_indices):
                by_cell.setdefault(c.key, []).append(int(i))
            for c in {c.key: c for c in cells}.values():
                if by_cell[c.key] != list(range(len(c.seeds))):
                    raise SweepError(f"{c.key}: a recording backend runs a cell's runs 0..{len(c.seeds) - 1} "
                                     f"together, in order (got {by_cell[c.key]})")
        batch = encode_batch(cells, run_indices, self.whole_cells, self.snapshot_every)
        name = "sweep " + (cells[0].key if len({c.key for c in cells}) == 1 else f"{cells[0].key} +{len(cells) - 1}")
        ref = self._task.options(name=name).remote(batch)
        token = self._next
        self._next += 1
        self._pending[ref] = (token, list(dict.fromkeys(c.key for c in cells)))
        return token

    def collect(self) -> tuple[int, list[RunOutcome]]:
        """Wait for the next batch to finish; its token and outcomes (recordings written first)."""
        ray = self._ray
        if not self._pending:
            raise SweepError("RayBackend.collect: no batch is running")
        ready, _ = ray.wait(list(self._pending), num_returns=1)
        ref = ready[0]
        token, keys = self._pending.pop(ref)
        try:
            reply = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            raise SweepError(f"ray: the task running {keys[0]} failed: "
                             f"{_one_line(getattr(exc, 'cause', None) or exc)}") from None
        except ray.exceptions.RayError as exc:  # its worker or node died more often than max_retries
            raise SweepError(f"ray: the task running {keys[0]} was lost {self.config.max_retries + 1} times "
                             f"({_one_line(exc)})") from None
        problem = version_problem(reply)
        if problem is None and reply.get("refused"):
            problem = f"node {reply.get('ip')} ({reply.get('host')}) refused the batch: {reply['refused']}"
        if problem is not None:
            raise SweepError(f"ray: {problem}")
        node = str(reply.get("ip") or reply.get("host") or "?")
        self.batches_by_node[node] = self.batches_by_node.get(node, 0) + 1
        self.last_worker = (node, int(reply.get("pid", 0)))
        if self.recordings is not None:
            self._write_recordings(reply["files"])
        return token, [RunOutcome.from_json(line) for line in reply["outcomes"]]

    def _write_recordings(self, files: Mapping[str, Sequence[tuple[str, bytes]]]) -> None:
        assert self.recordings is not None
        self.recordings.mkdir(parents=True, exist_ok=True)
        for key, parts in files.items():
            for stale in recording_files(self.recordings, key):
                stale.unlink()  # an interrupted attempt at this cell: its trials are recorded again
                self.deleted_files.append(stale)
            for name, data in parts:
                try:  # atomic: a manager killed or a disk full here leaves no half file (the cell is redone)
                    atomic_write_bytes(self.recordings / Path(name).name, data, f"the recording of {key}")
                except WriteFailed as exc:
                    raise SweepError(str(exc)) from None

    def run_batch(self, cells: Sequence[Cell], run_indices: Sequence[int]) -> list[RunOutcome]:
        """One batch, waited for (the plain :class:`~sutton_rl.sweep.execute.Backend` call)."""
        if self._pending:
            raise SweepError("RayBackend.run_batch while batches submitted with submit() are running")
        self.submit(cells, run_indices)
        return self.collect()[1]

    def close(self) -> None:
        """Leave the cluster (a local instance stops); idempotent.  Tasks still running are cancelled."""
        ray, self._ray = self._ray, None
        self._pending.clear()
        if ray is not None and ray.is_initialized():
            ray.shutdown()

    def __enter__(self) -> RayBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
