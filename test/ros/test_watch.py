"""``sutton-rl watch`` in-process: a Foxglove WebSocket client (``foxglove.sdk.v1``) decodes what the
node serves while a pair learns and beside a finished sweep; a viewer that joins after 150 trials
gets all 150; the layout's panels name topics and message paths a recording of the same pair holds;
without the Foxglove SDK the program refuses in one line."""

from __future__ import annotations

import json
import sys
import time

import numpy as np
import pytest

pytestmark = pytest.mark.requires_ros

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402

from sutton_rl import contract  # noqa: E402

SEED, TRIALS, EVERY, MAX_STEPS = 7, 150, 50, 20


def _params(**kw) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in kw.items()]


def test_without_the_foxglove_sdk_watch_refuses_in_one_line(monkeypatch, capsys):
    """The import made to fail (as where the extra is not installed): one line naming the pip command."""
    from sutton_rl.apps.cli import main as cli_main

    monkeypatch.setitem(sys.modules, "foxglove", None)  # `import foxglove` raises ImportError
    assert cli_main(["watch"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and 'pip install "sutton_rl[watch]"' in err and err.startswith("sutton-rl watch: ")


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A sweep run into a folder, then a pair learning with a recorder and a watch node in one private
    context, an early client (connected before the pair starts) and a late one (after its last trial)."""
    pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install 'sutton_rl[watch]')")
    pytest.importorskip("websockets", reason="websockets is not installed (requirements-dev.txt)")
    from foxglove_client import FoxgloveClient
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray
    from tiny_sweep import run_tiny_sweep

    from sutton_rl.results.value import decode_learning_curve
    from sutton_rl.ros.learner import LearnerNode
    from sutton_rl.ros.plant import PlantNode
    from sutton_rl.ros.recorder import RecorderNode
    from sutton_rl.ros.watch import WatchNode

    tmp = tmp_path_factory.mktemp("watch")
    sweep = run_tiny_sweep(tmp)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    weights: list[bytes] = []
    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    clients = []
    try:
        ex = EventsExecutor(context=ctx)
        rex = SingleThreadedExecutor(context=ctx)  # the recorder's callbacks take the message info
        obs = rclpy.create_node("observer", context=ctx)
        obs.create_subscription(Float64MultiArray, "weights", weights.append, deep, raw=True)
        watch = WatchNode(context=ctx, parameter_overrides=_params(port=0, namespaces=["/"], sweep=str(sweep)))
        rec = RecorderNode(context=ctx, parameter_overrides=_params(directory=str(tmp / "rec"), label="watch"))
        rex.add_node(rec)
        nodes = [obs, watch, PlantNode(context=ctx, parameter_overrides=_params(task="mountain_car", seed=SEED))]
        for n in nodes:
            ex.add_node(n)

        def spin() -> None:
            ex.spin_once(timeout_sec=0.01)
            rex.spin_once(timeout_sec=0.0)

        early = FoxgloveClient(watch.port)
        clients.append(early)
        pair = {"/trial_summary", "/learning_curve", "/value_image", "/value_image_scaled"}
        early.wait(lambda: early.topics() >= pair | {"/sweep_table", "/sweep_progress"}, spin, 10, "the channels")
        end = time.monotonic() + 10
        while rec.count_publishers("/state") < 1 and time.monotonic() < end:
            spin()
        time.sleep(0.2)  # the early client's subscriptions reach the server
        for _ in range(10):
            spin()
        learner = LearnerNode(context=ctx, parameter_overrides=_params(
            seed=SEED, trials=TRIALS, max_steps=MAX_STEPS, snapshot_every=EVERY))
        nodes.append(learner)
        ex.add_node(learner)

        def curve_rows(client) -> int:
            got = client.got("/learning_curve")
            return decode_learning_curve(got[-1]).shape[0] if got else 0

        early.wait(lambda: learner.runs_done and curve_rows(early) == TRIALS and len(weights) >= TRIALS // EVERY
                   and len(early.got("/trial_summary")) >= TRIALS and early.got("/value_image")
                   and early.got("/value_image_scaled"),
                   spin, 180, f"{TRIALS} trials at the early client")
        late = FoxgloveClient(watch.port)
        clients.append(late)
        late.wait(lambda: curve_rows(late) == TRIALS and late.got("/value_image") and late.got("/value_image_scaled")
                  and late.got("/sweep_table")
                  and late.got("/sweep_progress"), spin, 20, "the late client's curve, image and sweep")
        end = time.monotonic() + 1.0  # the recorder's queue drains
        while time.monotonic() < end:
            spin()
        config = learner.config
        path = rec.recording.paths[0]
        rec.close()
        rex.remove_node(rec)
        rec.destroy_node()
        for c in clients:
            c.close()
        for n in nodes:
            ex.remove_node(n)
            n.destroy_node()
        ex.shutdown()
        rex.shutdown()
    finally:
        for c in clients:
            c.close()
        rclpy.shutdown(context=ctx)
    return {"early": early, "late": late, "weights": weights, "config": config, "recording": path, "sweep": sweep}


@pytest.mark.slow  # the module's learning pair and watch: ~9 s
def test_the_server_offers_nothing_to_act_on_and_the_recordings_schemas(served):
    from sutton_rl.mcap.metadata import message_definition

    for client in (served["early"], served["late"]):
        assert client.server_info["capabilities"] == []
        for ch in client.channels.values():
            name = {"/value_image": contract.IMAGE, "/value_image_scaled": contract.IMAGE,
                    "/sweep_table": contract.STRING}.get(
                ch["topic"], contract.FLOAT64_MULTI_ARRAY)
            assert (ch["encoding"], ch["schemaEncoding"], ch["schemaName"]) == ("cdr", "ros2msg", name)
            assert ch["schema"] == message_definition(name)  # the text the recorder writes


@pytest.mark.slow  # the module's learning pair and watch: ~9 s
def test_the_curve_is_the_learners_trial_summaries_and_the_runners(served):
    from sutton_rl.results.value import decode_learning_curve
    from sutton_rl.runner import run

    early = served["early"]
    summaries = np.stack([contract.decode_multiarray(m)[2] for m in early.got("/trial_summary")])
    curve = decode_learning_curve(early.got("/learning_curve")[-1])
    np.testing.assert_array_equal(curve, summaries)
    assert curve[:, 1].tolist() == list(range(TRIALS))
    cfg = served["config"]
    res = run(cfg.task, cfg.agent, TRIALS, [SEED])
    assert curve[:, 2].astype(int).tolist() == res.steps[0].tolist()
    for m in early.got("/learning_curve"):  # each message is the curve so far
        c = decode_learning_curve(m)
        np.testing.assert_array_equal(c, curve[: len(c)])


@pytest.mark.slow  # the module's learning pair and watch: ~9 s
def test_the_value_image_is_the_value_function_of_the_weights_float_for_float(served):
    from sutton_rl.results.value import cost_grid, scaled_image, value_image

    cfg = served["config"]
    offline = []
    for raw in served["weights"]:
        dims, off, data = contract.decode_multiarray(raw)
        offline.append(value_image(cost_grid(np.array(data[off:]).reshape(dims[0][1], dims[1][1]),
                                             cfg.agent, cfg.task.name)))
    images = [contract.decode_image(m) for m in served["early"].got("/value_image")]
    assert images and all((i.height, i.width, i.encoding) == (50, 50, "32FC1") for i in images)
    for img in images:  # each one a snapshot's, in order; the last the final weights'
        assert any(np.array_equal(img.floats(), want) for want in offline)
    np.testing.assert_array_equal(images[-1].floats(), offline[-1])
    assert len(offline) == TRIALS // EVERY
    scaled = [contract.decode_image(m) for m in served["early"].got("/value_image_scaled")]
    assert scaled and all((i.height, i.width, i.encoding) == (50, 50, "16UC1") for i in scaled)
    for img in scaled:
        assert any(np.array_equal(img.pixels(), scaled_image(want)) for want in offline)
    np.testing.assert_array_equal(scaled[-1].pixels(), scaled_image(offline[-1]))


@pytest.mark.slow  # the module's learning pair and watch: ~9 s
def test_a_viewer_that_joins_after_150_trials_gets_all_150(served):
    from sutton_rl.results.value import decode_learning_curve

    late, early = served["late"], served["early"]
    np.testing.assert_array_equal(decode_learning_curve(late.got("/learning_curve")[-1]),
                                  decode_learning_curve(early.got("/learning_curve")[-1]))
    assert decode_learning_curve(late.got("/learning_curve")[-1]).shape == (TRIALS, 8)
    assert late.got("/value_image")[-1] == early.got("/value_image")[-1]
    assert late.got("/value_image_scaled")[-1] == early.got("/value_image_scaled")[-1]


@pytest.mark.slow  # the module's learning pair and watch: ~9 s
def test_the_sweep_table_is_the_journal(served):
    from sutton_rl.results.sweep_view import decode_table, sweep_table

    table = decode_table(served["late"].got("/sweep_table")[-1])
    want = json.loads(sweep_table(served["sweep"]).to_json())  # the journal, read again
    assert table == want and len(table["cells"]) == 4
    results = json.loads((served["sweep"] / "results.json").read_text())
    assert [(c["lambda"], c["alpha"], c["mean"], c["runs_done"]) for c in table["cells"]] == \
        [(c["lam"], c["alpha"], c["mean"], c["runs"]) for c in results["cells"]]
    _, _, progress = contract.decode_multiarray(served["late"].got("/sweep_progress")[-1])
    assert progress[:2].tolist() == [8, 8] and progress[3] == 0.0


@pytest.mark.slow  # the module's learning pair and watch: ~9 s
def test_each_layout_panel_names_a_topic_and_path_of_the_recording(served):
    from recordings import _read_all

    from sutton_rl.results.layout import panel_sources, path_topic, path_value, recording_layout

    doc = recording_layout([served["recording"]])
    sources = panel_sources(doc)
    assert len(doc["configById"]) == 4 and sources
    _, _, _, msgs = _read_all(served["recording"])
    last = {t: d for t, _, _, _, d in msgs}
    for pid, src in sources:
        topic = path_topic(src, last)
        assert topic is not None, f"{pid}: {src} names no topic of the recording"
        value = path_value(last[topic], src, topic)  # AttributeError: the path names no field
        assert value is not None, f"{pid}: {src}"


def test_discovery_follows_a_pair_that_appears(tmp_path):
    pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install 'sutton_rl[watch]')")
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    from sutton_rl.ros.qos import topic_profile
    from sutton_rl.ros.watch import WatchNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        ex = SingleThreadedExecutor(context=ctx)
        watch = WatchNode(context=ctx, parameter_overrides=_params(port=0))
        other = rclpy.create_node("fake_learner", namespace="/pair9", context=ctx)
        other.create_publisher(Float64MultiArray, "trial_summary", topic_profile(contract.TRIAL_SUMMARY))
        ex.add_node(watch)
        end = time.monotonic() + 10
        while "/pair9" not in watch.pairs:
            assert time.monotonic() < end, watch.pairs
            ex.spin_once(timeout_sec=0.05)
        assert {"/pair9/trial_summary", "/pair9/value_image", "/pair9/value_image_scaled",
                "/pair9/learning_curve"} <= set(watch.relays)
        assert not any(t.endswith(("/state", "/action")) for t in watch.relays)  # step channels opt-in
        watch.destroy_node()
        other.destroy_node()
        ex.shutdown()
    finally:
        rclpy.shutdown(context=ctx)


@pytest.mark.slow  # the module's learning pair and watch: ~9 s
def test_the_panels_picture_shows_the_recordings_numbers(served, tmp_path):
    """tools/draw_layout_panels.py (RECORDING.md's picture): each panel's numbers are the pair's."""
    import importlib.util
    from pathlib import Path

    from matplotlib.image import imread

    from sutton_rl.results.value import cost_grid, decode_learning_curve, scaled_image, value_image

    path = Path(__file__).resolve().parents[2] / "tools" / "draw_layout_panels.py"
    spec = importlib.util.spec_from_file_location("draw_layout_panels", path)
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    panels = tool.panel_data(served["recording"])
    assert [d["kind"] for d in panels] == ["Plot", "Image", "RawMessages", "Table"]
    plot, image, raw, table = panels
    # What the early viewer got live, decoded by the contract's codec (not the recording's decoder).
    summaries = [contract.decode_multiarray(m)[2] for m in served["early"].got("/trial_summary")]
    assert len(summaries) == TRIALS
    np.testing.assert_array_equal(plot["x"], [s[1] for s in summaries])
    np.testing.assert_array_equal(plot["y"], [s[2] for s in summaries])
    np.testing.assert_array_equal(table["data"], summaries[-1])
    curve = decode_learning_curve(served["early"].got("/learning_curve")[-1])
    np.testing.assert_array_equal(raw["data"], np.asarray(curve, dtype=float).ravel())
    cfg = served["config"]
    dims, off, data = contract.decode_multiarray(served["weights"][-1])
    want = value_image(cost_grid(np.array(data[off:]).reshape(dims[0][1], dims[1][1]), cfg.agent, cfg.task.name))
    # The panel's image is value_image_scaled, colour-mapped over 0-65535; beside it value_image's numbers:
    # both the final weights', computed offline, row 0 on top.
    assert (image["source"], image["encoding"]) == ("/value_image_scaled", "16UC1")
    assert image["colours"] == {"colorMode": "colormap", "colorMap": "turbo", "minValue": 0, "maxValue": 65535}
    np.testing.assert_array_equal(image["image"], scaled_image(want))
    np.testing.assert_array_equal(image["floats"], want)
    grey = tool.foxglove_grey(np.array([[-1.0, 0.0, 0.5], [1.0, 63.5, np.nan]], dtype=np.float32))
    assert grey.tolist() == [[0, 0, 128], [255, 255, 0]]  # Foxglove's 32FC1: value x 255, clamped
    png = imread(tool.draw(served["recording"], tmp_path / "panels.png"))
    assert png.shape[0] > 500 and png.shape[1] > 700 and png[..., :3].std() > 0.05
