"""The topic contract between a plant and the learner: the one source of every fact of it.

Names, message types, header layouts and offsets, status and end codes, QoS profiles and
the CDR codec of the contract's messages live here as plain data (standard library and
numpy only: no rclpy, so the core, the recorder's MCAP path and the offline analysis can
use it). The ROS layer builds its ``QoSProfile`` objects from :data:`TOPICS`
(:mod:`sutton_rl.ros.qos`); ``docs/TOPICS.md``'s contract tables are checked
against :func:`topics_table` by a test.

A **plant** serves ``reset`` and publishes ``reward`` then ``state`` for each action it
applies; the **learner** publishes ``action`` and, per trial, ``trial_summary`` and
``trial_trajectory`` (see ``docs/TOPICS.md`` for the order of a step, the timing modes
and the faults).

:data:`CONTRACT_VERSION` changes whenever a field, a code, a QoS or the way random
streams are drawn changes; it is written into every learner's ``run_config``, every MCAP
recording's metadata and every sweep journal, and a journal or recording of another
version is refused (:func:`check_version`), never mixed in.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

#: Version of this contract (wire, records, metadata keys, streams).  1 was the unversioned
#: contract of sutton_rl 0.1 (key ``episodes``); 2 names trials ``trials`` and versions itself;
#: 3 adds ``clamped`` to ``trial_summary`` (states clamped into the tile bounds); 4 adds the
#: end code ``diverged`` (a non-finite TD error or weight ends the run); 5 adds ``plant_trial``
#: and ``overridden`` to ``trial_summary``, the overridden steps to the ``trial_trajectory``
#: header, the per-step completeness keys of a recording (:data:`STEP_COUNTS_KEY`), and keeps
#: 10,000 per-step messages for a slow reader (:data:`STEP_DEPTH`, was 100).
CONTRACT_VERSION = 5
#: Where the version is written: metadata / run_config / journal key.
VERSION_KEY = "contract_version"


class ContractVersionError(ValueError):
    """A recording, journal or message of another contract version; the message names both."""


def check_version(found: object, where: str) -> None:
    """Refuse ``found`` (a version read from ``where``) unless it is :data:`CONTRACT_VERSION`."""
    try:
        value = int(str(found))
    except (TypeError, ValueError):
        value = None
    if value != CONTRACT_VERSION:
        shown = "none (written before contracts were versioned: version 1)" if found is None else repr(found)
        raise ContractVersionError(
            f"{where}: contract version {shown}, this sutton_rl speaks version {CONTRACT_VERSION}; "
            "not mixed in (rerun it, or read it with the sutton_rl that wrote it)")


# ============================================================================= QoS


@dataclass(frozen=True)
class Qos:
    """A QoS profile as plain data: what a publisher of the contract offers."""

    reliability: str  # "reliable" | "best_effort"
    durability: str  # "volatile" | "transient_local"
    depth: int  # keep-last history depth
    history: str = "keep_last"

    def describe(self) -> str:
        """E.g. ``reliable, transient local, keep last 100`` (the docs' wording)."""
        return f"{self.reliability.replace('_', ' ')}, {self.durability.replace('_', ' ')}, keep last {self.depth}"


#: Per-step history depth: how many of its latest per-step messages a publisher keeps for a
#: reader that has not acknowledged them yet.  A lock-step pair has one message in flight,
#: but a recorder that stalls (a loaded machine: measured stalls of a few hundred ms) misses
#: every message its publishers dropped from their history meanwhile.  100 lost 3,348 of
#: 27,411 per-step messages of a 60-trial mountain-car pair on this project's loaded 2-core
#: machine, 1,000 still lost 479 of 23,257 in the demo beside a second pair and a CPU hog,
#: 10,000 (about 3 s of a pair at ~3,000 steps/s) lost none (docs/BENCHMARKS.md).  A
#: keep-last publisher never waits for a reader: a recorder that falls further behind loses
#: the oldest messages, and its recording counts them (docs/RECORDING.md).  The depth is a
#: bound, not an allocation: peak RSS of a recorded pair's processes grew by ~3 MB (measured).
STEP_DEPTH = 10000
#: Per-trial history depth (``trial_summary``, ``trial_trajectory``): a subscriber that
#: joins late (a recorder started mid-run) still receives the last ``TRIAL_DEPTH`` trials.
TRIAL_DEPTH = 100
#: A recorder's own queue per per-step topic (reader-side history: it does not change which
#: publishers match): as deep as the publishers', so what they resend after a stall fits.
RECORDER_STEP_DEPTH = STEP_DEPTH

#: A reader's own queue (reader-side history: it does not change which publishers match) for
#: the per-step topics a pair reads: the plant's ``action``, the learner's ``state`` and
#: ``reward``.  Deep enough that a flood of stale or malformed messages (10 k/s measured,
#: benchmarks/bench_flood.py), filtered at a few microseconds each, does not push the one
#: message that matters out of the queue before it is read.
STEP_READER_DEPTH = 1000

STEP_QOS = Qos("reliable", "volatile", STEP_DEPTH)
TRIAL_QOS = Qos("reliable", "transient_local", TRIAL_DEPTH)
#: Latched: a late subscriber gets the latest message (``weights``, ``run_config``).
LATCHED_QOS = Qos("reliable", "transient_local", 1)


# ============================================================================= names and types

FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
INT64_MULTI_ARRAY = "std_msgs/msg/Int64MultiArray"
STRING = "std_msgs/msg/String"
IMAGE = "sensor_msgs/msg/Image"
TRIGGER = "std_srvs/srv/Trigger"

STATE, REWARD, ACTION = "state", "reward", "action"
TRIAL_SUMMARY, TRIAL_TRAJECTORY, WEIGHTS, RUN_CONFIG = "trial_summary", "trial_trajectory", "weights", "run_config"
RESET, START_RUN, STOP_RUN = "reset", "start_run", "stop_run"
VALUE_IMAGE, VALUE_IMAGE_SCALED, LEARNING_CURVE = "value_image", "value_image_scaled", "learning_curve"


@dataclass(frozen=True)
class Topic:
    """One topic of the contract (names are relative: namespaces and remapping apply)."""

    name: str
    type: str
    qos: Qos
    publisher: str  # "plant" | "learner"
    content: str  # what ``data`` holds, for the docs table


@dataclass(frozen=True)
class Service:
    """One service of the contract."""

    name: str
    type: str
    server: str
    content: str


TOPICS: dict[str, Topic] = {t.name: t for t in (
    Topic(STATE, FLOAT64_MULTI_ARRAY, STEP_QOS, "plant", "`[trial, step, status, applied_action, x…]`"),
    Topic(REWARD, FLOAT64_MULTI_ARRAY, STEP_QOS, "plant", "`[trial, step, r]`"),
    Topic(ACTION, INT64_MULTI_ARRAY, STEP_QOS, "learner", "`[trial, step, a]`"),
    Topic(TRIAL_SUMMARY, FLOAT64_MULTI_ARRAY, TRIAL_QOS, "learner",
          "`[run, trial, steps, return, end, clamped, plant_trial, overridden]`"),
    Topic(TRIAL_TRAJECTORY, FLOAT64_MULTI_ARRAY, TRIAL_QOS, "learner",
          "`[run, trial, overridden steps…, rows…]`, `data_offset` 2 + overridden"),
    Topic(WEIGHTS, FLOAT64_MULTI_ARRAY, LATCHED_QOS, "learner", "`[run, trial, w…]`, `data_offset` 2"),
    Topic(RUN_CONFIG, STRING, LATCHED_QOS, "learner", "JSON of the run's configuration"),
    Topic(VALUE_IMAGE, IMAGE, LATCHED_QOS, "learner",
          "cost-to-go `-max_a Q` on a grid over two state dimensions, `32FC1`, row 0 the top (see below)"),
    Topic(VALUE_IMAGE_SCALED, IMAGE, LATCHED_QOS, "learner",
          "`value_image` scaled to `16UC1`: 0 its lowest cost-to-go, 65535 its highest (see below)"),
    Topic(LEARNING_CURVE, FLOAT64_MULTI_ARRAY, LATCHED_QOS, "learner",
          "the run's trial summaries so far, one row each: `[trial × field]`"),
)}
#: The per-step topics (recorded in graph mode; the trial topics are recorded always).
STEP_TOPICS = (STATE, REWARD, ACTION)
#: The per-trial topics.
TRIAL_TOPICS = (TRIAL_SUMMARY, TRIAL_TRAJECTORY, WEIGHTS)
#: The views of learning (for rviz, rqt, Foxglove): the value images on every ``weights``
#: message, ``learning_curve`` after trials.  A recorder node records them by default;
#: the runner's and the sweeps' recordings leave them out (their cost stays as it was).
VIEW_TOPICS = (VALUE_IMAGE, VALUE_IMAGE_SCALED, LEARNING_CURVE)
#: ``value_image``: the image's encoding, the grid points per axis (``analyze``'s default grid),
#: and the ``frame_id`` it carries.  Pixel ``(r, c)`` is ``-max_a Q`` at ``x_{d1} = ys[grid-1-r]``,
#: ``x_{d0} = xs[c]`` (:mod:`sutton_rl.results.value`): row 0 is the top, the highest ``x_{d1}``,
#: so the image shows the heat map of ``analyze`` as drawn (the second dimension upward).
VALUE_ENCODING = "32FC1"
VALUE_GRID = 50
VALUE_FRAME = "value"
#: ``value_image_scaled``: the pixels as ``16UC1``, 0 to ``SCALED_MAX`` the image's lowest to highest
#: finite cost (:func:`sutton_rl.results.value.scaled_image`): Foxglove colour-maps 16-bit images only.
SCALED_ENCODING, SCALED_MAX = "16UC1", 65535
#: The NumPy dtype (little endian) of each image encoding the contract writes.
IMAGE_ENCODINGS: dict[str, str] = {VALUE_ENCODING: "<f4", SCALED_ENCODING: "<u2"}
#: ``learning_curve``: its dimension labels (``layout.dim``), rows are ``SUMMARY_FIELDS``.
LEARNING_CURVE_LABELS = ("trial", "field")
#: ``learning_curve`` (the whole curve) after each of a run's first ``CURVE_EVERY_TRIAL`` trials,
#: then at most every ``CURVE_PERIOD_S`` of steady time and after the run's last trial.
CURVE_EVERY_TRIAL, CURVE_PERIOD_S = 1000, 1.0

SERVICES: dict[str, Service] = {s.name: s for s in (
    Service(RESET, TRIGGER, "plant", "draws a start state, publishes `state [k, 0, 0, -1, x…]`, answers `trial=k`"),
    Service(START_RUN, TRIGGER, "learner", "start a run with the current parameters"),
    Service(STOP_RUN, TRIGGER, "learner", "stop the run (the trial in progress is reported aborted)"),
)}


# ============================================================================= layouts and codes

#: ``state`` data: ``[trial, step, status, applied_action, x_0 … x_{n-1}]``.
STATE_TRIAL, STATE_STEP, STATE_STATUS, STATE_APPLIED = 0, 1, 2, 3
STATE_HEADER = 4  # x starts here
#: ``reward`` data: ``[trial, step, r]``.
REWARD_TRIAL, REWARD_STEP, REWARD_VALUE = 0, 1, 2
REWARD_LEN = 3
#: ``action`` data: ``[trial, step, a]``.
ACTION_TRIAL, ACTION_STEP, ACTION_VALUE = 0, 1, 2
ACTION_LEN = 3
#: ``applied_action`` of a start state (no action led there).
NO_ACTION = -1

#: ``status`` of a ``state``: running, terminated (the goal: the state is terminal),
#: truncated by the plant (a time or safety limit: the state is not terminal).
STATUS_RUNNING, STATUS_TERMINATED, STATUS_TRUNCATED = 0, 1, 2
STATUS_NAMES: dict[int, str] = {STATUS_RUNNING: "running", STATUS_TERMINATED: "terminated",
                                STATUS_TRUNCATED: "truncated"}

#: ``end`` of a trial summary: the goal, truncated (the learner's ``max_steps`` or the
#: plant), aborted (the plant went silent: no update for the missing transition),
#: diverged (a TD error or a weight became inf/NaN: the run ends with this trial; an
#: overflowing TD error is not applied; see :mod:`sutton_rl.core.kernel`).
END_GOAL, END_TRUNCATED, END_ABORTED, END_DIVERGED = 1, 2, 3, 4
END_NAMES: dict[int, str] = {END_GOAL: "goal", END_TRUNCATED: "truncated", END_ABORTED: "aborted",
                             END_DIVERGED: "diverged"}

#: ``trial_summary`` data, in order.  ``clamped``: the trial's non-terminal states whose
#: observation the learner clamped into its tile bounds (0 for the runner: its plants
#: never leave their bounds).  ``plant_trial``: the plant's trial index, the ``trial`` of the
#: trial's ``state``/``reward``/``action`` messages (:data:`NO_PLANT_TRIAL` for a trial that
#: never began; the runner's plants count from 0 per run, so there it is ``trial``).
#: ``overridden``: the steps whose action the plant applied was not the one the learner chose
#: (a real-time plant's ``safe_action`` or an older action; always 0 in lock-step).
SUMMARY_FIELDS = ("run", "trial", "steps", "return", "end", "clamped", "plant_trial", "overridden")
#: ``plant_trial`` of a trial aborted before its start state came.
NO_PLANT_TRIAL = -1
#: ``trial_trajectory`` and ``weights`` data start with ``[run, trial]``; a trajectory's header
#: then lists its ``overridden`` steps (the rows whose action column is the plant's choice, not
#: the learner's), so its ``layout.data_offset`` is ``TRIAL_HEADER + overridden``.
TRIAL_HEADER = 2


def trial_key(data: Sequence[float] | np.ndarray) -> tuple[int, int] | None:
    """``(run, trial)`` of a trial message's data (its first two numbers), or None unless both
    are whole numbers >= 0: what a recorder or reader may count a hostile message by."""
    if len(data) < TRIAL_HEADER:
        return None
    run, trial = float(data[0]), float(data[1])
    if not (0 <= run <= 2**53 and 0 <= trial <= 2**53 and run.is_integer() and trial.is_integer()):
        return None  # also for NaN and inf
    return int(run), int(trial)

#: After a plant's endpoints first appear to a client (the learner, ``TopicEnv``,
#: ``check-plant``), it waits this long before its first ``reset``: DDS discovery is not
#: symmetric, so a writer seen from the client's side may not yet know the client's reader,
#: and a start state or reset answer sent into that gap is lost.  Measured: a learner that
#: called at once lost trial 0 of a fresh pair (the plant logged "failed to send response
#: (timeout)") on a loaded machine.  Later resets of a plant that stays matched do not wait.
DISCOVERY_SETTLE_S = 1.0

def writer_ids_text(ids: Iterable[bytes]) -> str:
    """DDS endpoint ids as the learner's ``replaced_writers`` parameter takes them: hex, comma-separated."""
    return ",".join(sorted(bytes(i).hex() for i in ids))


def parse_writer_ids(text: str) -> frozenset[bytes]:
    """The ids of :func:`writer_ids_text`'s text; a part that is no hex names no writer and is skipped."""
    out = set()
    for part in text.split(","):
        try:
            out.add(bytes.fromhex(part.strip()))
        except ValueError:
            continue
    return frozenset(i for i in out if i)


#: The learner resends its last action after this long without the step's reply (and again
#: each such interval, until ``plant_timeout`` aborts the trial): a lost message then costs a
#: resend interval, not a trial.  See :func:`resend_after`.
RESEND_AFTER_S = 0.25


def resend_after(plant_timeout: float) -> float:
    """Seconds of silence after which a learner with ``plant_timeout`` resends its last action.

    ``min(RESEND_AFTER_S, plant_timeout / 4)``: well under the timeout, so several resends
    are tried before a trial is given up.
    """
    return min(RESEND_AFTER_S, float(plant_timeout) / 4.0)


#: A ``reset`` answered (or its start state published) later than this fraction of the
#: learner's ``plant_timeout`` is a warning of ``check-plant``'s ``reset_latency`` rule (its
#: ``timeout`` stands for ``plant_timeout``), later than the whole of it a failure: the
#: learner aborts such a trial, and a plant this close to it loses trials on a loaded machine.
RESET_LATENCY_WARN_FRACTION = 0.5

#: A lock-step plant re-publishes a step's reward and state for a duplicate of the action that
#: led there at most once per this many seconds (a flood of replayed duplicates is not amplified).
REPUBLISH_MIN_INTERVAL_S = 0.05

#: Per-step completeness of a recording (``sutton_rl.run`` metadata keys a recorder writes at
#: close, docs/RECORDING.md): per trial of the run, the per-step messages recorded against the
#: ones its summary implies (``steps + 1`` states, ``steps`` rewards, ``steps`` actions; each
#: ``(trial, step)`` counted once, so a resend or a republished reply is not counted twice).
#: ``step_messages`` is JSON ``{"columns": STEP_COUNT_COLUMNS, "rows": [[...], ...]}``, one row
#: per trial; the two totals are integers.
STEP_COUNTS_KEY = "step_messages"
STEP_RECORDED_KEY = "step_messages_recorded"
STEP_IMPLIED_KEY = "step_messages_implied"
STEP_COUNT_COLUMNS = ("trial", "plant_trial", "state", "state_implied", "reward", "reward_implied",
                      "action", "action_implied")


def implied_steps(topic: str, steps: int) -> range:
    """The ``step`` keys of ``topic`` (``state``, ``reward``, ``action``) a trial of ``steps`` steps has.

    States ``0 … steps``, rewards ``1 … steps`` (none for the start state), actions
    ``0 … steps - 1`` (none at the last state).  A trial that never began
    (``plant_trial`` :data:`NO_PLANT_TRIAL`) implies none: its caller checks that.
    """
    n = max(0, int(steps))
    if topic == STATE:
        return range(0, n + 1)
    if topic == REWARD:
        return range(1, n + 1)
    if topic == ACTION:
        return range(0, n)
    raise ValueError(f"{topic!r} is not a per-step topic ({', '.join(STEP_TOPICS)})")


#: The ``reset`` answer's message: ``trial=<k>``.
RESET_PREFIX = "trial="


def reset_answer(trial: int) -> str:
    """The ``message`` a plant's ``reset`` answers with for trial ``trial``."""
    return f"{RESET_PREFIX}{int(trial)}"


def parse_reset_answer(message: str) -> int:
    """The trial index of a ``reset`` answer; ``ValueError`` (one line) if it is not ``trial=<k>``."""
    text = str(message).strip()
    if not text.startswith(RESET_PREFIX):
        raise ValueError(f"reset answered {text[:60]!r}; expected 'trial=<k>'")
    try:
        k = int(text[len(RESET_PREFIX):])
    except ValueError:
        raise ValueError(f"reset answered {text[:60]!r}; expected 'trial=<k>' with an integer k") from None
    if k < 0:
        raise ValueError(f"reset answered trial {k}; expected k >= 0")
    return k


# ============================================================================= CDR codec

_CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: plain CDR, little endian
_CDR_LE_NO_DIMS = _CDR_LE + b"\x00\x00\x00\x00"  # ... and layout.dim = []
_U32 = struct.Struct("<I")
_U32X2 = struct.Struct("<II")

#: ``(label, size, stride)`` per dimension of a ``std_msgs/MultiArrayLayout``.
Dims = tuple[tuple[str, int, int], ...]


def encode_multiarray(data: np.ndarray, dims: Dims = (), data_offset: int = 0, dtype: str = "<f8") -> bytes:
    """CDR bytes of a ``Float64MultiArray`` (``dtype`` ``<f8``) or ``Int64MultiArray`` (``<i8``).

    Byte-identical to rclpy's and rosbags' serializers (tested). Alignment counts from the
    end of the 4-byte encapsulation header; ``data`` is 8-aligned only when it has elements.
    """
    out = bytearray(_CDR_LE)
    out += _U32.pack(len(dims))
    for label, size, stride in dims:
        raw = label.encode() + b"\0"
        out += _U32.pack(len(raw))
        out += raw
        out += bytes(-(len(out) - 4) % 4)
        out += _U32X2.pack(size, stride)
    arr = np.ascontiguousarray(data, dtype=dtype).ravel()
    out += _U32X2.pack(data_offset, arr.size)
    if arr.size:
        out += bytes(-(len(out) - 4) % 8)
        out += memoryview(arr).cast("B")
    return bytes(out)


def decode_multiarray(buf: bytes | memoryview, kind: str = "f8") -> tuple[Dims, int, np.ndarray]:
    """``(dims, data_offset, data)`` of a CDR ``Float64MultiArray`` (``kind`` ``f8``) or ``Int64MultiArray`` (``i8``).

    ``data`` is a read-only view into ``buf``. Raises ``ValueError`` (one line) on a
    malformed message: a decoder for bytes from the wire or a damaged file.
    """
    mv = memoryview(buf)
    if len(mv) < 8:
        raise ValueError(f"a CDR message of {len(mv)} bytes is too short for a multi-array")
    if mv[0] != 0 or mv[1] not in (0, 1):
        raise ValueError(f"unsupported CDR encapsulation 0x{bytes(mv[:2]).hex()} (expected plain CDR)")
    e = "<" if mv[1] == 1 else ">"
    u32 = struct.Struct(e + "I")
    pos = 4

    def align(p: int, a: int) -> int:
        return 4 + -(-(p - 4) // a) * a

    def read_u32() -> int:
        nonlocal pos
        pos = align(pos, 4)
        if pos + 4 > len(mv):
            raise ValueError("the CDR message ends inside its layout")
        (v,) = u32.unpack_from(mv, pos)
        pos += 4
        return v

    dims = []
    n_dims = read_u32()
    if n_dims > len(mv):
        raise ValueError(f"the CDR message announces {n_dims} dimensions in {len(mv)} bytes")
    for _ in range(n_dims):
        n = read_u32()
        if n < 1 or pos + n > len(mv):
            raise ValueError("the CDR message ends inside a dimension label")
        label = bytes(mv[pos: pos + n - 1]).decode("utf-8", "replace")
        pos += n
        size = read_u32()
        stride = read_u32()
        dims.append((label, size, stride))
    data_offset = read_u32()
    count = read_u32()
    if count:
        pos = align(pos, 8)
    if pos + 8 * count > len(mv):
        raise ValueError(f"the CDR message holds fewer than its {count} values")
    data = np.frombuffer(mv, dtype=e + kind, count=count, offset=pos)
    return tuple(dims), data_offset, data


def multiarray_data(raw: bytes, kind: str = "f8") -> np.ndarray:
    """Only the ``data`` of a serialized multi-array: the per-step fast path.

    The contract's per-step messages have an empty layout, so ``data`` starts at a fixed
    offset (4 bytes encapsulation, 4 dim count, 4 data_offset, 4 length, 4 padding);
    anything else goes through :func:`decode_multiarray`. ``ValueError`` if malformed.
    """
    if raw[:8] == _CDR_LE_NO_DIMS and len(raw) >= 16:
        n = int.from_bytes(raw[12:16], "little")
        if n == 0:
            return np.zeros(0, dtype=kind)
        if len(raw) >= 20 + 8 * n:
            return np.frombuffer(raw, dtype="<" + kind, count=n, offset=20)
    return decode_multiarray(raw, kind)[2]


_I64X3 = struct.Struct("<3q")
_ACTION_HEAD = _CDR_LE_NO_DIMS + b"\x00\x00\x00\x00" + b"\x03\x00\x00\x00"  # data_offset 0, 3 values


def action_triple(raw: bytes) -> tuple[int, int, int] | None:
    """``(trial, step, a)`` of a serialized ``action`` (Int64MultiArray), or None if it is not 3 numbers.

    The plant's filter on the hot path: a few hundred nanoseconds per message, so a flood of
    stale or malformed actions is dropped faster than it arrives.  ``ValueError`` only for
    bytes that are no CDR multi-array at all.
    """
    if len(raw) == 44 and raw[:16] == _ACTION_HEAD:
        return _I64X3.unpack_from(raw, 20)  # type: ignore[return-value]
    data = multiarray_data(raw, "i8")
    if len(data) != ACTION_LEN:
        return None
    return int(data[0]), int(data[1]), int(data[2])


_F64X3 = struct.Struct("<3d")
_ACTION_PREFIX = _ACTION_HEAD + b"\x00\x00\x00\x00"  # + 4 bytes of padding: data is 8-aligned at offset 20


def encode_action(trial: int, step: int, action: int) -> bytes:
    """CDR bytes of ``action [trial, step, action]``: :func:`encode_multiarray`'s, ~10x faster.

    The per-step path of an agent that publishes serialized actions (``TopicEnv``).
    """
    return _ACTION_PREFIX + _I64X3.pack(trial, step, action)


def reward_triple(raw: bytes) -> tuple[float, float, float] | None:
    """``(trial, step, r)`` of a serialized ``reward`` (Float64MultiArray), or None if it is not 3 numbers.

    The agent's hot path, as :func:`action_triple` is the plant's: Python floats, without
    building an array.  ``ValueError`` only for bytes that are no CDR multi-array at all.
    """
    if len(raw) == 44 and raw[:16] == _ACTION_HEAD:  # the same head: empty layout, 3 values
        return _F64X3.unpack_from(raw, 20)  # type: ignore[return-value]
    data = multiarray_data(raw)
    if len(data) != REWARD_LEN:
        return None
    return float(data[0]), float(data[1]), float(data[2])


def encode_string(text: str) -> bytes:
    """CDR bytes of a ``std_msgs/msg/String``."""
    raw = text.encode("utf-8") + b"\0"
    return _CDR_LE + _U32.pack(len(raw)) + raw


def decode_string(buf: bytes | memoryview) -> str:
    """The text of a CDR ``std_msgs/msg/String``; ``ValueError`` if malformed."""
    mv = memoryview(buf)
    if len(mv) < 8 or mv[0] != 0 or mv[1] not in (0, 1):
        raise ValueError("not a plain-CDR std_msgs/String")
    (n,) = struct.unpack_from("<I" if mv[1] == 1 else ">I", mv, 4)
    if n < 1 or 8 + n > len(mv):
        raise ValueError("the CDR string ends early")
    return bytes(mv[8: 8 + n - 1]).decode("utf-8", "replace")


@dataclass(frozen=True)
class Image:
    """A ``sensor_msgs/msg/Image`` as plain data (``data`` the raw bytes, ``step`` bytes per row)."""

    height: int
    width: int
    encoding: str
    data: bytes
    step: int
    is_bigendian: int = 0
    frame_id: str = ""
    stamp: tuple[int, int] = (0, 0)  # (sec, nanosec)

    def pixels(self) -> np.ndarray:
        """``float32[height, width]`` of a ``32FC1`` image, ``uint16`` of a ``16UC1`` one (a read-only view)."""
        dt = IMAGE_ENCODINGS.get(self.encoding)
        size = np.dtype(dt).itemsize if dt else 0
        if dt is None or self.step != size * self.width:
            raise ValueError(f"an image of encoding {self.encoding!r}, step {self.step}: expected one of "
                             f"{', '.join(IMAGE_ENCODINGS)}, step (bytes per pixel) × width")
        dt = (">" if self.is_bigendian else "<") + dt[1:]
        return np.frombuffer(self.data, dtype=dt, count=self.height * self.width).reshape(self.height, self.width)

    def floats(self) -> np.ndarray:
        """``float32[height, width]`` of a ``32FC1`` image (a read-only view); ValueError for another encoding."""
        if self.encoding != VALUE_ENCODING:
            raise ValueError(f"an image of encoding {self.encoding!r}: expected {VALUE_ENCODING}")
        return self.pixels()


def _cdr_string(out: bytearray, text: str) -> None:
    out += bytes(-(len(out) - 4) % 4)
    raw = text.encode() + b"\0"
    out += _U32.pack(len(raw)) + raw


def encode_image(image: np.ndarray, frame_id: str = VALUE_FRAME, stamp: tuple[int, int] = (0, 0),
                 encoding: str = VALUE_ENCODING) -> bytes:
    """CDR bytes of a ``sensor_msgs/msg/Image`` of a 2-D ``image`` (little endian): ``32FC1`` by default,
    or ``16UC1`` of ``uint16`` pixels (:func:`sutton_rl.results.value.scaled_image`; not cast: ValueError)."""
    given = np.asarray(image)
    if encoding not in IMAGE_ENCODINGS or (encoding == SCALED_ENCODING and given.dtype != np.uint16):
        raise ValueError(f"an image of {given.dtype} for encoding {encoding!r}: expected 32FC1 (floats) "
                         "or 16UC1 (uint16)")
    arr = np.ascontiguousarray(given, dtype=IMAGE_ENCODINGS[encoding])
    if arr.ndim != 2:
        raise ValueError(f"an image of shape {arr.shape}: expected 2-D")
    h, w = arr.shape
    out = bytearray(_CDR_LE)
    out += struct.pack("<iI", int(stamp[0]), int(stamp[1]))
    _cdr_string(out, frame_id)
    out += bytes(-(len(out) - 4) % 4)
    out += _U32X2.pack(h, w)
    _cdr_string(out, encoding)
    out += b"\0"  # is_bigendian
    out += bytes(-(len(out) - 4) % 4)
    out += _U32X2.pack(arr.itemsize * w, arr.nbytes)
    out += memoryview(arr).cast("B")
    return bytes(out)


def decode_image(buf: bytes | memoryview) -> Image:
    """The :class:`Image` of CDR ``sensor_msgs/msg/Image`` bytes; ``ValueError`` (one line) if malformed."""
    mv = memoryview(buf)
    if len(mv) < 4 or mv[0] != 0 or mv[1] not in (0, 1):
        raise ValueError("not a plain-CDR sensor_msgs/Image")
    e = "<" if mv[1] == 1 else ">"
    pos = 4

    def take(fmt: str, align: int) -> tuple:
        nonlocal pos
        pos = 4 + -(-(pos - 4) // align) * align
        st = struct.Struct(e + fmt)
        if pos + st.size > len(mv):
            raise ValueError("the CDR image ends early")
        v = st.unpack_from(mv, pos)
        pos += st.size
        return v

    def text() -> str:
        nonlocal pos
        (n,) = take("I", 4)
        if n < 1 or pos + n > len(mv):
            raise ValueError("the CDR image ends inside a string")
        s = bytes(mv[pos: pos + n - 1]).decode("utf-8", "replace")
        pos += n
        return s

    sec, nsec = take("iI", 4)
    frame = text()
    h, w = take("II", 4)
    enc = text()
    (big,) = take("B", 1)
    step, n = take("II", 4)
    if pos + n > len(mv):
        raise ValueError(f"the CDR image holds fewer than its {n} bytes")
    return Image(h, w, enc, bytes(mv[pos: pos + n]), step, big, frame, (sec, nsec))


# ============================================================================= docs


def topics_table() -> list[tuple[str, str, str, str]]:
    """``(name, type, qos, publisher)`` per topic and service: what the docs' tables must say."""
    rows = [(t.name, t.type, t.qos.describe(), t.publisher) for t in TOPICS.values()]
    rows += [(s.name, s.type + " (service)", "services default", s.server) for s in SERVICES.values()]
    return rows


def codes_table() -> Mapping[str, Mapping[int, str]]:
    """The codes the docs list: ``status`` of a state and ``end`` of a trial summary."""
    return {"status": STATUS_NAMES, "end": END_NAMES}


# ============================================================================= plant rules


#: What a broken rule makes of a check: a failure (the plant does not follow the
#: contract), a warning (it follows it, but a learner has to be forgiving), or only a
#: measurement reported for information.
FAIL, WARN, INFO = "fail", "warn", "info"


@dataclass(frozen=True)
class Rule:
    """One rule a plant must follow, as plain data: ``sutton-rl check-plant`` checks each by ``id``."""

    id: str
    level: str  # FAIL | WARN | INFO: what breaking it makes of the check
    text: str


#: The rules of the contract a plant follows (docs/TOPICS.md), in the order
#: ``sutton-rl check-plant`` reports them.  Every rule has a check
#: (:data:`sutton_rl.ros.check_plant.CHECKS`; a test holds the two together), so a rule
#: added here without a check fails the tests.
PLANT_RULES: tuple[Rule, ...] = (
    Rule("types", FAIL,
         f"the plant publishes `{STATE}` and `{REWARD}` as {FLOAT64_MULTI_ARRAY}, subscribes `{ACTION}` as "
         f"{INT64_MULTI_ARRAY} and serves `{RESET}` as {TRIGGER}"),
    Rule("qos", FAIL,
         f"the plant's `{STATE}`/`{REWARD}` publishers are compatible with the learner's subscriptions and its "
         f"`{ACTION}` subscription with the learner's publisher ({STEP_QOS.describe()})"),
    Rule("reset", FAIL,
         f"`{RESET}` answers success with `{RESET_PREFIX}<k>`, k counting up by one per call"),
    Rule("reset_latency", FAIL,
         f"`{RESET}` answers, and its start state comes, within the learner's `plant_timeout` (check-plant's "
         f"`timeout`); later than {RESET_LATENCY_WARN_FRACTION:g} of it is a warning (a loaded machine's delay "
         "would abort the trial)"),
    Rule("start_state", FAIL,
         f"after `{RESET}` answers `{RESET_PREFIX}k` the plant publishes one state `[k, 0, {STATUS_RUNNING}, "
         f"{NO_ACTION}, x…]`"),
    Rule("one_reply", FAIL,
         "each step of the plant publishes exactly one reward `[k, t, r]` and one state `[k, t, …]` with the same "
         "key, t counting up by one (lock-step: one step per accepted action)"),
    Rule("reply_order", WARN,
         "each step's reward is written before its state (judged by the writers' source timestamps, never by "
         "arrival order, which DDS does not keep across topics; a learner pairs them by key, so the other order "
         "only makes it wait)"),
    Rule("reward", FAIL,
         f"a reward is `[trial, step, r]` ({REWARD_LEN} numbers) with a finite r"),
    Rule("observation", FAIL,
         f"the observation `x` (state data from index {STATE_HEADER}) has the same length in every state, at least 1, "
         "and every number of a state is finite"),
    Rule("status", FAIL,
         f"status is {', '.join(f'{c} {n}' for c, n in STATUS_NAMES.items())}; after status "
         f"{STATUS_TERMINATED} or {STATUS_TRUNCATED} the plant takes no step until the next `{RESET}`"),
    Rule("applied_action", FAIL,
         "applied_action (state index 3) of a step is the action applied: a valid index, in lock-step the "
         "action the learner sent for that step"),
    Rule("stale_action", FAIL,
         "an action of another trial, or (lock-step) of a step other than the plant's current one, does not "
         "make the plant step or change what it applies"),
    Rule("bad_action", FAIL,
         "a malformed action (not 3 numbers) or an out-of-range action index does not make the plant step or "
         "change what it applies"),
    Rule("republish", WARN,
         f"lock-step: a duplicate of the action that led to the plant's current step makes it publish that "
         f"step's reward and state again, unchanged (a learner resends its action after "
         f"{RESEND_AFTER_S:g} s of silence: without this a lost reply costs the learner a trial)"),
    Rule("timing", FAIL,
         "the plant is lock-step (it steps only on an action for its current step) or real-time (it steps on "
         "its own clock)"),
    Rule("bounds", WARN,
         "the observation stays inside the bounds the learner tiles (outside them a learner clamps into the "
         "edge tiles; docs/TOPICS.md)"),
    Rule("rate", INFO,
         "steps per second the plant sustained (lock-step: round trips through the checker)"),
)
#: The rules by id.
RULES: dict[str, Rule] = {r.id: r for r in PLANT_RULES}
