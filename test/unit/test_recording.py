"""Recording to rosbag2-compatible MCAP: the contract's codec, format, readers, durability, budget, runner."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.stream_reader import StreamReader
from recordings import _read_all, _rows  # noqa: E402
from rosbags.highlevel import AnyReader
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from sutton_rl import __version__, contract
from sutton_rl.contract import FLOAT64_MULTI_ARRAY
from sutton_rl.core import records
from sutton_rl.core.config import ConfigError
from sutton_rl.core.kernel import AgentMemory
from sutton_rl.core.rng import stream_states
from sutton_rl.experiment import agent_for_task, load_experiment
from sutton_rl.mcap.completeness import StepLedger
from sutton_rl.mcap.metadata import (
    FORMAT,
    QosProfile,
    TrialLedger,
    contract_qos,
    experiment_metadata,
    format_ranges,
    message_definition,
    metadata_for_experiment,
    parse_ranges,
    qos_yaml,
)
from sutton_rl.mcap.recording import Recording, RecordingConfig, RecordingError, RecordingWarning
from sutton_rl.runner import GOAL, run
from sutton_rl_env.registry import PLANTS

ROOT = Path(__file__).resolve().parents[2]
TS = get_typestore(Stores.ROS2_JAZZY)
F64 = TS.types[FLOAT64_MULTI_ARRAY]
LAYOUT = TS.types["std_msgs/msg/MultiArrayLayout"]
DIM = TS.types["std_msgs/msg/MultiArrayDimension"]

METADATA_KEYS = {"format", "contract_version", "mode", "task", "task_config", "agent", "trials", "seed", "run_seeds",
                 "label", "version", "git_commit", "created"}


def _exp(task: str = "mountain_car", variant: str | None = None):
    return load_experiment(ROOT / "config" / f"{task}.yaml", variant)


def _rosbags_cdr(data: np.ndarray, layout: records.ArrayLayout | None) -> bytes:
    dims = [DIM(label=lab, size=size, stride=stride) for lab, size, stride in (layout.dims if layout else ())]
    msg = F64(layout=LAYOUT(dim=dims, data_offset=layout.data_offset if layout else 0), data=np.asarray(data, float))
    return bytes(TS.serialize_cdr(msg, FLOAT64_MULTI_ARRAY))


def _encode(data: np.ndarray, layout: records.ArrayLayout | None = None) -> bytes:
    """The contract's encoder with a record layout."""
    return contract.encode_multiarray(data, *((layout.dims, layout.data_offset) if layout else ()))


# ----------------------------------------------------------------------------- the contract's CDR codec


@pytest.mark.parametrize("n", [0, 1, 5, 33])
@pytest.mark.parametrize("labels", [(), ("",), ("step", "x0,x1,action,reward"), ("ab", "abc", "abcd")])
def test_cdr_codec_is_byte_identical_to_rosbags(n, labels):
    data = np.random.default_rng(n).standard_normal(n)
    layout = records.ArrayLayout(tuple((lab, 7 + i, 100 * i) for i, lab in enumerate(labels)), len(labels)) \
        if labels else None
    raw = _rosbags_cdr(data, layout)
    assert _encode(data, layout) == raw
    dims, off, back = contract.decode_multiarray(raw)  # and it reads what rosbags writes
    assert dims == (layout.dims if layout else ()) and off == (layout.data_offset if layout else 0)
    np.testing.assert_array_equal(back, data)
    with pytest.raises(ValueError):
        contract.decode_multiarray(raw[:-8] if n else raw[:6])


def test_cdr_codec_on_the_record_arrays():
    rows = _rows(np.random.default_rng(1), 17)
    traj = records.trajectory_data(3, 4, rows)
    lay = records.trajectory_layout(18, 2)
    assert _encode(traj, lay) == _rosbags_cdr(traj, lay)
    w = np.arange(12.0).reshape(4, 3)
    assert _encode(records.weights_data(0, 9, w), records.weights_layout(4, 3)) == \
        _rosbags_cdr(records.weights_data(0, 9, w), records.weights_layout(4, 3))
    s = records.summary_array(1, 2, 3, -3.0, 1)
    assert _encode(s) == _rosbags_cdr(s, None)
    assert contract.multiarray_data(_rosbags_cdr(s, None)).tolist() == s.tolist()  # the per-step fast path


# ----------------------------------------------------------------------------- format and readers


