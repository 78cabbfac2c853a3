"""The learner's ``value_image`` and ``learning_curve`` in-process: equal to the runner's numbers (the
runner-equals-nodes parity for the views) and to ``analyze``'s value function; recorded by the recorder
node, and decoded from the recording by rosbags and by mcap-ros2-support to the documented shape."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytestmark = pytest.mark.requires_ros

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402
from recordings import _read_all  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from sutton_rl import contract  # noqa: E402
from sutton_rl.mcap.reader import load_log  # noqa: E402
from sutton_rl.results.curves import value_surface  # noqa: E402
from sutton_rl.results.value import (  # noqa: E402
    cost_grid,
    decode_learning_curve,
    image_cost,
    scaled_image,
    value_image,
)
from sutton_rl.runner import run  # noqa: E402

SEED, TRIALS, EVERY, MAX_STEPS = 5, 6, 2, 1000
TS = get_typestore(Stores.ROS2_JAZZY)


def _params(**kw) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in kw.items()]


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """A plant, a learner (snapshots every 2 trials) and a recorder in one private context; what they sent."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from sutton_rl.ros.learner import LearnerNode
    from sutton_rl.ros.plant import PlantNode
    from sutton_rl.ros.recorder import RecorderNode

    out = tmp_path_factory.mktemp("views")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    got: dict[str, list] = {"image": [], "scaled": [], "curve": [], "weights": []}
    # A deep reader queue: every message the latched publishers get out reaches the test.
    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
    try:
        ex = EventsExecutor(context=ctx)
        rex = SingleThreadedExecutor(context=ctx)  # the recorder's callbacks take the message info
        obs = rclpy.create_node("observer", context=ctx)
        obs.create_subscription(Image, "value_image", lambda m: got["image"].append(m), deep, raw=True)
        obs.create_subscription(Image, "value_image_scaled", lambda m: got["scaled"].append(m), deep, raw=True)
        obs.create_subscription(Float64MultiArray, "learning_curve", lambda m: got["curve"].append(m), deep, raw=True)
        obs.create_subscription(Float64MultiArray, "weights", lambda m: got["weights"].append(m), deep, raw=True)
        rec = RecorderNode(context=ctx, parameter_overrides=_params(directory=str(out), label="views"))
        rex.add_node(rec)
        nodes = [obs, PlantNode(context=ctx, parameter_overrides=_params(task="mountain_car", seed=SEED))]
        for n in nodes:
            ex.add_node(n)

        def spin() -> None:
            ex.spin_once(timeout_sec=0.01)
            rex.spin_once(timeout_sec=0.0)

        end = time.monotonic() + 10
        while rec.count_publishers("/state") < 1 and time.monotonic() < end:
            spin()
        learner = LearnerNode(context=ctx, parameter_overrides=_params(
            seed=SEED, trials=TRIALS, max_steps=MAX_STEPS, snapshot_every=EVERY))
        nodes.append(learner)
        ex.add_node(learner)
        end = time.monotonic() + 120
        want = TRIALS // EVERY  # snapshots after 2, 4 and the run's end (6)
        while not (learner.runs_done and len(got["image"]) >= want and len(got["weights"]) >= want
                   and len(got["scaled"]) >= want
                   and got["curve"] and decode_learning_curve(got["curve"][-1]).shape[0] == TRIALS):
            assert time.monotonic() < end, f"timed out: {[(k, len(v)) for k, v in got.items()]}"
            spin()
        end = time.monotonic() + 2.0  # the recorder's queue drains
        while time.monotonic() < end:
            spin()
        config = learner.config
        path = rec.recording.paths[0]
        rec.close()
        rex.remove_node(rec)
        rec.destroy_node()
        for n in nodes:
            ex.remove_node(n)
            n.destroy_node()
        ex.shutdown()
        rex.shutdown()
    finally:
        rclpy.shutdown(context=ctx)
    return got, config, path


@pytest.mark.slow  # the module's learning pair: ~6 s
def test_learning_curve_is_the_runners_trials(pair):
    got, config, _ = pair
    res = run(config.task, config.agent, TRIALS, [SEED], return_weights=True)
    curves = [decode_learning_curve(m) for m in got["curve"]]
    # The whole curve so far in each message (latched: a message may replace one not yet read).
    sizes = [c.shape[0] for c in curves]
    assert sizes == sorted(set(sizes)) and sizes[-1] == TRIALS
    last = curves[-1]
    assert last[:, 1].tolist() == list(range(TRIALS))
    assert last[:, 2].astype(int).tolist() == res.steps[0].tolist()
    assert last[:, 3].tolist() == res.returns[0].tolist()
    assert last[:, 4].astype(int).tolist() == res.ended[0].tolist()
    for c in curves:
        np.testing.assert_array_equal(c, last[:len(c)])  # each message is the curve so far


