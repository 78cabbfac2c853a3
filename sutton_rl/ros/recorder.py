"""``sutton-rl record``: the ROS 2 node that records a plant/learner pair to MCAP.

It subscribes, with *raw* subscriptions (the serialized bytes, never deserialized), to
namespace-relative topics (default: the contract's, :data:`sutton_rl.contract.TOPICS`:
``state``, ``reward``, ``action``, ``trial_summary``, ``trial_trajectory``, ``weights``,
``value_image``, ``value_image_scaled``, ``learning_curve``) and writes each message as it crossed the wire with the
receive time as ``log_time`` (with ``use_sim_time:=true`` the node's ROS clock when it took the
message, as ``ros2 bag record --use-sim-time`` does: a lock-step pair's ``clock`` then advances
it ``clock_dt`` a step) and the
publisher's source timestamp as ``publish_time``, into a :class:`sutton_rl.mcap.recording.
Recording` (docs/RECORDING.md).  It is a process of its own, off the learner's hot path.

* A topic given as ``name:pkg/msg/Type`` is recorded with that type, e.g. an external
  plant's ``joint_states:sensor_msgs/msg/JointState``; a name without a type takes the
  contract's type, or, if it is not a contract topic, the type its publishers advertise
  (the node waits for one to appear).  Contract topics are subscribed with exactly the
  contract's QoS (:mod:`sutton_rl.ros.qos`): the trial topics transient local, keep last
  ``TRIAL_DEPTH``, so a recorder that joins a running pair still gets the last
  ``TRIAL_DEPTH`` trials; others with their publishers' reliability and durability.  The
  channel's ``offered_qos_profiles`` are the publishers' profiles.
* The chunk is closed after each ``trial_trajectory`` (the end of a trial) and at least
  every ``flush_period`` seconds, so a killed recorder loses at most that, and what reached it
  in its last ``POLL_PERIOD`` before it was taken (a ``flush_period`` below that gains nothing).
* ``run_config`` (``std_msgs/msg/String``, latched): a JSON object the learner publishes at
  each run start, with at least ``run``; it becomes a ``sutton_rl.run`` metadata record with
  the keys of docs/RECORDING.md (:func:`sutton_rl.mcap.metadata.run_metadata_from_config`),
  and the first one completes the file's ``sutton_rl`` record (task, agent, ...), which is
  written then (or at close).  Its ``contract_version`` is checked: a learner of another
  version is reported (one error line) and its run is marked with the version it announced,
  so the reader leaves that run out instead of mixing it in.
* At close, each run announced by a ``run_config`` gets a last ``sutton_rl.run`` record with
  ``trials_received`` and ``missing_trials``: the trials of the run that never arrived; and
  per trial, the per-step messages (``state``, ``reward``, ``action`` of the pair) recorded
  against those its summary implies (``step_messages``, ``step_messages_recorded``,
  ``step_messages_implied``: :mod:`sutton_rl.mcap.completeness`), which it also logs, one line
  per run (a warning naming the trials when some are missing).  A loss is counted, never silent.
* SIGINT / SIGTERM: the recorder first takes every message still queued on its subscriptions
  (:meth:`RecorderNode.drain`), then closes the file cleanly (summary, statistics, footer).
* A full disk (docs/RECORDING.md): the recording stops with one warning, learning goes on, and
  at close the file still gets its summary and footer (an indexed MCAP of the whole trials it
  had: space for them is held back from the start, :mod:`sutton_rl.mcap.reserve`); one line
  names the trials not written, and the program exits with status 3 (``sutton_rl.ros.main``).
* It never blocks the pair: every subscription is keep-last (a reliable publisher with a
  keep-last history never waits for a slow reader; it drops its oldest sample instead, which
  the counts above then show).

Parameters (all fixed for the node's life except ``flush_period``): ``directory``,
``label``, ``budget_bytes`` (0: no limit), ``on_budget`` (``stop`` / ``rotate``),
``part_bytes`` (0: a quarter of the budget), ``topics``, ``flush_period``.
"""