def test_schema_text_has_dependencies_as_rosbag2_writes_them():
    text = message_definition(FLOAT64_MULTI_ARRAY)
    sep = "=" * 80 + "\n"
    parts = text.split(sep)
    assert len(parts) == 3
    assert parts[1].startswith("MSG: std_msgs/MultiArrayLayout\n")
    assert parts[2].startswith("MSG: std_msgs/MultiArrayDimension\n")
    assert re.search(r"^float64\[\]\s+data\b", parts[0], re.M) and re.search(r"^uint32 stride\b", parts[2], re.M)
    share = Path(sys.prefix) / "share" / "std_msgs" / "msg" / "Float64MultiArray.msg"
    if share.is_file():  # a ROS install / the ROS wheels: the installed text, verbatim, as rosbag2 writes it
        assert parts[0] == share.read_text() + "\n"
    # Both ROS tool chains parse it into the right type.
    from rosbags.typesys import get_types_from_msg

    types = get_types_from_msg(text, FLOAT64_MULTI_ARRAY)
    assert set(types) == {FLOAT64_MULTI_ARRAY, "std_msgs/msg/MultiArrayLayout", "std_msgs/msg/MultiArrayDimension"}


def test_qos_yaml_is_rosbag2s_and_parses():
    text = qos_yaml([QosProfile(depth=1, durability="transient_local")])
    assert text.splitlines()[:4] == ["- history: keep_last", "  depth: 1", "  reliability: reliable",
                                     "  durability: transient_local"]
    assert "    sec: 9223372036\n    nsec: 854775807" in text
    (q,) = parse_qos(text)
    assert q.depth == 1 and q.durability.name == "TRANSIENT_LOCAL" and q.reliability.name == "RELIABLE"
    with pytest.raises(ConfigError, match="durability"):
        QosProfile(durability="forever")


