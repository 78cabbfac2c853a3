"""What a node can tell of a plant from the ROS graph: its ``state`` writers, and when to trust them.

DDS discovery is not symmetric: when this node sees a new plant's ``state`` writer, that
writer may not yet know this node's reader, and a start state sent into that gap is lost
(and with it its trial).  :class:`SettleWait` says when a plant's first reset may go out:
:data:`sutton_rl.contract.DISCOVERY_SETTLE_S` after the newest writer present was first seen,
at most :data:`MAX_SETTLES` settle times however often writers come and go.  Writers are
told apart by id (:func:`writer_ids`), so a restarted plant, or one rebuilt between runs,
waits again, while a plant that stayed is reset at once.
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import Enum
from typing import Any

from sutton_rl import contract

#: The wait for discovery to settle before a new plant's first reset ends after at most this
#: many ``DISCOVERY_SETTLE_S``, however often ``state`` writers come and go meanwhile.
MAX_SETTLES = 5


def node_known(info: Any) -> bool:
    """The graph names the node of this endpoint (discovery fills that in a moment after the endpoint)."""
    return not info.node_name.startswith("_NODE_")


def writer_ids(node: Any, topic: str) -> set[bytes]:
    """The endpoint ids (GIDs) of the publishers ``node``'s graph lists on ``topic`` (fully qualified)."""
    return {bytes(i.endpoint_gid) for i in node.get_publishers_info_by_topic(topic)}


class SettleWait:
    """When a plant's ``state`` writers are old enough to reset it (see the module docstring).

    Best effort: a node's graph can lag (a killed plant's writer stays listed until its
    lease ends).  No ROS in it: :meth:`check` is given the ids on the graph and the time.
    """

    def __init__(self) -> None:
        #: When each ``state`` writer now on the graph was first seen (empty: no plant found).
        self.writers: dict[bytes, float] = {}
        #: When the wait in progress began (``None``: none).
        self.began: float | None = None
        #: The writers of a plant a manager replaced (``replaced_writers``): not the plant to reset.
        self.stale: frozenset[bytes] = frozenset()

    def forget(self) -> None:
        """No plant is found: every writer seen so far is forgotten, and any wait."""
        self.writers.clear()
        self.began = None

    def new_run(self, replaced: frozenset[bytes]) -> None:
        """A run starts: a wait a stopped run left does not count; ``replaced`` names the old plant's
        writers (those listed now count as the old plant's too), if a manager replaced it."""
        self.began = None
        self.stale = frozenset(self.writers) | replaced if replaced else frozenset()

    def check(self, ids: Iterable[bytes], now: float) -> tuple[bool, float, str | None]:
        """``(settled, look again at, the line to log as a wait begins or None)`` for the ``ids`` on
        the graph at ``now``."""
        ids = set(ids)
        self.writers = {w: self.writers.get(w, now) for w in ids}
        began = self.began if self.began is not None else now
        give_up = began + MAX_SETTLES * contract.DISCOVERY_SETTLE_S
        # A plant its manager replaced is not there until this node's graph shows a writer
        # the old plant did not have: the old one may still be listed here (our graph lags).
        unseen = bool(self.stale) and ids <= self.stale
        newest = max(self.writers.values(), default=began)
        ready_at = give_up if unseen else min(newest + contract.DISCOVERY_SETTLE_S, give_up)
        if now >= ready_at:
            self.began = None
            self.stale = frozenset()
            return True, now, None
        line = None
        if self.began is None:
            self.began = now
            line = ("plant replaced: first reset once its new state writer is seen and discovery has settled"
                    if unseen else f"plant found: first reset in {ready_at - now:.1f} s, once discovery has "
                                   "settled (its writers may not know this node's readers yet)")
        # While the new plant is unseen, look again at the watchdog's pace.
        return False, (now if unseen else ready_at), line


#: How long a learner waits for another learner listed in its namespace to leave before it
#: refuses its run: a learner killed without a word stays on the graph until its DDS
#: participant's lease ends (Fast DDS: 20 s; 19.8 s measured here after a SIGKILL).
OTHER_LEARNER_WAIT_S = 25.0
#: The service that makes a node a learner (relative: the pair's namespace).
LEARNER_SERVICE = "start_run"


def other_learners(node: Any) -> list[str]:
    """The other nodes of ``node``'s namespace that serve ``start_run`` there (full names, sorted).

    A node with ``node``'s own name and namespace listed once more counts too (its services
    cannot be told from ``node``'s own): two ``ros2 run sutton_rl learner`` in one namespace.
    """
    ns = node.get_namespace()
    me = node.get_name()
    service = node.resolve_service_name(LEARNER_SERVICE)
    found: list[str] = []
    mine = 0
    for name, namespace in node.get_node_names_and_namespaces():
        if namespace != ns:
            continue
        full = f"{ns.rstrip('/')}/{name}"
        if name == me:
            mine += 1
            if mine == 2:
                found.append(f"{full} (a second node of this name)")
            continue
        try:
            served = node.get_service_names_and_types_by_node(name, namespace)
        except Exception:  # noqa: BLE001 - it left the graph between the two calls
            continue
        if any(s == service for s, _ in served):
            found.append(full)
    return sorted(found)


class Verdict(Enum):
    """What :meth:`OtherLearners.check` says of a run about to begin."""

    ALONE = "alone"  # no other learner here: the run goes on
    WAIT = "wait"  # another one is listed: look again soon
    REFUSE = "refuse"  # it stayed past OTHER_LEARNER_WAIT_S: the run is refused


class OtherLearners:
    """The wait for other learners of a namespace to leave before a run's first reset (one run's).

    A learner killed without a word stays on the graph of the nodes that knew it until its DDS
    lease ends, so one listed is waited for up to :data:`OTHER_LEARNER_WAIT_S`.  No ROS in it.
    """

    def __init__(self) -> None:
        self.since: float | None = None  # since when others are listed

    def check(self, others: list[str], now: float, namespace: str, run: int) -> tuple[Verdict, str | None]:
        """The verdict for the learners ``others`` listed at ``now``, and the line to log (or None)."""
        if not others:
            line = "the other learner left this namespace: the run goes on" if self.since is not None else None
            self.since = None
            return Verdict.ALONE, line
        names = ", ".join(others)
        if self.since is None:
            self.since = now
            return Verdict.WAIT, (f"another learner serves start_run in {namespace}: {names}; waiting up to "
                                  f"{OTHER_LEARNER_WAIT_S:g} s for it to leave (a killed one stays listed until "
                                  "its DDS lease ends)")
        if now - self.since < OTHER_LEARNER_WAIT_S:
            return Verdict.WAIT, None
        self.since = None
        return Verdict.REFUSE, (f"run {run} refused: another learner serves start_run in {namespace}: {names} "
                                "(both would reset and step one plant); stop it, run this one in another namespace "
                                "(-r __ns:=/other), or set allow_other_learners:=true")
