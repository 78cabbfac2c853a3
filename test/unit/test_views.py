"""The views' codec and numbers without ROS: ``value_image`` bytes are rosbags' bytes, the image is the
offline value function row-flipped, ``value_image_scaled`` spans 0-65535 over its finite range, the
learning curve round-trips, malformed bytes are refused in one line."""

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
    scaled_image,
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


@pytest.mark.parametrize("shape", [(50, 50), (3, 7)])
def test_a_16UC1_image_is_rosbags_bytes(shape):
    img = np.random.default_rng(3).integers(0, 65536, size=shape).astype(np.uint16)
    raw = contract.encode_image(img, stamp=(1, 2), encoding=contract.SCALED_ENCODING)
    msg = TS.deserialize_cdr(raw, contract.IMAGE)
    assert (msg.height, msg.width, msg.encoding, msg.step, msg.is_bigendian) == (*shape, "16UC1", 2 * shape[1], 0)
    assert TS.serialize_cdr(msg, contract.IMAGE) == raw
    np.testing.assert_array_equal(np.frombuffer(msg.data.tobytes(), dtype="<u2").reshape(shape), img)
    back = contract.decode_image(raw)
    np.testing.assert_array_equal(back.pixels(), img)
    with pytest.raises(ValueError, match="expected 32FC1"):
        back.floats()
    with pytest.raises(ValueError, match="for encoding 'mono8'"):
        contract.encode_image(img, encoding="mono8")
    # Floats are not cast to 16 bits (0.2 and 0.9 would be 0, 70000 would wrap): refused.
    with pytest.raises(ValueError, match="an image of float32 for encoding '16UC1'"):
        contract.encode_image(np.full((2, 2), 0.9, np.float32), encoding=contract.SCALED_ENCODING)
    with pytest.raises(ValueError, match="of int64"):
        contract.encode_image(np.array([[70000]]), encoding=contract.SCALED_ENCODING)


def test_the_scaled_image_spans_its_finite_range():
    img = np.array([[2.0, 4.0], [3.0, 2.5]], dtype=np.float32)
    got = scaled_image(img)
    assert got.dtype == np.uint16
    assert got.tolist() == [[0, 65535], [round(65535 / 2), round(65535 / 4)]]
    # The same shape whatever the costs' scale and offset: per image.
    np.testing.assert_array_equal(scaled_image(img * 1000 - 7), got)
    # Not finite (a diverged run's): -inf at the bottom, +inf and NaN at the top; the rest scaled without them.
    odd = np.array([[np.nan, 1.0], [np.inf, 3.0], [-np.inf, 2.0]], dtype=np.float32)
    assert scaled_image(odd).tolist() == [[65535, 0], [65535, 65535], [0, round(65535 / 2)]]
    assert scaled_image(np.full((2, 2), np.nan)).tolist() == [[65535] * 2] * 2
    assert scaled_image(np.full((2, 3), 7.5, np.float32)).tolist() == [[0] * 3] * 2  # flat: all 0
    # Costs near the float64 limits of opposite signs (their difference overflows): still 0 and 65535.
    big = np.array([[-1.7e308, 1.7e308, 0.0]])
    assert scaled_image(big).tolist() == [[0, 65535, round(65535 / 2)]]
    # Monotone: a higher cost is never a lower pixel.
    r = np.random.default_rng(4).standard_normal((40, 40)).astype(np.float32)
    order = np.argsort(r, axis=None)
    assert (np.diff(scaled_image(r).ravel()[order].astype(int)) >= 0).all()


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
    raw = encode_learning_curve(np.stack(rows))
    np.testing.assert_array_equal(decode_learning_curve(raw), np.stack(rows))
    msg = TS.deserialize_cdr(raw, contract.FLOAT64_MULTI_ARRAY)
    assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == [("trial", 5, 40), ("field", 8, 8)]
    assert decode_learning_curve(encode_learning_curve(np.zeros((0, 8)))).shape == (0, 8)
    with pytest.raises(ValueError, match="learning_curve"):
        decode_learning_curve(contract.encode_multiarray(np.zeros(8)))