def test_write_and_read_back_with_mcap_and_rosbags(tmp_path):
    exp = _exp()
    meta = metadata_for_experiment(exp, mode="inprocess", label="mountain_car/replace/lambda=0.9")
    rng = np.random.default_rng(0)
    trials = [(0, k, 5 + k, -(5.0 + k), GOAL, _rows(rng, 5 + k)) for k in range(6)]
    action_cdr = TS.serialize_cdr(TS.types["std_msgs/msg/Int64MultiArray"](
        layout=LAYOUT(dim=[], data_offset=0), data=np.array([0, 1, 2], dtype=np.int64)), "std_msgs/msg/Int64MultiArray")
    w = rng.standard_normal((7, 3))
    with Recording(tmp_path, meta["label"], meta) as rec:
        assert rec.write_run_metadata(0, {**meta, "agent": meta["agent"]})
        for t in trials:
            assert rec.write_trial(*t)
        assert rec.write_weights(0, 6, w)
        assert rec.write_raw("/pair1/action", "std_msgs/msg/Int64MultiArray", bytes(action_cdr), 123, 100)
    path = rec.paths[0]
    assert path.name.startswith("mountain_car_replace_lambda_0.9_") and path.suffix == ".mcap"
    assert path.name.endswith(f"_{os.getpid()}.mcap")
    assert rec.messages_written == 14 and rec.bytes_written == path.stat().st_size

    header, summary, meta_read, msgs = _read_all(path)
    assert header.profile == "ros2" and header.library == f"sutton_rl {__version__}"
    with open(path, "rb") as fh:  # chunk CRCs, record framing, footer, closing magic
        kinds = [type(r).__name__ for r in StreamReader(fh, validate_crcs=True).records]
    assert kinds[0] == "Header" and kinds[-1] == "Footer" and kinds.count("Chunk") == 0  # chunks are opened
    data = path.read_bytes()
    _, _, summary_start, _, crc = struct.unpack("<BQQQI", data[-37:-8])
    assert zlib.crc32(data[summary_start:-12]) == crc  # the summary CRC of the MCAP spec
    assert summary.statistics.message_count == 14
    assert summary.statistics.chunk_count == 8  # one per trial, the weights, the action
    assert {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()} == \
        {"/trial_summary": 6, "/trial_trajectory": 6, "/weights": 1, "/pair1/action": 1}
    assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
    for ch in summary.channels.values():
        assert ch.message_encoding == "cdr"
        schema = summary.schemas[ch.schema_id]
        assert schema.encoding == "ros2msg" and schema.name.split("/")[1] == "msg"
        assert ("=" * 80 + "\nMSG: std_msgs/MultiArrayLayout\n") in schema.data.decode()
        assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
    qos = {c.topic: parse_qos(c.metadata["offered_qos_profiles"]) for c in summary.channels.values()}
    # What the contract's publishers offer (the learner's trial topics: transient local, TRIAL_DEPTH).
    for topic in ("/trial_summary", "/trial_trajectory"):
        assert qos[topic][0].depth == contract.TRIAL_DEPTH and qos[topic][0].durability.name == "TRANSIENT_LOCAL"
    assert qos["/weights"][0].depth == 1 and qos["/weights"][0].durability.name == "TRANSIENT_LOCAL"
    assert qos["/pair1/action"][0].depth == contract.STEP_DEPTH and qos["/pair1/action"][0].durability.name == "VOLATILE"

    (sr,) = meta_read["sutton_rl"]
    assert set(sr) >= METADATA_KEYS and sr["format"] == FORMAT and sr["mode"] == "inprocess"
    assert sr["contract_version"] == str(contract.CONTRACT_VERSION)
    assert agent_for_task(json.loads(sr["agent"]), "mountain_car") == exp.agent
    assert json.loads(sr["run_seeds"]) == exp.run_seeds()
    assert meta_read["sutton_rl.run"][0]["run"] == "0"
    (bag,) = meta_read["rosbag2"]
    info = yaml.safe_load(bag["serialized_metadata"])
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["message_count"] == 14
    assert info["relative_file_paths"] == [path.name]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts["/trial_trajectory"] == 6

    by_topic: dict[str, list] = {}
    for topic, _, _, m, d in msgs:
        by_topic.setdefault(topic, []).append((m, d))
    for (run_, k, steps, ret, end, rows), (_, s), (_, tr) in zip(trials, by_topic["/trial_summary"],
                                                                  by_topic["/trial_trajectory"]):
        # clamped 0 (the runner's plants stay in bounds), plant_trial = trial (its plants count from 0 per run),
        # overridden 0 (the runner applies every action it chooses)
        assert list(s.data) == [run_, k, steps, ret, end, 0, k, 0]
        assert tr.layout.data_offset == 2 and [d.label for d in tr.layout.dim] == ["step", "x0,x1,action,reward"]
        assert tr.layout.dim[0].size == steps + 1
        np.testing.assert_array_equal(np.asarray(tr.data[2:]).reshape(-1, 4), rows)
    (_, wd), = by_topic["/weights"]
    assert [d.label for d in wd.layout.dim] == ["tile", "action"]
    np.testing.assert_array_equal(np.asarray(wd.data[2:]).reshape(7, 3), w)
    (am, ad), = by_topic["/pair1/action"]
    assert list(ad.data) == [0, 1, 2] and am.log_time == 123 and am.publish_time == 100

    # rosbags reads the bare .mcap file as a bag, with the embedded definitions.
    with AnyReader([path]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns["/trial_trajectory"].msgtype == FLOAT64_MULTI_ARRAY and conns["/trial_trajectory"].msgcount == 6
        assert conns["/pair1/action"].msgtype == "std_msgs/msg/Int64MultiArray"
        got = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages([conns["/trial_summary"]])]
    assert [list(m.data) for m in got] == [[r, k, s, ret, e, 0, k, 0] for r, k, s, ret, e, _ in trials]


def test_graph_types_from_the_typestore(tmp_path):
    """Any std/sensor/geometry message type gets its schema on first use."""
    pose = TS.types["geometry_msgs/msg/Pose2D"](x=1.0, y=2.0, theta=0.5)
    with Recording(tmp_path, "g", {"mode": "graph"}) as rec:
        assert rec.write_raw("ext/pose", "geometry_msgs/Pose2D", bytes(TS.serialize_cdr(pose, "geometry_msgs/msg/Pose2D")), 5)
        with pytest.raises(ValueError, match="recorded as"):
            rec.write_raw("/ext/pose", "std_msgs/msg/String", b"", 6)
    with AnyReader([rec.paths[0]]) as reader:
        ((c, t, raw),) = list(reader.messages())
        assert c.topic == "/ext/pose" and t == 5 and reader.deserialize(raw, c.msgtype).theta == 0.5


