"""What the learner node publishes about its runs: trial summaries and trajectories, weights, run config.

One object owns the four publishers and builds their messages from the core's records
(:mod:`sutton_rl.core.records`: the layouts of docs/TOPICS.md), so the node's run logic only
says *what* happened.  The hot path (``state``/``reward`` in, ``action`` out) stays in the node.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from sutton_rl.contract import multiarray_data
from sutton_rl.core.records import (
    summary_array,
    trajectory_data,
    trajectory_layout,
    weights_data,
    weights_layout,
)
from sutton_rl.learner import LearnerConfig, TrialRecord
from sutton_rl.ros.qos import LATCHED_QOS, TRIAL_QOS


def float64_payload(raw: bytes) -> np.ndarray:
    """The ``data`` of a serialized Float64MultiArray (the contract's fast path)."""
    return multiarray_data(raw)


def set_layout(msg: Float64MultiArray, layout: Any) -> None:
    """Give ``msg`` the dims and data offset of a :mod:`sutton_rl.core.records` layout."""
    msg.layout.dim = [MultiArrayDimension(label=lab, size=size, stride=stride) for lab, size, stride in layout.dims]
    msg.layout.data_offset = layout.data_offset


class RunOutputs:
    """The publishers of ``trial_summary``, ``trial_trajectory``, ``weights`` and ``run_config``."""

    def __init__(self, node: Node) -> None:
        self.summary = node.create_publisher(Float64MultiArray, "trial_summary", TRIAL_QOS)
        self.trajectory = node.create_publisher(Float64MultiArray, "trial_trajectory", TRIAL_QOS)
        self.weights_pub = node.create_publisher(Float64MultiArray, "weights", LATCHED_QOS)
        self.config_pub = node.create_publisher(String, "run_config", LATCHED_QOS)

    def run_config(self, config: LearnerConfig) -> None:
        """The run's configuration (latched: a recorder that comes late still gets it)."""
        self.config_pub.publish(String(data=json.dumps(config.to_dict())))

    def trial(self, rec: TrialRecord, obs_dim: int) -> np.ndarray:
        """A trial's summary, then its trajectory; the summary's array."""
        summary = summary_array(rec.run, rec.trial, rec.steps, rec.ret, rec.end, rec.clamped, rec.plant_trial,
                                len(rec.overridden))
        self.summary.publish(Float64MultiArray(data=summary.tolist()))
        msg = Float64MultiArray(data=trajectory_data(rec.run, rec.trial, rec.rows, rec.overridden))
        set_layout(msg, trajectory_layout(rec.rows.shape[0], obs_dim, len(rec.overridden)))
        self.trajectory.publish(msg)
        return summary

    def weights(self, run: int, trials_done: int, w: np.ndarray) -> None:
        """The weights after ``trials_done`` trials of run ``run`` (latched)."""
        msg = Float64MultiArray(data=weights_data(run, trials_done, w))
        set_layout(msg, weights_layout(w.shape[0], w.shape[1]))
        self.weights_pub.publish(msg)

    def flush(self, others: Sequence[Any], timeout_s: float) -> None:
        """Wait until subscribers acknowledged these and ``others`` publishers, ``timeout_s`` in all."""
        from rclpy.duration import Duration

        end = time.monotonic() + timeout_s
        for pub in (self.summary, self.trajectory, self.weights_pub, *others):
            pub.wait_for_all_acked(Duration(seconds=max(0.0, end - time.monotonic())))