from __future__ import annotations

import importlib
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSCompatibility, QoSProfile, qos_check_compatible
from std_msgs.msg import String

from sutton_rl import contract
from sutton_rl.core.config import ConfigError
from sutton_rl.mcap.completeness import StepLedger
from sutton_rl.mcap.metadata import (
    QosProfile,
    TrialLedger,
    base_metadata,
    message_definition,
    normalize_type,
    run_metadata_from_config,
    type_hash,
)
from sutton_rl.mcap.recording import BUDGET_POLICIES, Recording, RecordingConfig, RecordingError
from sutton_rl.ros import qos
from sutton_rl.ros.discovery import node_known
from sutton_rl.ros.main import output_not_written
from sutton_rl.ros.params import check_command_line, declare

DEFAULT_TOPICS = contract.STEP_TOPICS + contract.TRIAL_TOPICS + contract.VIEW_TOPICS
RUN_CONFIG_TOPIC = contract.RUN_CONFIG
#: How often topics still waiting for a publisher (to learn their type) are looked up.
DISCOVERY_PERIOD = 0.5
FLUSH_MIN, FLUSH_MAX = 0.05, 3600.0
#: Messages taken from one subscription per executor callback (simulated time) or per pass of
#: the drain at shutdown (see RecorderNode._take).
DRAIN_MAX = 256
#: Seconds between two polls of the raw subscriptions (wall-time stamps, see RecorderNode):
#: at 6,400 steps/s about 640 messages a per-step topic, far below its queue of
#: RECORDER_STEP_DEPTH (a latched topic's is qos.RECORDER_LATCHED_DEPTH).  An executor
#: wake-up cost about 1 ms here whatever it found: an idle recorder polling every 20 ms used
#: 0.05 of a core, at 0.1 s 0.01 (docs/BENCHMARKS.md).
POLL_PERIOD = 0.1
#: Messages taken from one subscription per poll: six polls' worth at 6,400 steps/s, so a
#: backlog after a stall is gone within a few polls.
POLL_MAX = 4096
#: Seconds between two looks at the polled topics' publishers (an incompatible one is logged).
PUBLISHER_CHECK_PERIOD = 1.0
#: Longest the drain at shutdown goes on while messages keep coming (a pair still running).
DRAIN_TIMEOUT_S = 2.0
#: History depth requested from the publishers of a topic outside the contract.
DISCOVERED_DEPTH = 100
#: ``contract_version`` written into a run's record when its learner announced none.
NO_VERSION = "none"


@dataclass(frozen=True)
class TopicSpec:
    """A topic to record: its namespace-relative name and its type (None: ask the graph)."""

    name: str
    type_name: str | None = None

    @classmethod
    def parse(cls, entry: str) -> TopicSpec:
        """``name`` or ``name:pkg/msg/Type``; ConfigError naming the entry otherwise."""
        name, _, typ = str(entry).partition(":")
        name = name.strip()
        if not name or name.startswith("/") or any(c.isspace() for c in name):
            raise ConfigError(f"topics[] = {entry!r} is invalid: a namespace-relative topic name "
                              "(no leading '/'), optionally ':pkg/msg/Type'")
        if typ:
            try:
                return cls(name, normalize_type(typ.strip()))
            except ValueError as exc:
                raise ConfigError(f"topics[] = {entry!r} is invalid: {exc}") from None
        topic = contract.TOPICS.get(name.rsplit("/", 1)[-1])
        return cls(name, topic.type if topic is not None else None)


