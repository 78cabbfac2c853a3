"""The recorder node: raw messages to MCAP with the contract's QoS, a late start (the trial topics' history and
the trials it never got), contract versions, its topic entries, closing the file on SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from recordings import _read_all, _rows  # noqa: E402
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from sutton_rl import contract
from sutton_rl.contract import FLOAT64_MULTI_ARRAY
from sutton_rl.core import records
from sutton_rl.core.config import ConfigError
from sutton_rl.mcap.metadata import FORMAT
from sutton_rl.mcap.reader import load_log
from sutton_rl.mcap.recording import RecordingConfig

ROOT = Path(__file__).resolve().parents[2]
TS = get_typestore(Stores.ROS2_JAZZY)
F64 = TS.types[FLOAT64_MULTI_ARRAY]
LAYOUT = TS.types["std_msgs/msg/MultiArrayLayout"]
DIM = TS.types["std_msgs/msg/MultiArrayDimension"]

VERSION = {contract.VERSION_KEY: contract.CONTRACT_VERSION}


def _pack(data: np.ndarray, layout: records.ArrayLayout | None = None) -> bytes:
    return contract.encode_multiarray(data, *((layout.dims, layout.data_offset) if layout else ()))


# ----------------------------------------------------------------------------- the recorder node


@pytest.mark.requires_ros
def test_contract_codec_agrees_with_rclpy_serialization():
    """Same length and message as rclpy's bytes (fastcdr leaves padding bytes uninitialised)."""
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    rows = _rows(np.random.default_rng(5), 9)
    lay = records.trajectory_layout(10, 2)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=lab, size=size, stride=stride) for lab, size, stride in lay.dims]
    msg.layout.data_offset = lay.data_offset
    msg.data = records.trajectory_data(0, 1, rows).tolist()
    mine = _pack(records.trajectory_data(0, 1, rows), lay)
    assert len(mine) == len(serialize_message(msg))
    assert deserialize_message(mine, Float64MultiArray) == msg
    # ... and the contract's decoder reads rclpy's bytes.
    dims, off, data = contract.decode_multiarray(serialize_message(msg))
    assert dims == lay.dims and off == lay.data_offset and data.tolist() == msg.data.tolist()
    # An empty array: rosbags' 16 bytes; fastcdr pads 4 more before the (empty) doubles.
    assert deserialize_message(_pack(np.zeros(0)), Float64MultiArray) == Float64MultiArray()