def test_deferred_header_waits_for_the_first_run(tmp_path):
    """Graph mode: the ``sutton_rl`` record is written once the task and agent are known."""
    rows = _rows(np.random.default_rng(6), 4)
    with Recording(tmp_path / "a", "g", {"mode": "graph"}, defer_metadata=True) as rec:
        rec.write_trial(0, 0, 4, -4.0, 1, rows)
        assert rec.set_metadata({"task": "acrobot", "agent": "{}"})
        assert not rec.set_metadata({"task": "mountain_car"})  # only the first run's
        rec.write_trial(0, 1, 4, -4.0, 1, rows)
    _, _, meta, msgs = _read_all(rec.paths[0])
    assert len(meta["sutton_rl"]) == 1 and meta["sutton_rl"][0]["task"] == "acrobot" and len(msgs) == 4
    with Recording(tmp_path / "b", "g", {"mode": "graph"}, defer_metadata=True) as rec:
        rec.write_trial(0, 0, 4, -4.0, 1, rows)
    _, _, meta, _ = _read_all(rec.paths[0])  # never completed: written at close with what is known
    assert [m["mode"] for m in meta["sutton_rl"]] == ["graph"]


# ----------------------------------------------------------------------------- durability

_KILL_CHILD = """
import sys, numpy as np
sys.path.insert(0, {root!r})
from sutton_rl.mcap.recording import Recording
rows = np.ones((301, 4))
rows[-1, 2] = -1
rec = Recording({d!r}, "killed", {{}})
k = 0
while True:
    rec.write_trial(0, k, 300, -300.0, 1, rows)
    k += 1
    print(k, flush=True)
"""


def test_sigkill_leaves_every_completed_trial_readable(tmp_path):
    n = 25
    proc = subprocess.Popen([sys.executable, "-c", _KILL_CHILD.format(root=str(ROOT), d=str(tmp_path))],
                            stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        done = 0
        while done < n:
            line = proc.stdout.readline()
            assert line, "the writer died before writing its trials"
            done = int(line)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
    (path,) = tmp_path.glob("*.mcap")
    summaries, trajectories = [], 0
    with open(path, "rb") as fh:
        try:
            for _, channel, message in NonSeekingReader(fh).iter_messages(log_time_order=False):
                if channel.topic == "/trial_summary":
                    summaries.append(message)
                else:
                    trajectories += 1
        except McapError:  # the record cut by the kill (or the missing footer)
            pass
    assert len(summaries) >= done and trajectories >= done


# ----------------------------------------------------------------------------- start-up checks


def _check_not_writable_as_a_plain_user() -> None:
    """A read-only directory is refused at start, by a user the permissions bind.

    Root writes anywhere, so the check runs in a child process that, started as root (CI),
    becomes the ``nobody`` user before it tries.
    """
    import tempfile

    base = Path(tempfile.mkdtemp(prefix="sutton_rl-ro-"))
    try:
        base.chmod(0o755)
        ro = base / "ro"
        ro.mkdir(mode=0o555)
        # The modules are imported first (as root the interpreter's own files may be root's
        # only), then the child becomes nobody, for whom the permissions hold.
        code = ("import os, sys\nfrom sutton_rl.mcap.recording import Recording, RecordingError\n"
                "if os.geteuid() == 0:\n    os.setgid(65534)\n    os.setuid(65534)\n"
                "assert os.geteuid() != 0\n"
                f"try:\n    Recording({str(ro)!r}, 'x', {{}})\nexcept RecordingError as exc:\n    print(exc)\n"
                "    sys.exit(0 if 'not writable' in str(exc) else 3)\nsys.exit(4)\n")
        res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                             env=dict(os.environ, PYTHONPATH=str(ROOT)))
        assert res.returncode == 0, (res.returncode, res.stdout, res.stderr[-2000:])
        assert "is not writable by this user" in res.stdout
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)
        shutil.rmtree(base, ignore_errors=True)


