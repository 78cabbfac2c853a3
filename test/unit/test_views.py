"""The views' codec and numbers without ROS: ``value_image`` bytes are rosbags' bytes, the image is the
offline value function row-flipped, the learning curve round-trips, malformed bytes are refused in one line."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from sutton_rl import contract
from sutton_rl.core.config import AgentConfig
from sutton_rl.results.value import (
    cost_grid,
    decode_learning_curve,
    encode_learning_curve,
    image_cost,
    learning_curve,
    value_image,
)

TS = get_typestore(Stores.ROS2_JAZZY)


@pytest.mark.parametrize("shape,frame", [((50, 50), "value"), ((3, 7), ""), ((1, 2), "abcde")])
def test_image_bytes_are_rosbags_bytes(shape, frame):
    img = np.random.default_rng(1).standard_normal(shape).astype(np.float32)
    raw = contract.encode_image(img, frame_id=frame, stamp=(12, 345))
    msg = TS.deserialize_cdr(raw, contract.IMAGE)
    assert (msg.height, msg.width, msg.encoding, msg.step, msg.is_bigendian) == (*shape, "32FC1", 4 * shape[1], 0)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (12, 345, frame)
    assert TS.serialize_cdr(msg, contract.IMAGE) == raw
    back = contract.decode_image(raw)
    np.testing.assert_array_equal(back.floats(), img)
    assert back.frame_id == frame and back.stamp == (12, 345)


@pytest.mark.parametrize("cut", [0, 3, 9, 30, -1])
def test_a_truncated_image_is_refused_in_one_line(cut):
    raw = contract.encode_image(np.ones((4, 4), np.float32))
    with pytest.raises(ValueError) as exc:
        contract.decode_image(raw[:cut])
    assert "\n" not in str(exc.value)


def _agent() -> AgentConfig:
    from sutton_rl.experiment import load_experiment, resolve_config

    return load_experiment(resolve_config("mountain_car.yaml")).agent


def test_value_image_is_the_cost_grid_with_row_0_at_the_top():
    agent = _agent()
    from sutton_rl.core.tiles import TileCoder

    w = np.random.default_rng(2).standard_normal((TileCoder(agent.tiles).size, 3))
    g = cost_grid(w, agent, "mountain_car", 20)
    img = value_image(g)
    assert img.dtype == np.float32 and img.shape == (20, 20)
    np.testing.assert_array_equal(img[0], g.cost[-1].astype(np.float32))  # the top row: the highest velocity
    np.testing.assert_array_equal(image_cost(img), g.cost.astype(np.float32))
    # The cost is -max_a Q: at one grid point, by hand from the tiles.
    coder = TileCoder(agent.tiles)
    s = np.array([g.xs[3], g.ys[5]])
    q = w[coder.tiles_batch(s[None])[0]].sum(axis=0)
    assert g.cost[5, 3] == pytest.approx(-q.max(), abs=1e-12)
    with pytest.raises(ValueError, match="grid"):
        cost_grid(w, agent, "mountain_car", 1)
    with pytest.raises(ValueError, match="entries per action"):
        cost_grid(w[1:], agent, "mountain_car")


def test_learning_curve_round_trips_through_rosbags():
    rows = [np.array([0, k, 10 + k, -10.0 - k, 1, 0, k, 0], float) for k in range(5)]
    raw = encode_learning_curve(learning_curve(rows))
    np.testing.assert_array_equal(decode_learning_curve(raw), np.stack(rows))
    msg = TS.deserialize_cdr(raw, contract.FLOAT64_MULTI_ARRAY)
    assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == [("trial", 5, 40), ("field", 8, 8)]
    assert decode_learning_curve(encode_learning_curve(learning_curve([]))).shape == (0, 8)
    with pytest.raises(ValueError, match="learning_curve"):
        decode_learning_curve(contract.encode_multiarray(np.zeros(8)))
