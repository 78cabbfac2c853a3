"""The learner's views of learning: ``value_image`` (and ``value_image_scaled``) and ``learning_curve``.

See docs/TOPICS.md.  :class:`LearnerViews` owns the three publishers; the learner node calls
:meth:`LearnerViews.trial` after each trial summary it publishes and :meth:`LearnerViews.weights`
with each weight snapshot.
The numbers come from :mod:`sutton_rl.results.value` (the computation ``analyze`` draws), the
bytes from the contract's codec, published serialized: rviz, rqt, ``foxglove_bridge`` and
``sutton-rl watch`` read them as ordinary ``sensor_msgs/msg/Image`` and
``std_msgs/msg/Float64MultiArray`` messages.  All are latched (keep last 1): a late
subscriber gets the latest image and the whole curve so far.  The curve is kept in one growing
array (a row appended per trial) and published after every trial up to
:data:`~sutton_rl.contract.CURVE_EVERY_TRIAL` trials, then at most every
:data:`~sutton_rl.contract.CURVE_PERIOD_S` and after the run's last trial (:meth:`LearnerViews.flush`).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from sensor_msgs.msg import Image
from std_msgs.msg import Float64MultiArray

from sutton_rl import contract
from sutton_rl.core.config import AgentConfig
from sutton_rl.results.value import cost_grid, encode_learning_curve, scaled_image, value_image
from sutton_rl.ros.qos import LATCHED_QOS


class LearnerViews:
    """The ``value_image``, ``value_image_scaled`` and ``learning_curve`` publishers of one learner node."""

    def __init__(self, node: Any, grid: int = contract.VALUE_GRID) -> None:
        self._node = node
        self.grid = int(grid)
        self._image_pub = node.create_publisher(Image, contract.VALUE_IMAGE, LATCHED_QOS)
        self._scaled_pub = node.create_publisher(Image, contract.VALUE_IMAGE_SCALED, LATCHED_QOS)
        self._curve_pub = node.create_publisher(Float64MultiArray, contract.LEARNING_CURVE, LATCHED_QOS)
        self._run: int | None = None
        self._curve = np.empty((0, len(contract.SUMMARY_FIELDS)))  # rows [: self.trials] are the run's
        self.trials = 0
        self._sent_at = -float("inf")  # steady time of the last learning_curve
        self._pending = False  # a trial's row not yet published (throttled)
        #: Images that could not be computed (a weight table that does not fit the tiles): logged, skipped.
        self.skipped = 0

    def trial(self, summary: np.ndarray) -> None:
        """After a ``trial_summary`` (its data): publish the run's whole curve so far (throttled, see above)."""
        s = np.asarray(summary, dtype=np.float64)
        if s.shape != (self._curve.shape[1],):
            raise ValueError(f"a trial summary of {s.size} numbers; it has {self._curve.shape[1]}")
        run = int(s[0])
        if run != self._run:  # a new run starts its own curve
            self._run, self.trials, self._sent_at = run, 0, -float("inf")
        if self.trials == self._curve.shape[0]:  # grow by doubling: appending costs O(1) amortized
            grown = np.empty((max(64, 2 * self.trials), self._curve.shape[1]))
            grown[: self.trials] = self._curve[: self.trials]
            self._curve = grown
        self._curve[self.trials] = s
        self.trials += 1
        now = time.monotonic()
        if self.trials <= contract.CURVE_EVERY_TRIAL or now - self._sent_at >= contract.CURVE_PERIOD_S:
            self._publish_curve(now)
        else:
            self._pending = True

    def flush(self) -> None:
        """At a run's end: publish its whole curve if its last trial's was held back."""
        if self._pending:
            self._publish_curve(time.monotonic())

    def _publish_curve(self, now: float) -> None:
        self._curve_pub.publish(encode_learning_curve(self._curve[: self.trials]))
        self._sent_at, self._pending = now, False

    def weights(self, weights: np.ndarray, agent: AgentConfig, task: str) -> None:
        """With a ``weights`` snapshot (``float64[table_size, n_actions]``): publish its ``value_image``
        and then its ``value_image_scaled``.

        ``header.stamp`` is the node's clock (sim time where the node uses it), one stamp for
        both, ``frame_id`` :data:`~sutton_rl.contract.VALUE_FRAME`.
        """
        try:
            image = value_image(cost_grid(weights, agent, task, self.grid))
        except ValueError as exc:
            self.skipped += 1
            self._node.get_logger().warning(f"no value_image for this weight snapshot: {exc}")
            return
        stamp = self._node.get_clock().now().seconds_nanoseconds()
        self._image_pub.publish(contract.encode_image(image, stamp=stamp))
        self._scaled_pub.publish(contract.encode_image(scaled_image(image), stamp=stamp,
                                                       encoding=contract.SCALED_ENCODING))