@pytest.mark.slow  # the module's learning pair: ~6 s
def test_value_image_is_the_value_function_of_each_snapshot(pair):
    got, config, _ = pair
    res = run(config.task, config.agent, TRIALS, [SEED], return_weights=True)
    assert len(got["image"]) == len(got["scaled"]) == len(got["weights"]) == TRIALS // EVERY
    for raw_img, raw_scaled, raw_w in zip(got["image"], got["scaled"], got["weights"]):
        img, scaled = contract.decode_image(raw_img), contract.decode_image(raw_scaled)
        assert (img.height, img.width, img.encoding, img.step) == (50, 50, "32FC1", 200)
        assert (scaled.height, scaled.width, scaled.encoding, scaled.step) == (50, 50, "16UC1", 100)
        assert (scaled.stamp, scaled.frame_id) == (img.stamp, img.frame_id)  # the same snapshot's
        dims, off, data = contract.decode_multiarray(raw_w)
        w = np.array(data[off:]).reshape(dims[0][1], dims[1][1])
        want = value_image(cost_grid(w, config.agent, config.task.name))
        np.testing.assert_array_equal(img.floats(), want)
        np.testing.assert_array_equal(scaled.pixels(), scaled_image(want))
        assert scaled.pixels().min() == 0 and scaled.pixels().max() == contract.SCALED_MAX
    # ... and the last is the runner's weights' (the parity of the nodes and the runner).
    final = value_image(cost_grid(res.weights[0].reshape(-1, 3), config.agent, config.task.name))
    np.testing.assert_array_equal(contract.decode_image(got["image"][-1]).floats(), final)


@pytest.mark.slow  # the module's learning pair: ~6 s
def test_the_recording_holds_the_views_and_both_decoders_read_them(pair):
    got, config, path = pair
    _, _, _, msgs = _read_all(path)  # mcap-ros2-support's decoder
    images = [(m, d) for t, _, _, m, d in msgs if t == "/value_image"]
    scaled = [(m, d) for t, _, _, m, d in msgs if t == "/value_image_scaled"]
    curves = [(m, d) for t, _, _, m, d in msgs if t == "/learning_curve"]
    # Every one, latched topics too (the recorder queues them deeper than the publisher's 1).
    assert len(images) == len(scaled) == TRIALS // EVERY and len(curves) == len(got["curve"]) == TRIALS
    for (m, d), (_, f) in zip(scaled, images):
        assert (d.height, d.width, d.encoding, d.step, d.header.frame_id) == (50, 50, "16UC1", 100, "value")
        px = np.frombuffer(bytes(d.data), dtype="<u2").reshape(50, 50)
        ros = TS.deserialize_cdr(m.data, contract.IMAGE)  # rosbags
        np.testing.assert_array_equal(np.frombuffer(ros.data.tobytes(), dtype="<u2").reshape(50, 50), px)
        assert TS.serialize_cdr(ros, contract.IMAGE) == m.data
        np.testing.assert_array_equal(px, scaled_image(np.frombuffer(bytes(f.data), dtype="<f4").reshape(50, 50)))
    log = load_log(path)
    surface = value_surface(log)  # analyze's value function from the recording's last snapshot
    for m, d in images:
        assert (d.height, d.width, d.encoding, d.step, d.header.frame_id) == (50, 50, "32FC1", 200, "value")
        mcap_px = np.frombuffer(bytes(d.data), dtype="<f4").reshape(50, 50)
        ros = TS.deserialize_cdr(m.data, contract.IMAGE)  # rosbags
        assert (ros.height, ros.width, ros.encoding) == (50, 50, "32FC1")
        np.testing.assert_array_equal(np.frombuffer(ros.data.tobytes(), dtype="<f4").reshape(50, 50), mcap_px)
        assert TS.serialize_cdr(ros, contract.IMAGE) == m.data  # the contract's bytes are rosbags' bytes
    np.testing.assert_array_equal(image_cost(mcap_px), surface.cost.astype(np.float32))
    last_curve = np.array(curves[-1][1].data).reshape(TRIALS, 8)
    assert [d.label for d in curves[-1][1].layout.dim] == list(contract.LEARNING_CURVE_LABELS)
    np.testing.assert_array_equal(last_curve, decode_learning_curve(got["curve"][-1]))
    ros = TS.deserialize_cdr(curves[-1][0].data, contract.FLOAT64_MULTI_ARRAY)
    np.testing.assert_array_equal(ros.data.reshape(TRIALS, 8), last_curve)


def test_a_long_runs_curve_is_published_at_most_every_period_and_whole_at_its_end(monkeypatch):
    """Past CURVE_EVERY_TRIAL trials, one learning_curve per CURVE_PERIOD_S (and the run's last)."""
    from types import SimpleNamespace

    from sutton_rl.ros import learner_views

    sent: list[bytes] = []
    pub = SimpleNamespace(publish=sent.append)
    node = SimpleNamespace(create_publisher=lambda *a: pub, get_logger=None, get_clock=None)
    views = learner_views.LearnerViews(node)
    clock = [100.0]
    monkeypatch.setattr(learner_views.time, "monotonic", lambda: clock[0])
    n = contract.CURVE_EVERY_TRIAL + 50

    def summary(run, k):
        return np.array([run, k, 10 + k, -10 - k, 1, 0, k, 0], dtype=float)

    for k in range(n):
        views.trial(summary(0, k))
        clock[0] += contract.CURVE_PERIOD_S / 8  # eight trials a period (exact in binary)
    # One message a trial up to CURVE_EVERY_TRIAL, then one every eight trials; not the last one yet.
    assert len(sent) == contract.CURVE_EVERY_TRIAL + 50 // 8
    assert decode_learning_curve(sent[-1]).shape[0] < n
    views.flush()
    whole = decode_learning_curve(sent[-1])
    np.testing.assert_array_equal(whole, np.stack([summary(0, k) for k in range(n)]))
    views.flush()  # nothing held back: nothing sent
    assert decode_learning_curve(sent[-1]).shape[0] == n and len(sent) == contract.CURVE_EVERY_TRIAL + 50 // 8 + 1
    views.trial(summary(1, 0))  # a new run: a new curve, sent at once
    np.testing.assert_array_equal(decode_learning_curve(sent[-1]), summary(1, 0)[None])
    with pytest.raises(ValueError, match="7 numbers"):
        views.trial(np.zeros(7))
