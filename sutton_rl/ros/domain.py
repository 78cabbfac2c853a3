"""A ROS domain of our own: a ``ROS_DOMAIN_ID`` no other process on this machine uses, checked.

DDS tests and the demo start node processes that find each other by discovery: a foreign
node in their domain (another test session's learner, a user's robot, an orphan left by a
killed run) answers their services and publishes on their topics, and they fail in ways
that have nothing to do with the code.  So a domain is taken in two steps:

1. **reserved** on this machine: an exclusive ``flock`` on
   ``<tmp>/sutton_rl-ros-domains/<id>.lock`` (:class:`DomainLock`), held as long as the
   process lives (released by the kernel however it ends), so two of our processes that
   both ask never take the same id.  The lock belongs to the open file, not to the process:
   children started with its descriptor (:meth:`DomainLock.fileno`, ``pass_fds`` of
   :func:`sutton_rl.processes.start`) share it, and it is free only once the last of them
   and the taker have closed it or exited (the demo: its nodes keep the domain reserved
   while they live, even after a SIGKILL of the demo);
2. **checked empty**: a throwaway node in its own rclpy context joins the domain, waits
   :data:`PROBE_WAIT_S` for discovery and lists the nodes it sees (:func:`foreign_nodes`);
   a domain where any other node shows up (a process that holds no lock of ours, such as
   an orphan whose session died, or a program of someone else) is passed over.

:func:`reserve` does both, over the ids :data:`DOMAIN_MIN` … :data:`DOMAIN_MAX` (the range
ROS 2 documents as free of port clashes on Linux; 0, everyone's default, is never taken).
The check sees ROS nodes in the discovery range of this process (``ROS_AUTOMATIC_DISCOVERY_RANGE``,
``ROS_STATIC_PEERS``); a bare DDS participant with no ROS node is not one it can name.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO

from sutton_rl.folder_lock import HeldLock

#: The domain ids taken: 1 … 101 (ROS 2's port-clash-free range on Linux, without 0).
DOMAIN_MIN, DOMAIN_MAX = 1, 101
#: Seconds the probe node listens before it says a domain is empty (participant and node
#: discovery on one host took 0.05-1.0 s, measured on a loaded 2-core machine; absence cannot be
#: waited for by a condition, so the wait is fixed).
PROBE_WAIT_S = 3.0
#: The probe's node name (its own entries are left out of what it reports).
PROBE_NODE = "sutton_rl_domain_probe"


def lock_dir() -> Path:
    """Where the domain locks live (shared by every process of this machine that uses the same temp dir)."""
    return Path(tempfile.gettempdir()) / "sutton_rl-ros-domains"


class DomainLock(HeldLock):
    """An exclusive lock on one domain id, held until :meth:`close` (idempotent) or the process ends."""

    def __init__(self, domain: int, fh: IO[str]) -> None:
        self.domain = domain
        self._fh = fh
        self._what = f"ROS domain {domain}"

    @classmethod
    def try_take(cls, domain: int) -> DomainLock | None:
        """The lock on ``domain`` if no other process holds it, else None."""
        directory = lock_dir()
        directory.mkdir(parents=True, exist_ok=True)
        # "a", not "w": a process that finds the lock taken must not empty the holder's PID line.
        fh = open(directory / f"{domain}.lock", "a")  # noqa: SIM115 - held open: the lock lives as long as it
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            return None
        fh.truncate(0)
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        return cls(domain, fh)

    @classmethod
    def is_free(cls, domain: int) -> bool:
        """True if no process holds the lock on ``domain`` now (taken and released at once to find out)."""
        lock = cls.try_take(domain)
        if lock is None:
            return False
        lock.close()
        return True

    def __repr__(self) -> str:
        return f"DomainLock({self.domain}, {'held' if self.held else 'released'})"


def foreign_nodes(domain: int, wait_s: float = PROBE_WAIT_S) -> list[str]:
    """The ROS nodes (``/ns/name``) a throwaway node sees in ``domain`` within ``wait_s`` s, itself left out.

    Runs in a private rclpy context with ``domain_id`` set, so it neither uses nor changes
    this process's ``ROS_DOMAIN_ID``; the discovery range is this process's environment.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(domain))
    try:
        name = f"{PROBE_NODE}_{os.getpid()}"
        node = rclpy.create_node(name, context=ctx, start_parameter_services=False, enable_rosout=False)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        seen: set[str] = set()
        end = time.monotonic() + wait_s
        try:
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
                for n, ns in node.get_node_names_and_namespaces():
                    if n != name:
                        seen.add(f"{ns.rstrip('/')}/{n}")
        finally:
            executor.shutdown()
            node.destroy_node()
        return sorted(seen)
    finally:
        ctx.try_shutdown()


def candidates(start: int | None = None) -> list[int]:
    """Every id of :data:`DOMAIN_MIN` … :data:`DOMAIN_MAX`, beginning at ``start`` (default: from the PID)."""
    span = DOMAIN_MAX - DOMAIN_MIN + 1
    first = (os.getpid() if start is None else int(start) - DOMAIN_MIN) % span
    return [DOMAIN_MIN + (first + i) % span for i in range(span)]


def reserve(ids: Iterable[int] | None = None, *, probe: bool = True, wait_s: float = PROBE_WAIT_S,
            log: Callable[[str], None] | None = None) -> DomainLock:
    """Lock the first of ``ids`` (default :func:`candidates`) no process of ours holds and (``probe``) no node uses.

    A domain that shows foreign nodes stays locked by this process until the end (so it is
    not probed again by us) and is reported through ``log``.  ``RuntimeError`` (one line)
    when none is free.
    """
    passed: list[DomainLock] = []
    try:
        for domain in (candidates() if ids is None else ids):
            lock = DomainLock.try_take(domain)
            if lock is None:
                continue
            others = foreign_nodes(domain, wait_s) if probe else []
            if not others:
                return lock
            passed.append(lock)
            if log is not None:
                shown = ", ".join(others[:4]) + (f" and {len(others) - 4} more" if len(others) > 4 else "")
                log(f"ROS_DOMAIN_ID={domain} is in use by nodes that are not ours ({shown}): passed over")
        raise RuntimeError(f"no free ROS domain: every id of {DOMAIN_MIN}-{DOMAIN_MAX} is reserved on this machine "
                           "or in use by other nodes")
    finally:
        # A passed-over domain is released only at exit: keep its lock so we do not try it again.
        _PASSED.extend(passed)


#: Locks of domains found in use by foreign nodes (held until the process ends).
_PASSED: list[DomainLock] = []