@dataclass(frozen=True)
class RecorderConfig:
    """The recorder node's configuration: where to write, what to record, how often to flush."""

    recording: RecordingConfig
    topics: tuple[TopicSpec, ...] = tuple(TopicSpec.parse(t) for t in DEFAULT_TOPICS)
    flush_period: float = 1.0

    def __post_init__(self) -> None:
        if not self.topics:
            raise ConfigError("topics = [] is invalid: at least one topic to record")
        names = [t.name for t in self.topics]
        if len(set(names)) != len(names):
            raise ConfigError(f"topics = {names!r} is invalid: each topic at most once")
        if not isinstance(self.flush_period, (int, float)) or not FLUSH_MIN <= self.flush_period <= FLUSH_MAX:
            raise ConfigError(f"flush_period = {self.flush_period!r} is invalid: seconds in [{FLUSH_MIN}, {FLUSH_MAX}]")


def _qos_from_rclpy(q: Any) -> QosProfile:
    """A publisher's offered rclpy QoS as the recording's :class:`QosProfile`."""

    def name(policy: Any, default: str) -> str:
        n = getattr(policy, "name", default).lower()
        return n if n else default

    def ns(duration: Any) -> int:
        value = int(getattr(duration, "nanoseconds", 0))
        return value if value > 0 else 2**63 - 1  # 0 means "default" (infinite) in rmw

    history = name(q.history, "keep_last")
    return QosProfile(
        history=history if history in ("keep_last", "keep_all", "system_default") else "unknown",
        depth=int(q.depth),
        reliability=name(q.reliability, "reliable"),
        durability=name(q.durability, "volatile"),
        deadline_ns=ns(q.deadline),
        lifespan_ns=ns(q.lifespan),
        liveliness=name(q.liveliness, "automatic"),
        liveliness_lease_duration_ns=ns(q.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions),
    )


class _Polled(CallbackGroup):
    """A callback group the executor never waits on: its subscriptions are taken by a timer.

    One executor wake-up (building the wait set of every entity) costs far more than
    recording a message, and a lock-step pair sends a few messages at a time, so a recorder
    woken per message spent most of its time waking up (docs/BENCHMARKS.md).
    """

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        pass


_OTHER, _STEP, _SUMMARY, _TRAJECTORY = range(4)


class _Tap:
    """One recorded subscription and what recording its messages needs, looked up once."""

    __slots__ = ("sub", "topic", "type_name", "kind", "end", "step_topic", "offered", "take", "channel")

    def __init__(self, sub: Any, type_name: str, kind: int, step_topic: str | None) -> None:
        self.sub = sub
        self.topic: str = sub.topic_name
        self.type_name = type_name
        self.kind = kind
        #: A trial's last message (a ``trial_trajectory``, of any namespace): the chunk is closed after it.
        self.end = self.topic.rsplit("/", 1)[-1] == contract.TRIAL_TRAJECTORY
        self.step_topic = step_topic
        #: The publishers' offered profiles (None until the first message: they are looked up then).
        self.offered: tuple[QosProfile, ...] | None = None
        self.take = sub.handle.take_message
        #: The recording's channel (:meth:`Recording.raw_channel`), once the offered profiles are known.
        self.channel: Any = None


def _message_class(type_name: str) -> type:
    pkg, _, typ = normalize_type(type_name).split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), typ)