@pytest.mark.requires_ros
def test_recorder_node_records_raw_messages(tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from std_msgs.msg import Float64MultiArray, Int64MultiArray, String

    from sutton_rl.ros.qos import topic_profile
    from sutton_rl.ros.recorder import RecorderNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = RecorderNode(context=ctx, namespace="/pair7", parameter_overrides=[
            Parameter("directory", value=str(tmp_path)), Parameter("label", value="graph-test"),
            Parameter("topics", value=["state", "action", "trial_summary", "trial_trajectory", "weights",
                                       "ext_pose:geometry_msgs/msg/Pose2D"])])
        pub_node = rclpy.create_node("plant_stub", namespace="/pair7", context=ctx)
        # What the plant and learner offer (the contract's QoS).
        state = pub_node.create_publisher(Float64MultiArray, "state", topic_profile("state"))
        action = pub_node.create_publisher(Int64MultiArray, "action", topic_profile("action"))
        summary = pub_node.create_publisher(Float64MultiArray, "trial_summary", topic_profile("trial_summary"))
        traj = pub_node.create_publisher(Float64MultiArray, "trial_trajectory", topic_profile("trial_trajectory"))
        run_cfg = pub_node.create_publisher(String, "run_config", topic_profile("run_config"))
        from geometry_msgs.msg import Pose2D
        from rclpy.qos import ReliabilityPolicy

        # An external plant's topic, best effort: found by discovery, read with matching QoS.
        pose = pub_node.create_publisher(Pose2D, "ext_pose", QoSProfile(
            depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        ex.add_node(pub_node)
        deadline = time.monotonic() + 10
        while (node.count_publishers("/pair7/trial_trajectory") < 1 or state.get_subscription_count() < 1
               or pose.get_subscription_count() < 1):
            ex.spin_once(timeout_sec=0.05)
            assert time.monotonic() < deadline, "the recorder did not subscribe"
        # What the learner node publishes at a run start (its LearnerConfig.to_dict()).
        run_cfg.publish(String(data=json.dumps({"task": "mountain_car", "max_steps": 500, "agent": {"alpha": 0.5},
                                                "trials": 20, "seed": 9, "run": 0, "evaluate": False, **VERSION})))
        for step in range(5):
            state.publish(Float64MultiArray(data=[0.0, float(step), 0.0, 1.0, -0.5, 0.01]))
            action.publish(Int64MultiArray(data=[0, step, 2]))
        pose.publish(Pose2D(x=1.0, y=2.0, theta=3.0))
        summary.publish(Float64MultiArray(data=records.summary_array(0, 0, 5, -5.0, 1).tolist()))
        traj.publish(Float64MultiArray(data=[0.0, 0.0, 1.0, 2.0, -1.0, 0.0]))
        deadline = time.monotonic() + 10
        while node.recording.messages_written < 13 or not node.run_records:
            ex.spin_once(timeout_sec=0.05)
            assert time.monotonic() < deadline, f"recorded {node.recording.messages_written} of 13"
        path = node.recording.paths[0]
        node.close()
        ex.shutdown()
        pub_node.destroy_node()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    _, summary_rec, meta, msgs = _read_all(path)
    topics = [t for t, *_ in msgs]
    assert topics.count("/pair7/state") == 5 and topics.count("/pair7/action") == 5
    assert topics.count("/pair7/trial_summary") == 1 and topics.count("/pair7/trial_trajectory") == 1
    (pose_msg,) = [d for t, _, _, _, d in msgs if t == "/pair7/ext_pose"]
    assert pose_msg.theta == 3.0
    (head,) = meta["sutton_rl"]  # completed by the first run_config
    assert head["mode"] == "graph" and head["label"] == "graph-test" and head["format"] == FORMAT
    assert head["task"] == "mountain_car" and json.loads(head["agent"]) == {"alpha": 0.5}
    assert head[contract.VERSION_KEY] == str(contract.CONTRACT_VERSION)
    run0, last = meta["sutton_rl.run"]  # at the run's start, and at close with the trials it never got
    assert run0["run"] == "0" and run0["task"] == "mountain_car" and json.loads(run0["agent"]) == {"alpha": 0.5}
    assert json.loads(run0["task_config"]) == {"name": "mountain_car", "max_steps": 500, "plant": {}}
    assert run0["trials"] == "20" and run0["seed"] == "9" and run0["format"] == FORMAT
    assert run0[contract.VERSION_KEY] == str(contract.CONTRACT_VERSION) and "missing_trials" not in run0
    # The trial's summary says 5 steps: 6 states (0-5), 5 rewards, 5 actions implied; states 0-4
    # and actions 0-4 were published (no reward, no state 5): counted per trial, and in total.
    steps = json.loads(last.pop(contract.STEP_COUNTS_KEY))
    assert steps == {"columns": list(contract.STEP_COUNT_COLUMNS), "rows": [[0, 0, 5, 6, 0, 5, 5, 5]]}
    assert last.pop(contract.STEP_RECORDED_KEY) == "10" and last.pop(contract.STEP_IMPLIED_KEY) == "16"
    assert last == {**run0, "trials_received": "1", "missing_trials": "1-19"}
    states = [(m, d) for t, _, _, m, d in msgs if t == "/pair7/state"]
    assert [list(d.data)[1] for _, d in states] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert all(m.publish_time <= m.log_time for m, _ in states)
    ch = {c.topic: c for c in summary_rec.channels.values()}
    # The publisher's offered profile as discovery reports it (history and depth are not
    # part of DDS discovery: rosbag2 stores them as unknown / 0 too).
    (offered,) = parse_qos(ch["/pair7/state"].metadata["offered_qos_profiles"])
    assert offered.reliability.name == "RELIABLE" and offered.durability.name == "VOLATILE"
    (offered,) = parse_qos(ch["/pair7/trial_summary"].metadata["offered_qos_profiles"])
    assert offered.reliability.name == "RELIABLE" and offered.durability.name == "TRANSIENT_LOCAL"
    assert parse_qos(ch["/pair7/ext_pose"].metadata["offered_qos_profiles"])[0].reliability.name == "BEST_EFFORT"


def _run_pair_stub(ctx, namespace: str, run_config: dict, trials: range):
    """A node offering what the learner offers, that has published ``run_config`` and the trials' messages."""
    import rclpy
    from std_msgs.msg import Float64MultiArray, String

    from sutton_rl.ros.qos import topic_profile

    node = rclpy.create_node("learner_stub", namespace=namespace, context=ctx)
    pubs = {t: node.create_publisher(Float64MultiArray, t, topic_profile(t))
            for t in (contract.TRIAL_SUMMARY, contract.TRIAL_TRAJECTORY)}
    cfg = node.create_publisher(String, contract.RUN_CONFIG, topic_profile(contract.RUN_CONFIG))
    cfg.publish(String(data=json.dumps(run_config)))
    run = run_config["run"]
    for k in trials:
        rows = _rows(np.random.default_rng(k), 3)
        pubs[contract.TRIAL_TRAJECTORY].publish(Float64MultiArray(data=records.trajectory_data(run, k, rows).tolist()))
        pubs[contract.TRIAL_SUMMARY].publish(Float64MultiArray(data=records.summary_array(run, k, 3, -3.0, 1).tolist()))
    return node


def _record_late(tmp_path, namespace: str, run_config: dict, trials: range, expect: int):
    """Start a recorder after ``trials`` were published; close it once it has ``expect`` summaries.

    Returns the file and the runs the recorder said it holds whole ("run R: all N trials recorded").
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from sutton_rl.ros.recorder import RecorderNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        stub = _run_pair_stub(ctx, namespace, run_config, trials)
        rec = RecorderNode(context=ctx, namespace=namespace, parameter_overrides=[
            Parameter("directory", value=str(tmp_path)), Parameter("label", value="late"),
            Parameter("topics", value=[contract.TRIAL_SUMMARY, contract.TRIAL_TRAJECTORY])])
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(rec)
        deadline = time.monotonic() + 20
        while rec.recording.messages_written < 2 * expect or not rec.run_records:
            ex.spin_once(timeout_sec=0.05)
            assert time.monotonic() < deadline, f"recorded {rec.recording.messages_written} of {2 * expect} messages"
        # Nothing more is on its way: the history the learner keeps was all delivered.
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        assert rec.recording.messages_written == 2 * expect
        path, complete = rec.recording.paths[0], set(rec._complete)
        ex.shutdown()
        rec.destroy_node()
        stub.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    return path, complete


@pytest.mark.requires_ros
def test_a_late_recorder_gets_the_kept_trials_and_lists_the_rest(tmp_path):
    """A run longer than TRIAL_DEPTH: the recorder joins after it, gets the last TRIAL_DEPTH trials (transient
    local) and writes the others' indices as the run's missing_trials."""
    n = contract.TRIAL_DEPTH + 50
    cfg = {"task": "mountain_car", "max_steps": 500, "agent": {"alpha": 0.5}, "trials": n, "seed": 1, "run": 0,
           **VERSION}
    path, complete = _record_late(tmp_path, "/late1", cfg, range(n), contract.TRIAL_DEPTH)
    assert complete == set()  # 50 trials missing: never said to be whole
    _, _, meta, msgs = _read_all(path)
    got = sorted(int(d.data[1]) for t, _, _, _, d in msgs if t == "/late1/trial_summary")
    assert got == list(range(50, n))
    last = meta["sutton_rl.run"][-1]
    assert last["missing_trials"] == "0-49" and last["trials_received"] == str(contract.TRIAL_DEPTH)
    log = load_log(path)
    assert log.run_meta[0]["missing_trials"] == list(range(50))
    assert f"run 0: the recorder never received 50 of its {n} trials (0-49)" in log.notes
    np.testing.assert_array_equal(log.trials[("/late1", 0)].trial, np.arange(50, n))


@pytest.mark.requires_ros
def test_a_learner_of_another_contract_version_is_not_mixed_in(tmp_path):
    cfg = {"task": "mountain_car", "max_steps": 500, "agent": {"alpha": 0.5}, "trials": 3, "seed": 1, "run": 0}
    path, complete = _record_late(tmp_path, "/old1", cfg, range(3), 3)  # no contract_version: a version-1 learner
    assert complete == {0}  # every trial's summary and trajectory are in the file
    _, _, meta, _ = _read_all(path)
    assert meta["sutton_rl"][0][contract.VERSION_KEY] == str(contract.CONTRACT_VERSION)  # the file's own
    assert meta["sutton_rl.run"][-1][contract.VERSION_KEY] == "none"  # what the learner announced
    log = load_log(path)
    assert log.trials == {} and any(n.startswith("run 0 left out: run 0's learner: contract version") for n in log.notes)


@pytest.mark.requires_ros
def test_recorder_topic_entries(tmp_path):
    from sutton_rl.ros.recorder import RecorderConfig, TopicSpec

    assert TopicSpec.parse("weights") == TopicSpec("weights", FLOAT64_MULTI_ARRAY)
    assert TopicSpec.parse("js:sensor_msgs/JointState") == TopicSpec("js", "sensor_msgs/msg/JointState")
    assert TopicSpec.parse("odom") == TopicSpec("odom", None)  # its type comes from the graph
    for bad in ("/abs", "a b", "x:not a type"):
        with pytest.raises(ConfigError, match="topics"):
            TopicSpec.parse(bad)
    with pytest.raises(ConfigError, match="each topic at most once"):
        RecorderConfig(RecordingConfig(str(tmp_path)), (TopicSpec.parse("state"), TopicSpec.parse("state")))
    with pytest.raises(ConfigError, match="flush_period"):
        RecorderConfig(RecordingConfig(str(tmp_path)), flush_period=0.0)


@pytest.mark.slow  # a recorder process
@pytest.mark.requires_ros
def test_recorder_process_closes_the_file_on_sigterm(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    code = textwrap.dedent("""
        import sys
        from sutton_rl.ros.recorder import main
        raise SystemExit(main(sys.argv[1:]))
    """)
    proc = subprocess.Popen([sys.executable, "-c", code, "--ros-args", "-p", f"directory:={tmp_path}",
                             "-p", "label:=sig"], env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        while not list(tmp_path.glob("*.mcap")):
            assert proc.poll() is None, proc.stdout.read()
            assert time.monotonic() < deadline
            time.sleep(0.1)
        time.sleep(0.5)
        os.killpg(proc.pid, signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, out
    (path,) = tmp_path.glob("*.mcap")
    _, summary, meta, _ = _read_all(path)  # the seeking reader needs the summary and footer
    assert summary is not None and "rosbag2" in meta and meta["sutton_rl"][0]["mode"] == "graph"


@pytest.mark.requires_ros
def test_the_whole_run_line_is_said_once_per_announce_and_bad_keys_are_ignored(tmp_path):
    """"run R: all N trials recorded" comes once every trial's summary and trajectory are in;
    a malformed [run, trial] (NaN, inf, negative, fractional) is recorded but not counted and
    kills nothing; a run announced again (a re-run) must arrive whole again."""
    import rclpy
    from rclpy.parameter import Parameter
    from std_msgs.msg import String

    from sutton_rl.ros.recorder import RecorderNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        rec = RecorderNode(context=ctx, namespace="/whole1", parameter_overrides=[
            Parameter("directory", value=str(tmp_path)), Parameter("label", value="whole")])
        cfg = {"task": "mountain_car", "max_steps": 500, "agent": {"alpha": 0.5}, "trials": 2, "seed": 1, "run": 0,
               **VERSION}

        def trial(run: float, k: float) -> None:
            rec._saw_trajectory(_pack(np.array([run, k, 0.1, 0.2, 1.0, -1.0])))
            rec._saw_summary(_pack(np.array([run, k, 3, -3, 1, 0, 0, 0], dtype=float)))

        for bad in (float("nan"), float("inf"), -1.0, 0.5):
            trial(0, bad)
            trial(bad, 0)
        rec._on_run_config(String(data=json.dumps(cfg)))
        trial(0, 0)
        assert rec._complete == set()
        rec._saw_summary(_pack(np.array([0, 1, 3, -3, 1, 0, 0, 0], dtype=float)))
        assert rec._complete == set()  # the summary alone is not the trial
        rec._saw_trajectory(_pack(np.array([0, 1, 0.1, 0.2, 1.0, -1.0])))
        assert rec._complete == {0}
        rec._on_run_config(String(data=json.dumps(cfg)))  # run 0 again
        assert rec._complete == set()
        trial(0, 0)
        trial(0, 1)
        assert rec._complete == {0}
        rec.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


@pytest.mark.requires_ros
def test_a_recorder_whose_disk_fills_closes_an_indexed_file_and_names_the_lost_trials(tmp_path):
    """Issue 18, item 6: the recorder node on a tmpfs that fills mid-run (skipped where mounting is refused)."""
    import rclpy
    from mcap.reader import SeekingReader
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rosbags.highlevel import AnyReader
    from small_disk import fill, small_tmpfs

    from sutton_rl.mcap.reserve import reserve_path
    from sutton_rl.ros.recorder import RecorderNode

    n = contract.TRIAL_DEPTH
    cfg = {"task": "mountain_car", "max_steps": 500, "agent": {"alpha": 0.5}, "trials": n, "seed": 1, "run": 0,
           **VERSION}
    with small_tmpfs(tmp_path / "disk", 4 << 20) as disk:
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        try:
            rec = RecorderNode(context=ctx, namespace="/full1", parameter_overrides=[
                Parameter("directory", value=str(disk / "rec")), Parameter("label", value="full"),
                Parameter("topics", value=[contract.TRIAL_SUMMARY, contract.TRIAL_TRAJECTORY])])
            warned: list[str] = []
            rec.recording._warn = warned.append
            fill(disk, leave=6000)  # another writer takes the disk: a few trials still fit
            stub = _run_pair_stub(ctx, "/full1", cfg, range(n))
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(rec)
            deadline = time.monotonic() + 30
            while rec.recording.messages_written + rec.recording.messages_dropped < 2 * n:
                ex.spin_once(timeout_sec=0.05)
                assert time.monotonic() < deadline, "the trials did not arrive"
            path = rec.recording.path
            ex.shutdown()
            rec.destroy_node()
            stub.destroy_node()
        finally:
            rclpy.shutdown(context=ctx)
        assert rec.recording.failed is not None and "No space left" in rec.recording.failed
        assert rec.outputs_not_written == [warned[-1]]  # the program's exit status is 3
        lost = {t for _, t in rec.recording.lost_trials}
        assert lost and warned[-1].startswith(f"recording {path}: {len(lost)} trials not written")
        assert "bytes free" in warned[0], warned
        assert not reserve_path(path).exists()
        with open(path, "rb") as fh:  # closed and indexed: no recover needed
            reader = SeekingReader(fh)
            assert reader.get_summary().chunk_indexes
        with AnyReader([path]) as bag:
            got: dict[str, set[int]] = {}
            for c, _, raw in bag.messages():
                got.setdefault(c.topic.rsplit("/", 1)[-1], set()).add(int(bag.deserialize(raw, c.msgtype).data[1]))
        whole = got[contract.TRIAL_SUMMARY] & got.get(contract.TRIAL_TRAJECTORY, set())
        assert whole and whole.isdisjoint(lost) and whole | lost == set(range(n))  # every trial whole or named


@pytest.mark.requires_ros
@pytest.mark.parametrize("sim_time", [False, True])
def test_raw_subscriptions_are_polled_unless_stamped_by_sim_time(tmp_path, sim_time):
    """Wall-time stamps: the executor never waits on the raw subscriptions (a wake-up costs far more
    than recording a message; a timer takes them); sim time: taken on their callback, stamped then."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from sutton_rl.ros.recorder import POLL_PERIOD, PUBLISHER_CHECK_PERIOD, RecorderNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        rec = RecorderNode(context=ctx, namespace="/poll1", parameter_overrides=[
            Parameter("directory", value=str(tmp_path)), Parameter("use_sim_time", value=sim_time)])
        ex = SingleThreadedExecutor(context=ctx)
        raw = [t.sub for t in rec._taps.values()]
        assert len(raw) == len(rec.config.topics)
        assert [ex.can_execute(s) for s in raw] == [sim_time] * len(raw)
        assert ex.can_execute(rec._run_sub)  # run_config is no raw subscription: a callback
        polls = [t for t in rec.timers if t.callback == rec._poll]
        assert len(polls) == (0 if sim_time else 1) and all(t.timer_period_ns == int(POLL_PERIOD * 1e9) for t in polls)
        # Nor their QoS events (a Fast DDS wait set holding one wakes on every message):
        # _check_publishers logs an incompatible publisher instead.
        assert all(ex.can_execute(h) for s in raw for h in s.event_handlers) == sim_time
        assert any(s.event_handlers for s in raw)
        checks = [t for t in rec.timers if t.callback == rec._check_publishers]
        assert len(checks) == (0 if sim_time else 1) and all(
            t.timer_period_ns == int(PUBLISHER_CHECK_PERIOD * 1e9) for t in checks)
        rec.destroy_node()
        ex.shutdown()
    finally:
        rclpy.shutdown(context=ctx)


@pytest.mark.requires_ros
def test_every_latched_message_between_two_polls_is_recorded(tmp_path):
    """``learning_curve`` and ``weights`` keep only their latest message on the publisher's side; a
    burst of them faster than the recorder polls (short trials) is recorded whole, not only its last."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64MultiArray

    from sutton_rl.ros.qos import RECORDER_LATCHED_DEPTH, recorder_profile, topic_profile
    from sutton_rl.ros.recorder import RecorderNode

    n = 12
    assert n < RECORDER_LATCHED_DEPTH
    assert {t: recorder_profile(t).depth for t in contract.VIEW_TOPICS + (contract.WEIGHTS,)} == dict.fromkeys(
        contract.VIEW_TOPICS + (contract.WEIGHTS,), RECORDER_LATCHED_DEPTH)
    assert recorder_profile(contract.TRIAL_SUMMARY).depth == contract.TRIAL_DEPTH  # unchanged
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        rec = RecorderNode(context=ctx, namespace="/burst", parameter_overrides=[
            Parameter("directory", value=str(tmp_path)), Parameter("topics", value=["learning_curve", "weights"])])
        pub_node = rclpy.create_node("learner_stub", namespace="/burst", context=ctx)
        pubs = [pub_node.create_publisher(Float64MultiArray, t, topic_profile(t)) for t in ("learning_curve", "weights")]
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(rec)
        deadline = time.monotonic() + 10
        while any(p.get_subscription_count() < 1 for p in pubs):
            ex.spin_once(timeout_sec=0.05)
            assert time.monotonic() < deadline, "the recorder did not subscribe"
        for k in range(n):  # all between two polls: nothing spins here
            for p in pubs:
                p.publish(Float64MultiArray(data=[0.0, float(k)]))
        deadline = time.monotonic() + 10
        while rec.recording.messages_written < 2 * n and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        path = rec.recording.paths[0]
        rec.close()
        ex.shutdown()
        pub_node.destroy_node()
        rec.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    _, _, _, msgs = _read_all(path)
    for topic in ("/burst/learning_curve", "/burst/weights"):
        assert [list(d.data)[1] for t, _, _, _, d in msgs if t == topic] == [float(k) for k in range(n)], topic


@pytest.mark.requires_ros
def test_a_publisher_the_polled_recorder_cannot_hear_is_named_once(tmp_path, capfd):
    """A best-effort ``state`` publisher (the recorder reads it reliable) and a ``reward`` of another type:
    each named in one warning, once, as rclpy's QoS event callbacks would (those are not waited on)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray, String

    from sutton_rl.ros.recorder import PUBLISHER_CHECK_PERIOD, RecorderNode

    ctx, ctx2 = rclpy.Context(), rclpy.Context()  # two participants: one may not hold two types of a topic
    rclpy.init(context=ctx)
    rclpy.init(context=ctx2)
    try:
        rec = RecorderNode(context=ctx, namespace="/poll2", parameter_overrides=[
            Parameter("directory", value=str(tmp_path))])
        other = rclpy.create_node("talker", namespace="/poll2", context=ctx2)
        other.create_publisher(Float64MultiArray, "state", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        other.create_publisher(String, "reward", 1)
        other.create_publisher(Float64MultiArray, "action_applied", 1)  # not recorded: no line
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(rec)
        deadline = time.monotonic() + 10 * PUBLISHER_CHECK_PERIOD
        while len(rec._judged) < 2 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
        for _ in range(int(2 * PUBLISHER_CHECK_PERIOD / 0.1)):  # a second look says nothing more
            ex.spin_once(timeout_sec=0.1)
        rec.close()
        ex.shutdown()
        other.destroy_node()
        err = capfd.readouterr().err
        lines = [line for line in err.splitlines() if "its messages are not recorded" in line]
        assert len(lines) == 2, err
        assert "publisher of /poll2/state in /poll2/talker offers an incompatible QoS (Best effort publisher and " \
               "reliable subscription)" in lines[0] + lines[1], lines
        assert "publisher of /poll2/reward in /poll2/talker publishes std_msgs/msg/String, recorded as " \
               "std_msgs/msg/Float64MultiArray" in lines[0] + lines[1], lines
    finally:
        rclpy.shutdown(context=ctx)
        rclpy.shutdown(context=ctx2)
