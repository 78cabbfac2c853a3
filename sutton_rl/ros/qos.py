"""rclpy ``QoSProfile`` objects built from the contract's QoS (:mod:`sutton_rl.contract`).

The contract states each profile as plain data; this module is the only place that turns
them into rclpy objects, so every node, the recorder and the experiment manager offer and
request exactly what the contract says.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from sutton_rl import contract

_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}


def profile(q: contract.Qos) -> QoSProfile:
    """The rclpy profile of a contract :class:`~sutton_rl.contract.Qos`."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=q.depth,
        reliability=_RELIABILITY[q.reliability],
        durability=_DURABILITY[q.durability],
    )


def topic_profile(name: str) -> QoSProfile:
    """The profile of the contract topic with base name ``name`` (``KeyError`` if none)."""
    return profile(contract.TOPICS[name].qos)


#: A recorder's own queue for a latched topic (``weights``, the value images, ``learning_curve``:
#: one message a snapshot or a trial, of which the publisher keeps only the latest): every one
#: that arrives between two of the recorder's polls is recorded, not just the last.
RECORDER_LATCHED_DEPTH = contract.TRIAL_DEPTH


def recorder_profile(name: str) -> QoSProfile:
    """What a recorder subscribes ``name`` with: the contract's profile, per-step and latched topics queued deeper."""
    q = contract.TOPICS[name].qos
    depth = (contract.RECORDER_STEP_DEPTH if name in contract.STEP_TOPICS
             else RECORDER_LATCHED_DEPTH if q.durability == "transient_local" else q.depth)
    return profile(contract.Qos(q.reliability, q.durability, max(q.depth, depth), q.history))


STEP_QOS = profile(contract.STEP_QOS)
TRIAL_QOS = profile(contract.TRIAL_QOS)
LATCHED_QOS = profile(contract.LATCHED_QOS)