def test_unwritable_directory_fails_at_start(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(RecordingError, match="cannot create the recording directory"):
        Recording(blocker / "sub", "x", {})
    with pytest.raises(RecordingError, match="bytes free"):
        Recording(tmp_path, "x", {}, min_free_bytes=2**62)
    _check_not_writable_as_a_plain_user()
    with pytest.raises(RecordingError, match="strings to strings"):
        Recording(tmp_path, "x", {"trials": 3})
    assert list(tmp_path.glob("*.mcap")) == []


def test_bad_config_names_the_field(tmp_path):
    with pytest.raises(ConfigError, match="on_budget"):
        RecordingConfig(str(tmp_path), on_budget="wrap")
    with pytest.raises(ConfigError, match="budget_bytes"):
        RecordingConfig(str(tmp_path), budget_bytes=10)
    with pytest.raises(ConfigError, match="compression"):
        RecordingConfig(str(tmp_path), compression="gzip")


# ----------------------------------------------------------------------------- budget and errors


def test_budget_stop_drops_later_messages_and_stays_within(tmp_path):
    budget = 64 * 1024
    rng = np.random.default_rng(2)
    warned: list[str] = []
    with Recording(tmp_path, "b", {}, budget_bytes=budget, warn=warned.append) as rec:
        results = [rec.write_trial(0, k, 100, -100.0, 1, _rows(rng, 100)) for k in range(60)]
    assert rec.budget_reached and len(warned) == 1 and "budget" in warned[0]
    kept = results.index(False)
    assert kept > 3 and not any(results[kept:])  # once stopped, stays stopped
    (path,) = rec.paths
    assert path.stat().st_size <= budget
    _, summary, _, msgs = _read_all(path)
    assert summary.statistics.message_count == 2 * kept == len(msgs)
    assert rec.messages_dropped == 2 * (60 - kept)


def test_budget_default_warning_is_a_recording_warning(tmp_path):
    with pytest.warns(RecordingWarning, match="budget"):
        with Recording(tmp_path, "w", {}, budget_bytes=64 * 1024) as rec:
            for k in range(40):
                rec.write_trial(0, k, 200, -200.0, 1, np.random.default_rng(k).standard_normal((201, 4)))


def test_budget_rotate_keeps_the_newest_parts_within_budget(tmp_path):
    budget, part = 96 * 1024, 24 * 1024
    rng = np.random.default_rng(3)
    n = 80
    with Recording(tmp_path, "r", {"label": "r"}, budget_bytes=budget, on_budget="rotate", part_bytes=part) as rec:
        rec.write_run_metadata(0, {"task": "mountain_car"})
        for k in range(n):
            assert rec.write_trial(0, k, 60, -60.0, 1, _rows(rng, 60))
            assert sum(p.stat().st_size for p in rec.paths) <= budget
    assert rec.rotations >= 5 and not rec.budget_reached
    files = sorted(tmp_path.glob("*.mcap"), key=lambda p: p.stat().st_mtime_ns)
    assert files == rec.paths and sum(p.stat().st_size for p in files) <= budget
    assert all(p.name.split(".")[-2].isdigit() for p in files)  # the first part (no number) was deleted
    trials = []
    for p in files:
        assert p.stat().st_size <= part
        _, summary, meta, msgs = _read_all(p)
        assert "sutton_rl" in meta and meta["sutton_rl.run"][0]["run"] == "0"
        trials += [int(d.data[1]) for topic, _, _, _, d in msgs if topic == "/trial_summary"]
    assert trials == list(range(n - len(trials), n))  # the newest trials, contiguous


# A full disk mid-recording: test/unit/test_recording_full_disk.py.


# ----------------------------------------------------------------------------- metadata


def test_experiment_metadata_keys_and_round_trip():
    exp = _exp("acrobot")
    meta = experiment_metadata(exp.task, exp.agent, exp.trials, exp.seed, exp.run_seeds(), mode="graph", label="x")
    assert set(meta) == METADATA_KEYS and all(isinstance(v, str) for v in meta.values())
    assert meta["task"] == "acrobot" and meta["mode"] == "graph" and meta["trials"] == str(exp.trials)
    assert meta[contract.VERSION_KEY] == str(contract.CONTRACT_VERSION)
    assert json.loads(meta["task_config"])["max_steps"] == exp.task.max_steps
    assert agent_for_task(json.loads(meta["agent"]), "acrobot") == exp.agent
    assert meta["git_commit"] == "unknown" or len(meta["git_commit"]) == 40
    with pytest.raises(ValueError, match="mode"):
        experiment_metadata(exp.task, exp.agent, 1, 0, [0], mode="batch", label="x")


# ----------------------------------------------------------------------------- the runner


def _trials_by_run(path: Path):
    _, _, meta, msgs = _read_all(path)
    out: dict[str, dict[tuple[int, int], np.ndarray]] = {"/trial_summary": {}, "/trial_trajectory": {}, "/weights": {}}
    for topic, _, _, _, d in msgs:
        data = np.asarray(d.data)
        out[topic][(int(data[0]), int(data[1]))] = data
    return meta, out


def test_runner_records_every_trial_bit_identically(tmp_path):
    exp = _exp("mountain_car", "figure6")
    agents = [exp.agent, replace(exp.agent, lam=0.5, trace="accumulate"), exp.agent]
    seeds, trials = [11, 12, 13], 12
    plain = run(exp.task, agents, trials, seeds, return_weights=True)
    meta = metadata_for_experiment(exp, mode="inprocess", label="cell")
    with Recording(tmp_path, "cell", meta) as rec:
        res = run(exp.task, agents, trials, seeds, return_weights=True, recorder=rec, snapshot_every=5)
    for a, b in ((plain.steps, res.steps), (plain.returns, res.returns), (plain.ended, res.ended),
                 (plain.weights, res.weights)):
        np.testing.assert_array_equal(a, b)
    run_meta, by = _trials_by_run(rec.paths[0])
    assert len(by["/trial_summary"]) == len(by["/trial_trajectory"]) == 3 * trials
    for i in range(3):
        assert agent_for_task(json.loads(run_meta["sutton_rl.run"][i]["agent"]), "mountain_car") == agents[i]
        for k in range(trials):
            s = by["/trial_summary"][(i, k)]
            assert list(s) == [i, k, res.steps[i, k], res.returns[i, k], res.ended[i, k], 0, k, 0]
            rows = by["/trial_trajectory"][(i, k)][2:].reshape(-1, 4)
            assert rows.shape[0] == res.steps[i, k] + 1
            assert rows[-1, 2] == -1 and rows[0, 3] == 0 and set(rows[:-1, 2]) <= {0.0, 1.0, 2.0}
            assert rows[:, 3].sum() == pytest.approx(res.returns[i, k], abs=1e-9)
        snaps = sorted(k for (r, k) in by["/weights"] if r == i)
        assert snaps == [5, 10, 12]
        w = by["/weights"][(i, trials)][2:].reshape(res.weights.shape[1:])
        np.testing.assert_array_equal(w, res.weights[i])


def test_runner_trajectories_equal_a_learner_loop(tmp_path):
    """What the learner node records (AgentMemory + TrajectoryBuffer) equals the runner's rows."""
    exp = _exp("puddle_world")
    task = replace(exp.task, max_steps=300)
    seed, trials = 77, 4
    with Recording(tmp_path, "loop", {}) as rec:
        res = run(task, exp.agent, trials, [seed], recorder=rec)
    _, by = _trials_by_run(rec.paths[0])
    spec = PLANTS["puddle_world"]
    env = spec.plant_cls(task.plant_config(), max_steps=task.max_steps)
    mem = AgentMemory(exp.agent, spec.n_actions, stream_states(seed))
    buf = records.TrajectoryBuffer(spec.obs_dim)
    obs, _ = env.reset(seed=seed)
    for k in range(trials):
        if k:
            obs, _ = env.reset()
        buf.start(obs)
        a = mem.begin_trial(obs)
        while True:
            obs, r, term, trunc, _ = env.step(a)
            buf.step(a, obs, r)
            a = mem.decide(obs, term)
            mem.learn(r, term or trunc)
            if term or trunc:
                break
        assert buf.steps == res.steps[0, k]
        np.testing.assert_array_equal(by["/trial_trajectory"][(0, k)][2:].reshape(-1, spec.obs_dim + 2), buf.array())


def test_runner_recording_needs_a_step_limit(tmp_path):
    exp = _exp()
    with Recording(tmp_path, "x", {}) as rec:
        with pytest.raises(ValueError, match="max_steps"):
            run(replace(exp.task, max_steps=None), exp.agent, 2, [1], recorder=rec)
        with pytest.raises(ValueError, match="snapshot_every"):
            run(exp.task, exp.agent, 2, [1], recorder=rec, snapshot_every=-1)


def test_runner_goes_on_when_the_budget_is_reached(tmp_path):
    exp = _exp("mountain_car", "figure6")
    plain = run(exp.task, exp.agent, 10, [5, 6])
    with pytest.warns(RecordingWarning):
        with Recording(tmp_path, "tiny", {}, budget_bytes=64 * 1024) as rec:
            res = run(exp.task, exp.agent, 10, [5, 6], recorder=rec)
    assert rec.budget_reached
    np.testing.assert_array_equal(plain.steps, res.steps)
    assert rec.paths[0].stat().st_size <= 64 * 1024


def test_every_recording_carries_the_contract_version(tmp_path):
    """Even one started with metadata of its own (the defaults fill in the version)."""
    with Recording(tmp_path, "v", {"mode": "graph"}) as rec:
        rec.write_trial(0, 0, 2, -2.0, 1, _rows(np.random.default_rng(0), 2))
    _, _, meta, _ = _read_all(rec.paths[0])
    assert meta["sutton_rl"][0][contract.VERSION_KEY] == str(contract.CONTRACT_VERSION)


def test_contract_qos_is_the_contracts():
    for name, topic in contract.TOPICS.items():
        (q,) = contract_qos(f"/ns/{name}")
        assert (q.reliability, q.durability, q.depth) == (topic.qos.reliability, topic.qos.durability, topic.qos.depth)
    assert contract_qos("/ns/joint_states") == ()


# ----------------------------------------------------------------------------- trials a recorder missed


@pytest.mark.parametrize("values, text", [([], ""), ([3], "3"), ([0, 1, 2, 5, 7, 8], "0-2,5,7-8"),
                                          ([9, 1, 0, 1], "0-1,9"), (list(range(62)), "0-61")])
def test_missing_trials_ranges_round_trip(values, text):
    assert format_ranges(values) == text
    assert parse_ranges(text) == sorted(set(values))


@pytest.mark.parametrize("bad", ["a", "3-1", "-2", "1-x"])
def test_missing_trials_ranges_refuse_other_text(bad):
    with pytest.raises(ValueError, match="range"):
        parse_ranges(bad)


def test_trial_ledger_lists_what_a_run_announced_and_never_sent():
    ledger = TrialLedger()
    for k in range(50, 150):  # a recorder that joined after 50 trials: the last 100 of 150
        ledger.saw(0, k)
    ledger.announce(0, 150)
    ledger.announce(1, 0)  # until stopped: only gaps below the last trial seen count
    for k in (0, 1, 4):
        ledger.saw(1, k)
    assert ledger.runs == [0, 1]
    assert ledger.missing(0) == list(range(50))
    assert ledger.keys(0) == {"trials_received": "100", "missing_trials": "0-49"}
    assert ledger.keys(1) == {"trials_received": "3", "missing_trials": "2-3"}
    ledger.saw(2, 0)  # a run without a run_config: nothing announced, nothing listed
    assert ledger.runs == [0, 1]


# ----------------------------------------------------------------------------- docs/RECORDING.md


def _doc_table(text: str, heading: str) -> list[str]:
    """The first column (backquotes stripped) of the first table after ``heading``."""
    rows = []
    for line in text.split(heading, 1)[1].splitlines()[1:]:
        if rows and not line.startswith("|"):
            break
        if line.startswith("|") and not line.startswith("|---") and not line.startswith("| key"):
            rows.append(line.split("|")[1].strip().strip("`"))
    return rows


def test_recording_doc_states_what_the_code_writes():
    text = (ROOT / "docs" / "RECORDING.md").read_text(encoding="utf-8")
    exp = _exp()
    assert set(_doc_table(text, "## Metadata record `sutton_rl`\n")) == set(
        metadata_for_experiment(exp, mode="inprocess", label="x"))
    assert set(_doc_table(text, "When it closes")) == set(TrialLedger().keys(0)) | set(StepLedger().run(0).keys())
    assert f"keep last\n`TRIAL_DEPTH` = {contract.TRIAL_DEPTH}**" in text
    assert f"keep last {contract.STEP_DEPTH} (`STEP_DEPTH`)" in text and f"keep last {contract.TRIAL_DEPTH} (`TRIAL_DEPTH`)" in text
    assert contract.TOPICS[contract.TRIAL_SUMMARY].qos.durability == "transient_local"
    assert contract.TOPICS[contract.RUN_CONFIG].qos.durability == "transient_local"


def test_hostile_trial_messages_are_skipped_with_a_note_not_a_crash(tmp_path):
    """A recorded trial_summary or trial_trajectory whose [run, trial] (or steps, end) is NaN, inf,
    negative or fractional is left out with a note; the good trials are read."""
    from sutton_rl.mcap.reader import load_log

    exp = _exp()
    meta = metadata_for_experiment(exp, mode="graph", label="hostile")
    rng = np.random.default_rng(0)
    nan, inf = float("nan"), float("inf")
    with Recording(tmp_path, "hostile", meta) as rec:
        assert rec.write_run_metadata(0, meta)
        assert rec.write_trial(0, 0, 5, -5.0, GOAL, _rows(rng, 5))
        for bad in ([nan, 1, 5, -5, 1, 0, 1, 0], [0, inf, 5, -5, 1, 0, 1, 0], [0, 1.5, 5, -5, 1, 0, 1, 0],
                    [0, 2, inf, -5, 1, 0, 2, 0], [0, 3, 5, -5, 9, 0, 3, 0], [-1, 4, 5, -5, 1, 0, 4, 0]):
            raw = contract.encode_multiarray(np.array(bad, dtype=float))
            assert rec.write_raw("/trial_summary", FLOAT64_MULTI_ARRAY, raw, 10)
        traj = records.trajectory_layout(1, 2, 0)
        for head in ([nan, 0], [0, -inf]):
            raw = contract.encode_multiarray(np.array(head + [0.1, 0.2, 1.0, -1.0]), traj.dims, traj.data_offset)
            assert rec.write_raw("/trial_trajectory", FLOAT64_MULTI_ARRAY, raw, 11)
        path = rec.path
    log = load_log(path)
    assert sorted(log.trials) == [("", 0)] and log.trials[("", 0)].trial.tolist() == [0]
    assert any("summary message whose run, trial, steps or end is not a valid number" in n for n in log.notes), log.notes
    assert any("[run, trial] header" in n and "is not two whole numbers" in n for n in log.notes), log.notes


@pytest.mark.parametrize("first", [True, False])
@pytest.mark.parametrize("sizes", [[52] * 40, [52] * 7, [52] * 20 + [60] + [52] * 20, [0] * 12])
def test_add_messages_writes_the_bytes_add_message_writes(sizes, first, monkeypatch):
    """The recorder's batch of one per-step topic: the same records, index and statistics, byte for byte."""
    import io

    from sutton_rl.mcap.writer import _BATCH_MIN, McapWriter

    rng = np.random.default_rng(3)
    datas = [rng.integers(0, 256, n, dtype=np.uint8).tobytes() for n in sizes]
    log_times = [int(t) for t in 10**18 + rng.integers(0, 10**9, len(sizes))]  # not in order
    publish_times = [t - 1000 for t in log_times]
    out = []
    for batched in (False, True):
        fh = io.BytesIO()
        w = McapWriter(fh, "ros2", "test", "zstd")
        w.register_schema(1, "std_msgs/msg/Float64MultiArray", "ros2msg", b"float64[] data")
        w.register_channel(1, "/state", "cdr", 1, {})
        if first:  # a chunk that already holds a message, later than the batch's
            w.add_message(1, 2 * 10**18, b"first", 2 * 10**18)
        if batched:
            if len(sizes) >= _BATCH_MIN and len(set(sizes)) == 1:  # the array path, not the loop
                monkeypatch.setattr(w, "add_message", lambda *a: pytest.fail("add_message called"))
            w.add_messages(1, log_times, datas, publish_times)
        else:
            for lt, d, pt in zip(log_times, datas, publish_times):
                w.add_message(1, lt, d, pt)
        w.end_chunk()
        w.finish()
        out.append(fh.getvalue())
    assert out[1] == out[0]


def test_write_raw_batch_records_what_write_raw_to_records_and_refuses_under_a_budget(tmp_path):
    msgs = [contract.encode_multiarray(np.array([0.0, float(t), -1.0])) for t in range(50)]
    times = [10**18 + 1000 * t for t in range(50)]
    read = []
    for batched in (False, True):
        rec = Recording(tmp_path / str(batched), "b", {})
        ch = rec.raw_channel("reward", FLOAT64_MULTI_ARRAY)
        if batched:
            assert rec.write_raw_batch(ch, msgs, times, times)
        else:
            assert all(rec.write_raw_to(ch, m, t, t) for m, t in zip(msgs, times))
        assert rec.messages_written == 50
        rec.close()
        (path,) = (tmp_path / str(batched)).glob("*.mcap")
        with open(path, "rb") as fh:
            read.append([(c.topic, m.log_time, m.publish_time, m.data)
                         for _, c, m in NonSeekingReader(fh).iter_messages()])
    assert read[1] == read[0] and len(read[0]) == 50
    budget = Recording(tmp_path / "budget", "b", {}, budget_bytes=10**8)
    with pytest.raises(ValueError, match="budget"):  # whose edge falls between two messages
        budget.write_raw_batch(budget.raw_channel("reward", FLOAT64_MULTI_ARRAY), msgs, times, times)
    budget.close()