class RecorderNode(Node):
    """Records raw messages of the configured topics to a rosbag2-compatible MCAP file."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("recorder", **kwargs)
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        fixed = {"read_only": True}
        declare(self, "directory", "recordings", ParameterDescriptor(
            description="directory the .mcap files are written to (created if missing)", **fixed))
        declare(self, "label", "graph", ParameterDescriptor(
            description="free text naming the recording (file name prefix, 'label' metadata)", **fixed))
        declare(self, "budget_bytes", 0, ParameterDescriptor(
            description="bytes the recording may take on disk; 0: no limit",
            integer_range=[IntegerRange(from_value=0, to_value=2**62, step=1)], **fixed))
        declare(self, "on_budget", "stop", ParameterDescriptor(
            description=f"what happens at the budget: one of {sorted(BUDGET_POLICIES)}", **fixed))
        declare(self, "part_bytes", 0, ParameterDescriptor(
            description="rotate: bytes of one file part; 0: a quarter of budget_bytes",
            integer_range=[IntegerRange(from_value=0, to_value=2**62, step=1)], **fixed))
        declare(self, "topics", list(DEFAULT_TOPICS), ParameterDescriptor(
            description="namespace-relative topics to record: 'name' or 'name:pkg/msg/Type'", **fixed))
        declare(self, "flush_period", 1.0, ParameterDescriptor(
            description="seconds between forced chunk closes (durability of per-step streams)",
            floating_point_range=[FloatingPointRange(from_value=FLUSH_MIN, to_value=FLUSH_MAX, step=0.0)]))
        p = self.get_parameter
        budget = int(p("budget_bytes").value)
        part = int(p("part_bytes").value)
        self.config = RecorderConfig(
            RecordingConfig(str(p("directory").value), str(p("label").value), budget or None,
                            str(p("on_budget").value), part_bytes=part or None),
            tuple(TopicSpec.parse(t) for t in p("topics").value),
            float(p("flush_period").value))
        # The task and agent are known when the first run starts (run_config): the
        # ``sutton_rl`` record waits for them.
        self.recording = Recording.from_config(self.config.recording, base_metadata(
            mode="graph", label=self.config.recording.label), warn=self.get_logger().warning, defer_metadata=True)
        self.run_records = 0
        #: Trials received per run, against the trials each run_config announced.
        self.ledger = TrialLedger()
        #: Per-step messages recorded per trial, against what each trial summary implies.
        self.steps = StepLedger()
        # Per-step topics are taken a poll's worth at a time and written and counted together
        # (the per-message Python is most of what recording costs); message by message under
        # a budget (whose edge falls between two messages) or by simulated time (stamped one by one).
        self._batched = not self._sim_time and self.config.recording.file_limit is None
        self._run_meta: dict[int, dict[str, str]] = {}  # the latest sutton_rl.run record of each run
        #: Per run, since its latest run_config: the trials whose summary, and whose trajectory,
        #: were recorded (a re-run under the same index starts them again).
        self._whole: dict[int, tuple[set[int], set[int]]] = {}
        self._complete: set[int] = set()  # runs whose every announced trial is recorded (logged once)
        self._foreign: dict[int, str] = {}  # runs announced with another contract version: the version
        self._trajectory_topic = self.resolve_topic_name(contract.TRIAL_TRAJECTORY)
        self._closed = False
        self._summary_topic = self.resolve_topic_name(contract.TRIAL_SUMMARY)
        # The pair's per-step topics (the summary's namespace), counted by self.steps.
        self._step_topics = {self.resolve_topic_name(t): t for t in contract.STEP_TOPICS}
        self._subs: dict[str, Any] = {}
        self._taps: dict[str, _Tap] = {}  # topic name as configured -> its subscription's state
        self._types: dict[str, str] = {}  # fully-qualified topic -> type
        # Stamped by wall time (each message's DDS receive time), the raw subscriptions are
        # polled every POLL_PERIOD rather than waking the executor per message; by the node's
        # simulated clock, a message must be taken when it comes (its stamp is the clock then).
        self._polled = None if self._sim_time else _Polled()
        self._offered: dict[str, tuple[QosProfile, ...]] = {}
        self._waiting: list[TopicSpec] = []
        for spec in self.config.topics:
            base = spec.name.rsplit("/", 1)[-1]
            if spec.type_name is not None and base in contract.TOPICS:
                self._subscribe(spec.name, spec.type_name, qos.recorder_profile(base))
            else:
                self._waiting.append(spec)  # type or QoS from the publishers, once there are some
        self._run_sub = self.create_subscription(String, RUN_CONFIG_TOPIC, self._on_run_config,
                                                 qos.topic_profile(RUN_CONFIG_TOPIC))
        self._discovery = self.create_timer(DISCOVERY_PERIOD, self._discover) if self._waiting else None
        self._flush_timer = self.create_timer(self.config.flush_period, self.recording.flush)
        self._poll_timer = None if self._polled is None else self.create_timer(
            POLL_PERIOD, self._poll, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._judged: set[bytes] = set()  # publishers' endpoint gids _check_publishers has looked at
        self._check_timer = None if self._polled is None else self.create_timer(
            PUBLISHER_CHECK_PERIOD, self._check_publishers, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._discover()
        self.get_logger().info(f"recording {sorted(s.name for s in self.config.topics)} to {self.recording.path}")

    # -- subscriptions

    def _subscribe(self, name: str, type_name: str, profile: QoSProfile) -> None:
        try:
            cls = _message_class(type_name)
        except (ImportError, AttributeError, ValueError) as exc:
            self.get_logger().error(f"topic {name}: message type {type_name} is not installed ({exc}); not recorded")
            return
        try:  # prepare the schema now: the first message must not wait for the type store to load
            message_definition(type_name)
            type_hash(type_name)
        except ValueError as exc:
            self.get_logger().error(f"topic {name}: {exc}; not recorded")
            return
        # Polled, its QoS event handlers (in its callback group) are not waited on either:
        # _check_publishers logs what they would.
        sub = self.create_subscription(cls, name, lambda data, info, key=name: self._on_message(key, data, info),
                                       profile, raw=True, callback_group=self._polled)
        self._subs[name] = sub
        topic = sub.topic_name
        self._types[topic] = normalize_type(type_name)
        kind = (_STEP if topic in self._step_topics else _SUMMARY if topic == self._summary_topic
                else _TRAJECTORY if topic == self._trajectory_topic else _OTHER)
        tap = self._taps[name] = _Tap(sub, self._types[topic], kind, self._step_topics.get(topic))
        tap.offered = self._offered.get(topic)

    def _discover(self) -> None:
        """Subscribe to waiting topics whose publishers have appeared (their type and QoS)."""
        if not self._waiting:
            return
        advertised = dict(self.get_topic_names_and_types())
        still = []
        for spec in self._waiting:
            fq = self.resolve_topic_name(spec.name)
            pubs = self.get_publishers_info_by_topic(fq)
            types = [spec.type_name] if spec.type_name else advertised.get(fq, [])
            if not pubs or not types:
                still.append(spec)
                continue
            offered = [_qos_from_rclpy(i.qos_profile) for i in pubs]
            # A best-effort (or volatile) publisher would not match a reliable (or transient local) reader.
            wanted = contract.Qos(
                "reliable" if all(q.reliability == "reliable" for q in offered) else "best_effort",
                "transient_local" if all(q.durability == "transient_local" for q in offered) else "volatile",
                DISCOVERED_DEPTH)
            self._offered[fq] = tuple(offered)
            self._subscribe(spec.name, types[0], qos.profile(wanted))
        self._waiting = still
        if not still and self._discovery is not None:
            self._discovery.cancel()

    def _check_publishers(self) -> None:
        """Warn once of each publisher of a polled topic whose messages cannot reach this recorder.

        rclpy's default QoS event callbacks would say it, but an event in the wait set wakes a
        Fast DDS wait set on every message (counted: ~900 wake-ups a second while a pair ran,
        ~45 of them with a timer ready; most of the recorder's CPU), so the graph is looked at instead.
        """
        for tap in self._taps.values():
            for info in self.get_publishers_info_by_topic(tap.topic):
                gid = bytes(info.endpoint_gid)
                # The graph may know an endpoint a moment before its node's name: look again then.
                if gid in self._judged or not node_known(info):
                    continue
                self._judged.add(gid)
                who = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                try:
                    other_type = normalize_type(info.topic_type) != tap.type_name
                except ValueError:  # not a ROS message type name at all (a bare DDS type, an action's)
                    other_type = True
                if other_type:
                    why = f"publishes {info.topic_type}, recorded as {tap.type_name}"
                else:
                    compatible, reason = qos_check_compatible(info.qos_profile, tap.sub.qos_profile)
                    if compatible != QoSCompatibility.ERROR:
                        continue
                    why = f"offers an incompatible QoS ({reason.removeprefix('ERROR: ').strip().rstrip(';')})"
                self.get_logger().warning(f"publisher of {tap.topic} in {who} {why}: its messages are not recorded")

    def _on_message(self, key: str, data: bytes, info: dict[str, int]) -> None:
        """The executor's callback (simulated time): record the message, then what is queued behind it."""
        tap = self._taps[key]
        if self._record(tap, data, info):
            # One executor wake-up costs far more than recording a message, so the messages
            # already queued on this subscription are taken here too, up to DRAIN_MAX.
            self._take(tap, DRAIN_MAX - 1)

    def _poll(self) -> None:
        """The poll timer (wall time): take what is queued on every raw subscription, up to POLL_MAX each.

        A trial's summary and trajectory are taken one of each in turn, in the order the learner
        publishes them, so that the trajectory (which closes the chunk) closes it on its own
        trial's summary: a kill between two chunks never leaves a summary without its trajectory.
        """
        trial = [t for t in self._taps.values() if t.kind in (_SUMMARY, _TRAJECTORY)]
        trial.sort(key=lambda t: t.kind != _SUMMARY)
        for tap in self._taps.values():
            if tap not in trial:
                self._take(tap, POLL_MAX)
        for _ in range(POLL_MAX):
            if not sum(self._take(tap, 1) for tap in trial):
                break

    def _take(self, tap: _Tap, limit: int) -> int:
        """Take and record up to ``limit`` messages queued on ``tap``'s subscription; returns how many."""
        if tap.kind == _STEP and self._batched and tap.channel is not None:
            return self._take_steps(tap, limit)
        n = 0
        take, cls = tap.take, tap.sub.msg_type
        with tap.sub.handle:
            while n < limit:
                taken = take(cls, True)
                if taken is None:
                    break
                n += 1
                if not self._record(tap, *taken):
                    break
        return n

    def _take_steps(self, tap: _Tap, limit: int) -> int:
        """:meth:`_take` of a per-step topic: up to ``limit`` messages taken, then written and counted together."""
        datas: list[bytes] = []
        recvs: list[int] = []
        srcs: list[int] = []
        take, cls = tap.take, tap.sub.msg_type
        with tap.sub.handle:
            while len(datas) < limit:
                taken = take(cls, True)
                if taken is None:
                    break
                data, info = taken
                recv = info.get("received_timestamp") or time.time_ns()
                datas.append(data)
                recvs.append(recv)
                srcs.append(info.get("source_timestamp") or recv)
        if datas and self.recording.write_raw_batch(tap.channel, datas, recvs, srcs):
            self.steps.saw_steps(tap.step_topic, datas)  # type: ignore[arg-type]
        return len(datas)

    def _record(self, tap: _Tap, data: bytes, info: dict[str, int]) -> bool:
        """Record one raw message of ``tap``; False if its type cannot be recorded (logged)."""
        channel = tap.channel
        if channel is None:  # the publishers' profiles, as rosbag2 stores them, on first message
            if tap.offered is None:
                tap.offered = self._offered[tap.topic] = tuple(
                    _qos_from_rclpy(i.qos_profile) for i in self.get_publishers_info_by_topic(tap.topic))
                # When a publisher is matched late (DDS discovery), what it sent before is not recorded.
                self.get_logger().info(f"first message on {tap.topic}")
            try:
                channel = tap.channel = self.recording.raw_channel(tap.topic, tap.type_name, tap.offered or None)
            except ValueError as exc:  # a type the recording cannot describe: log, keep going
                self.get_logger().error(f"topic {tap.topic}: not recorded: {exc}")
                return False
        if self._sim_time:  # as ``ros2 bag record --use-sim-time``: the node's clock (a pair's /clock)
            recv = self.get_clock().now().nanoseconds
        else:
            recv = info.get("received_timestamp") or time.time_ns()
        src = info.get("source_timestamp") or recv
        kind = tap.kind
        # A trial whose summary or trajectory is not written is named in the recording's lost trials.
        trial = _trial_key(data) if kind == _SUMMARY or kind == _TRAJECTORY else None
        if self.recording.write_raw_to(channel, data, recv, src, tap.end, trial):
            if kind == _STEP:
                self.steps.saw_step(tap.step_topic, data)  # type: ignore[arg-type]
            elif kind == _SUMMARY:
                self._saw_summary(data)
            elif kind == _TRAJECTORY:
                self._saw_trajectory(data)
        return True

    def _saw_summary(self, data: bytes) -> None:
        """Note a recorded trial summary in the ledgers (its ``[run, trial]``, its steps)."""
        try:
            values = contract.multiarray_data(data)
        except ValueError:
            return  # recorded as it came; the reader reports it
        key = contract.trial_key(values)
        if key is not None:
            self.ledger.saw(*key)
            self.steps.saw_summary(values)
            self._note_whole(key, 0)

    def _saw_trajectory(self, data: bytes) -> None:
        try:
            key = contract.trial_key(contract.multiarray_data(data))
        except ValueError:
            return
        if key is not None:
            self._note_whole(key, 1)

    def _note_whole(self, key: tuple[int, int], which: int) -> None:
        run, trial = key
        self._whole.setdefault(run, (set(), set()))[which].add(trial)
        self._check_complete(run)

    def _check_complete(self, run: int) -> None:
        """Say once when every trial run ``run`` announced has its summary and trajectory here.

        Then the recorder can be stopped without losing a trial of that run (a user, or a
        test, waits for this line rather than for a guess at how long delivery takes).  No
        line for a run of ``trials = 0`` (it has no end to reach) or one stopped early.
        """
        n = self.ledger.announced(run)
        summaries, trajectories = self._whole.get(run, ((), ()))
        if (run in self._complete or n == 0 or len(summaries) < n or len(trajectories) < n
                or not all(k in summaries and k in trajectories for k in range(n))):
            return
        self._complete.add(run)
        if self.context.ok():
            foreign = self._foreign.get(run)
            self.get_logger().info(
                f"run {run}: all {n} trials recorded (trial_summary and trial_trajectory)"
                + (f"; its learner's contract version is {foreign}: left out when the file is read" if foreign else ""))

    def _on_run_config(self, msg: String) -> None:
        try:
            cfg = json.loads(msg.data)
            if not isinstance(cfg, dict) or "run" not in cfg:
                raise ValueError("a JSON object with a 'run' key is expected")
            run = int(cfg["run"])
            trials = int(cfg.get("trials", 0))
        except (ValueError, TypeError) as exc:
            self.get_logger().error(f"{RUN_CONFIG_TOPIC}: bad message dropped ({exc}): {msg.data[:200]!r}")
            return
        found = cfg.get(contract.VERSION_KEY)
        foreign = None
        try:
            contract.check_version(found, f"{RUN_CONFIG_TOPIC} of run {run}")
        except contract.ContractVersionError as exc:
            self.get_logger().error(f"{exc}: its trials are recorded, and left out when the file is read")
            foreign = NO_VERSION if found is None else str(found)
        mapping = run_metadata_from_config(cfg)
        mapping[contract.VERSION_KEY] = NO_VERSION if found is None else str(found)
        # The first run's configuration completes the header; the header keeps the recorder's own version.
        self.recording.set_metadata({k: v for k, v in mapping.items() if k != contract.VERSION_KEY})
        if run in self.ledger.runs:
            # The run again under its index (a re-run, a retry): its trials come again. On a
            # first announce nothing is cleared: a late recorder may get the trials before it.
            self._whole.pop(run, None)
            self._complete.discard(run)
        self.ledger.announce(run, trials)
        if foreign is not None:
            self._foreign[run] = foreign
        else:
            self._foreign.pop(run, None)
        self._check_complete(run)
        self._run_meta[run] = {**self.recording.metadata, **mapping}
        if self.recording.write_run_metadata(run, self._run_meta[run]):
            self.run_records += 1

    def _on_set_parameters(self, params: Sequence[Parameter]) -> SetParametersResult:
        for prm in params:
            if prm.name == "flush_period":
                v = prm.value
                if not isinstance(v, (int, float)) or not FLUSH_MIN <= v <= FLUSH_MAX:
                    return SetParametersResult(successful=False,
                                               reason=f"flush_period = {v!r}: seconds in [{FLUSH_MIN}, {FLUSH_MAX}]")
                self._flush_timer.cancel()
                self._flush_timer = self.create_timer(float(v), self.recording.flush)
        return SetParametersResult(successful=True)

    def drain(self, timeout_s: float = DRAIN_TIMEOUT_S) -> int:
        """Record every message still queued on the subscriptions (before closing); returns how many.

        Passes over all subscriptions until one takes nothing (a pair still running keeps
        them filling: then it stops after ``timeout_s``).
        """
        taken_total = 0
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self._run_sub.handle:
                got = self._run_sub.handle.take_message(self._run_sub.msg_type, False)
            taken = 0
            if got is not None:
                taken += 1
                self._on_run_config(got[0])
            for tap in self._taps.values():
                taken += self._take(tap, DRAIN_MAX)
            taken_total += taken
            if not taken:
                break
        return taken_total

    def report(self) -> list[str]:
        """One line per run: its per-step messages recorded against those its trials imply."""
        return [self.steps.run(run).describe() for run in self.steps.runs]

    def close(self) -> None:
        """Write each run's ``missing_trials`` and per-step counts, log them, finish the recording (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for run in sorted(set(self.ledger.runs) | set(self.steps.runs)):
            keys = self.ledger.keys(run) if run in self.ledger.runs else {}
            counts = self.steps.run(run)
            self.recording.write_run_metadata(run, {**self._run_meta.get(run, {}), **keys, **counts.keys()})
            if self.context.ok():  # rosout is gone after a shutdown
                (self.get_logger().warning if counts.missing else self.get_logger().info)(counts.describe())
        if self.steps.unkeyed and self.context.ok():
            self.get_logger().warning(f"{self.steps.unkeyed} per-step messages had no (trial, step) key: recorded, "
                                      "not counted")
        self.recording.close()
        if self.recording.failed is not None:  # the disk failed it: the file is closed, and says it lost trials
            output_not_written(self, self.recording.lost_line() or f"recording {self.recording.path}: "
                               f"{self.recording.failed}", log=False)

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def _trial_key(data: bytes) -> tuple[int, int] | None:
    """``(run, trial)`` of a serialized trial summary or trajectory, or None if it has none."""
    try:
        return contract.trial_key(contract.multiarray_data(data))
    except ValueError:
        return None


def _usage() -> str:
    # Not the module docstring: that is gone under ``python -OO``.
    rows = "\n".join(f"  -p {name}:=..." for name in (
        "directory", "label", "budget_bytes", "on_budget", "part_bytes", "topics", "flush_period"))
    return (
        "usage: sutton-rl record [--ros-args -p NAME:=VALUE ... -r __ns:=/NS]\n\n"
        "Records a pair's topics, as they crossed the wire, to a rosbag2-compatible MCAP file\n"
        "(docs/RECORDING.md); SIGINT or SIGTERM closes the file cleanly.\n"
        f"parameters:\n{rows}\n"
        "(see 'ros2 param describe' or the module docstring of sutton_rl.ros.recorder)"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the recorder until SIGINT / SIGTERM; the file is then closed cleanly."""
    args = list(sys.argv[1:] if argv is None else argv)
    refused = check_command_line("sutton-rl record", args, _usage)
    if refused is not None:
        return refused
    from sutton_rl.ros.main import run_node

    # destroy_node closes the recording, after run_node stopped the spinning.
    return run_node("sutton-rl record", args, lambda ctx: RecorderNode(context=ctx), SingleThreadedExecutor,
                    finish=lambda node: node.drain(), errors=(ConfigError, RecordingError))


if __name__ == "__main__":
    raise SystemExit(main())
