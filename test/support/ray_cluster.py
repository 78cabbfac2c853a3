"""Ray nodes for the cluster tests: network namespaces on a bridge, nodes started and ended by PID.

* :class:`Namespaces` makes Linux network namespaces joined by a bridge that lives in a
  namespace of its own (``ip netns add``, veth pairs): nothing is added to the host's
  network, and processes inside reach only each other and their own loopback.  Closing
  it kills by PID every process still inside (the namespaces are ours, so is everything
  in them) and deletes the namespaces, whatever state the test left.
* :func:`start_node` runs ``ray start --block`` (head or worker) as a
  :class:`sutton_rl.processes.Child`, optionally inside a namespace, and waits until it
  says it is up (making Ray's token first where the machine has none,
  :func:`ensure_auth_token`); stop it with SIGTERM (``child.stop(sig=signal.SIGTERM)``),
  on which it ends its Ray processes (it ignores SIGINT).
* :func:`machine_lock` keeps the test sessions of this machine from using one machine-wide
  resource at once (Ray's token file, ``~/.ray/auth_token``).
* :func:`trial_records` reads a recording directory back at trial level (what must equal
  between two ways of running a sweep): per cell, the trial summaries, trajectories,
  weight snapshots and run records less when and from which commit they were written.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from sutton_rl.processes import Child, start

RAY = Path(sys.executable).with_name("ray")
#: What a Ray process gets in its environment here: no usage report.
RAY_ENV = {"RAY_USAGE_STATS_ENABLED": "0"}


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be used here (None: they can)."""
    if sys.platform != "linux":
        return "network namespaces are Linux only"
    if shutil.which("ip") is None:
        return "no 'ip' command (iproute2)"
    name = f"srlprobe{os.getpid()}"
    res = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if res.returncode != 0:
        return f"'ip netns add' is not permitted here: {res.stderr.strip() or res.returncode}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return None


def _ip(*args: str, ns: str | None = None) -> None:
    cmd = ["ip", "netns", "exec", ns, "ip", *args] if ns else ["ip", *args]
    subprocess.run(cmd, check=True, capture_output=True, text=True)


