"""The learner's views of learning: ``value_image`` (and ``value_image_scaled``) and ``learning_curve``.

See docs/TOPICS.md.  :class:`LearnerViews` owns the three publishers; the learner node calls :meth:`LearnerViews.trial`
after each trial summary it publishes and :meth:`LearnerViews.weights` with each weight snapshot.
The numbers come from :mod:`sutton_rl.results.value` (the computation ``analyze`` draws), the
bytes from the contract's codec, published serialized: rviz, rqt, ``foxglove_bridge`` and
``sutton-rl watch`` read them as ordinary ``sensor_msgs/msg/Image`` and
``std_msgs/msg/Float64MultiArray`` messages.  All are latched (keep last 1): a late
subscriber gets the latest image and the whole curve so far.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sensor_msgs.msg import Image
from std_msgs.msg import Float64MultiArray

from sutton_rl import contract
from sutton_rl.core.config import AgentConfig
from sutton_rl.results.value import cost_grid, encode_learning_curve, learning_curve, scaled_image, value_image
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
        self._rows: list[np.ndarray] = []
        #: Images that could not be computed (a weight table that does not fit the tiles): logged, skipped.
        self.skipped = 0

    def trial(self, summary: np.ndarray) -> None:
        """After a ``trial_summary`` (its data): publish the run's whole curve so far."""
        s = np.asarray(summary, dtype=np.float64)
        run = int(s[0])
        if run != self._run:  # a new run starts its own curve
            self._run, self._rows = run, []
        self._rows.append(s.copy())
        self._curve_pub.publish(encode_learning_curve(learning_curve(self._rows)))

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