class Namespaces:
    """Namespaces ``hosts`` (name -> IPv4 address in 10.213.0.0/24) on one bridge."""

    def __init__(self, hosts: dict[str, str]) -> None:
        tag = f"srlray{os.getpid()}"
        self.names = {h: f"{tag}{h}" for h in hosts}
        self.bridge = f"{tag}br"
        self.ips = dict(hosts)
        self._made: list[str] = []
        try:
            for ns in [self.bridge, *self.names.values()]:
                _ip("netns", "add", ns)
                self._made.append(ns)
                _ip("link", "set", "lo", "up", ns=ns)
            _ip("link", "add", "br0", "type", "bridge", ns=self.bridge)
            _ip("link", "set", "br0", "up", ns=self.bridge)
            for k, (h, ns) in enumerate(self.names.items()):
                # Both ends are made inside their namespaces: the host's network is untouched.
                _ip("link", "add", "eth0", "netns", ns, "type", "veth", "peer", "name", f"p{k}", "netns", self.bridge)
                _ip("link", "set", f"p{k}", "master", "br0", ns=self.bridge)
                _ip("link", "set", f"p{k}", "up", ns=self.bridge)
                _ip("addr", "add", f"{self.ips[h]}/24", "dev", "eth0", ns=ns)
                _ip("link", "set", "eth0", "up", ns=ns)
        except BaseException:
            self.close()
            raise

    def exec_prefix(self, host: str) -> list[str]:
        """The command prefix that runs a command inside ``host``'s namespace."""
        return ["ip", "netns", "exec", self.names[host]]

    def pids(self, host: str) -> list[int]:
        """The processes inside ``host``'s namespace now."""
        res = subprocess.run(["ip", "netns", "pids", self.names[host]], capture_output=True, text=True)
        return [int(p) for p in res.stdout.split()]

    def close(self) -> None:
        """Kill every process left inside (by PID), delete the namespaces; idempotent."""
        for ns in list(self._made):
            res = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
            for pid in (int(p) for p in res.stdout.split()):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for ns in list(self._made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
            self._made.remove(ns)

    def __enter__(self) -> Namespaces:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextmanager
def machine_lock(name: str, timeout: float = 900.0) -> Iterator[None]:
    """Hold ``/tmp/sutton_rl-<name>.lock`` exclusively (``flock``) while the block runs.

    Every test session on this machine asks the same file, so a second one waits (up to
    ``timeout`` s) until the first is done; the lock goes with its process, killed or not.
    """
    # /tmp itself, not $TMPDIR: every session on the machine must ask the same file.
    with open(Path("/tmp") / f"sutton_rl-{name}.lock", "a+") as fh:
        end = time.monotonic() + timeout
        while True:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > end:
                    raise TimeoutError(f"another test session held the {name} lock for {timeout:g} s") from None
                time.sleep(0.5)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def cmdline(pid: int) -> str:
    """A process's command line ('' once it is gone)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


def comm(pid: int) -> str:
    """A process's name ('' once it is gone)."""
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return ""


def session_members(sid: int) -> list[int]:
    """The live processes of session ``sid`` (zombies excluded)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if fields[0] != "Z" and int(fields[3]) == sid:
            out.append(int(d.name))
    return out


def short_tmp(prefix: str) -> Path:
    """A temporary directory with a short path (Ray's unix sockets live under it: 107 bytes at most)."""
    return Path(tempfile.mkdtemp(prefix=prefix, dir="/tmp"))


#: What ``ray get-auth-token --generate`` said when it failed (None: it did not, or has not run).
_token_problem: str | None = None
_token_made = False


def ensure_auth_token() -> str | None:
    """Make this machine's Ray token (``~/.ray/auth_token``) if it has none, as Ray tells a user to.

    Ray 2.61 has token authentication on by default: ``ray start`` refuses to start without
    a token ("Token authentication is enabled but no authentication token was found"), and a
    job client without one is refused, while a bare ``ray.init()`` makes one.  So on a fresh machine a head started before any local Ray instance did not
    come up (measured: a head started here by hand).  The token is shared by every node here,
    the heads in network namespaces included (one file system); it is made under a machine
    lock, so two test sessions do not both write it.  Returns what the command said if it
    failed (a Ray without the command has no token authentication: then nothing is needed).
    """
    global _token_made, _token_problem
    if not _token_made:
        with machine_lock("ray-token"):
            res = subprocess.run([str(RAY), "get-auth-token", "--generate"], capture_output=True, text=True,
                                 timeout=120, env=dict(os.environ, **RAY_ENV))
        _token_problem = None if res.returncode == 0 else (res.stderr or res.stdout).strip()[-500:]
        _token_made = True
    return _token_problem


def start_node(args: Sequence[str], log: Path, *, prefix: Sequence[str] = (), env: dict[str, str] | None = None,
               timeout: float = 180.0) -> Child:
    """``ray start --block ARGS`` (in a namespace with ``prefix``), waited for until it is up."""
    token_problem = ensure_auth_token()
    child = start([*prefix, str(RAY), "start", "--block", "--disable-usage-stats", *args], log,
                  env=dict(os.environ, **RAY_ENV, **(env or {})))
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if "will now block forever" in child.output():
            return child
        if child.poll() is not None:
            break
        time.sleep(0.2)
    child.stop(grace=10.0, sig=signal.SIGTERM)
    token = f" ('ray get-auth-token --generate' failed: {token_problem})" if token_problem else ""
    raise RuntimeError(f"ray start {' '.join(args)} did not come up{token}: {child.output()[-2000:]}")


def trial_records(directory: Path) -> dict[str, tuple]:
    """Per cell label: trial summaries, trajectories, weight snapshots, run records (less mode, time, commit)."""
    from sutton_rl.mcap.reader import load_log

    out = {}
    for f in sorted(Path(directory).glob("*.mcap")):
        log = load_log(f)
        trials = {k: (v.trial.tolist(), v.steps.tolist(), v.returns.tolist(), v.end.tolist())
                  for k, v in log.trials.items()}
        traj = {k: log.trajectory(*k) for k in log.trajectory_keys()}
        weights = {(s.run, s.trial): s.weights for s in log.weights}
        # Less when and from which commit it was written (provenance: a node's own checkout).
        runs = {r: {k: v for k, v in m.items() if k not in ("mode", "created", "git_commit")}
                for r, m in log.run_meta.items()}
        assert log.label not in out, f"{log.label} recorded in two files"
        out[log.label] = (trials, traj, weights, runs)
    return out


def assert_same_records(a: dict[str, tuple], b: dict[str, tuple]) -> None:
    """Two :func:`trial_records` results are equal, trial for trial."""
    assert sorted(a) == sorted(b)
    for label in a:
        (ta, ja, wa, ma), (tb, jb, wb, mb) = a[label], b[label]
        assert ta == tb, label
        assert sorted(ja) == sorted(jb), label
        for k in ja:
            np.testing.assert_array_equal(ja[k], jb[k])
        assert sorted(wa) == sorted(wb), label
        for k in wa:
            np.testing.assert_array_equal(wa[k], wb[k])
        assert ma == mb, label
