"""Recording trials to rosbag2-compatible MCAP files (the layout of docs/RECORDING.md).

:class:`Recording` owns one recording session: one ``.mcap`` file (or a series of parts
after a rotation) in a directory.  It writes what rosbag2's MCAP storage plugin writes
(profile ``ros2``, ``ros2msg`` schemas with their dependencies, ``cdr`` messages, the
``offered_qos_profiles`` channel metadata, the ``rosbag2`` metadata record, zstd chunks,
statistics and indexes) plus the ``sutton_rl`` metadata record, so ROS 2 tools read the
files as bags and the analysis reads every trial with its configuration.  The records are
written by :class:`sutton_rl.mcap.writer.McapWriter`; what they say about the recording is
built by :mod:`sutton_rl.mcap.metadata`.

Three properties matter more than speed:

* **durability** — the chunk in progress is closed at the end of every trial, so a
  process killed mid-run leaves every completed trial readable by a streaming MCAP reader;
* **learning never stops because of the recorder** — a full disk budget or an I/O error
  (disk full) stops the recording with one clear warning and the writes become no-ops;
  nothing is raised into the learner.  Only problems found when the recording *starts*
  (directory not writable, no free space, bad metadata) raise :class:`RecordingError`;
* **a full disk still closes the file** — space for the closing records is held back
  (:mod:`sutton_rl.mcap.reserve`), a chunk that does not fit whole is cut off, and at close
  the file gets its summary and footer: an indexed MCAP of the whole chunks it had, and one
  line naming the trials not written (:attr:`Recording.lost_trials`).

The trial arrays come from :mod:`sutton_rl.core.records`, the same builder the learner node
uses, and are serialised by the contract's CDR codec (:func:`sutton_rl.contract.encode_multiarray`,
byte-identical to rosbags' ``serialize_cdr`` and to rclpy's serialiser: tested).
"""

from __future__ import annotations

import os
import shutil
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import IO

import numpy as np

from sutton_rl import __version__, contract
from sutton_rl.core import records
from sutton_rl.files import free_bytes
from sutton_rl.mcap.metadata import (
    METADATA_NAME,
    RUN_METADATA_NAME,
    QosProfile,
    base_metadata,
    contract_qos,
    format_ranges,
    message_definition,
    normalize_type,
    qos_yaml,
    rosbag2_metadata,
    type_hash,
)
from sutton_rl.mcap.recording_config import BUDGET_POLICY_NAMES, DEFAULT_MIN_FREE_BYTES, RecordingConfig, sanitize_label
from sutton_rl.mcap.recording_config import MIN_BUDGET_BYTES as MIN_BUDGET_BYTES  # re-exported
from sutton_rl.mcap.recording_config import MIN_PART_BYTES as MIN_PART_BYTES  # re-exported
from sutton_rl.mcap.reserve import SpaceReserve
from sutton_rl.mcap.writer import MESSAGE_RECORD_BYTES, McapWriter, compressed_bound, metadata_record_bytes


class RecordingError(RuntimeError):
    """A recording cannot start (directory not writable, no free space, bad metadata)."""


class RecordingWarning(UserWarning):
    """A recording stopped or dropped messages; the learner goes on."""


def _check_metadata(where: str, mapping: Mapping[str, str]) -> dict[str, str]:
    out = {}
    for k, v in mapping.items():
        if not isinstance(k, str) or not isinstance(v, str):
            raise RecordingError(f"{where}[{k!r}] = {v!r}: MCAP metadata maps strings to strings "
                                 "(encode structured values as JSON)")
        out[k] = v
    return out


def topic_name(ns: str, name: str) -> str:
    """``/<ns>/<name>`` (``/<name>`` for an empty namespace)."""
    ns = ns.strip("/")
    return f"/{ns}/{name}" if ns else f"/{name}"


def _encode(data: np.ndarray, layout: records.ArrayLayout | None = None) -> bytes:
    """CDR bytes of a ``Float64MultiArray`` with a record layout (the contract's codec)."""
    if layout is None:
        return contract.encode_multiarray(data)
    return contract.encode_multiarray(data, layout.dims, layout.data_offset)


# ----------------------------------------------------------------------------- sizes


@dataclass
class _ChannelSpec:
    topic: str
    type_name: str
    definition: str
    qos: tuple[QosProfile, ...]
    qos_text: str = field(init=False)

    def __post_init__(self) -> None:
        self.qos_text = qos_yaml(self.qos)

    def record_bytes(self) -> int:
        """Upper bound of its schema + channel records (written in a chunk and in the summary)."""
        return (9 + 2 + 12 + len(self.type_name) + len("ros2msg") + len(self.definition.encode())
                + 9 + 4 + 12 + len(self.topic) + 3 + 4 + 8 + len("offered_qos_profiles") + len(self.qos_text)
                + len("topic_type_hash") + 80)

    def rosbag2_bytes(self) -> int:
        """Upper bound of its entry in the rosbag2 record (YAML: names, counts, QoS)."""
        return 400 + len(self.topic) + len(self.type_name) + 2 * len(self.qos_text)


#: The rosbag2 record without its topics (YAML of counts, times, the file name) and framing.
_ROSBAG2_FIXED = 1024
#: Room kept for a deferred ``sutton_rl`` record's keys still to come (task, agent JSON...).
_DEFERRED_SLACK = 8192


#: A chunk is also closed when its records reach this many bytes (per-step graph streams).
CHUNK_BYTES = 1 << 20


# ----------------------------------------------------------------------------- the recording


def _default_warn(message: str) -> None:
    warnings.warn(message, RecordingWarning, stacklevel=2)


class Recording:
    """One recording session: a rosbag2-compatible MCAP file (or its rotated parts).

    Use it as a context manager; :meth:`close` is idempotent.  The file is opened by the
    constructor, so a recording that cannot start raises :class:`RecordingError` before
    anything runs.  After that no write raises for disk reasons: on a full budget or an
    I/O error the recording stops (``budget_reached`` / ``failed`` say why, ``warn`` is
    called once) and later writes return False.
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        label: str,
        metadata: Mapping[str, str],
        *,
        budget_bytes: int | None = None,
        on_budget: str = "stop",
        compression: str = "zstd",
        part_bytes: int | None = None,
        min_free_bytes: int = DEFAULT_MIN_FREE_BYTES,
        warn: Callable[[str], None] | None = None,
        defer_metadata: bool = False,
    ) -> None:
        cfg = RecordingConfig(os.fspath(directory), label, budget_bytes, on_budget, compression, part_bytes,
                              min_free_bytes)
        self._init(cfg, metadata, warn, defer_metadata)

    @classmethod
    def from_config(cls, cfg: RecordingConfig, metadata: Mapping[str, str], *,
                    warn: Callable[[str], None] | None = None, defer_metadata: bool = False) -> Recording:
        """A recording for a validated :class:`RecordingConfig`."""
        self = cls.__new__(cls)
        self._init(cfg, metadata, warn, defer_metadata)
        return self

    # -- set-up

    def _init(self, cfg: RecordingConfig, metadata: Mapping[str, str], warn: Callable[[str], None] | None,
              defer_metadata: bool) -> None:
        self.config = cfg
        self._warn = warn or _default_warn
        # Graph mode learns the task and agent only when the first run starts: the
        # ``sutton_rl`` record then waits for set_metadata() (or close).
        self._defer = bool(defer_metadata)
        self._part_has_meta = False
        defaults = base_metadata(mode="inprocess", label=cfg.label)
        #: The ``sutton_rl`` record: the given metadata over these defaults.
        self.metadata: dict[str, str] = {**defaults, **_check_metadata("metadata", metadata)}
        self._limit = cfg.file_limit
        self._specs: dict[str, _ChannelSpec] = {}
        self._spec_cache: dict[tuple[str, str], _ChannelSpec] = {}
        self._run_meta: dict[int, dict[str, str]] = {}
        self._closed_parts: list[tuple[Path, int]] = []  # (path, size) of finished parts still on disk
        self._bytes_finished = 0  # bytes of finished parts, deleted ones included
        self.messages_written = 0
        self.messages_dropped = 0
        self.budget_reached = False
        self.rotations = 0
        self.failed: str | None = None
        self._lost: set[tuple[int, int]] = set()  # (run, trial) not in the file
        self._pending: list[tuple[int, int]] = []  # (run, trial) in the chunk not yet written
        self._reserve: SpaceReserve | None = None
        self._cut = False  # a failed write could not be cut back: the file stays unclosed
        self._stopped = False
        self._closed = False
        self._warned_too_big = False
        self._fh: IO[bytes] | None = None
        self._writer: McapWriter | None = None

        directory = Path(cfg.directory)
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecordingError(f"cannot create the recording directory {directory}: {exc.strerror or exc}") from exc
        if not directory.is_dir():
            raise RecordingError(f"recording directory {directory} is not a directory")
        if not os.access(directory, os.W_OK | os.X_OK):
            raise RecordingError(f"recording directory {directory} is not writable by this user")
        free = shutil.disk_usage(directory).free
        if free < cfg.min_free_bytes:
            raise RecordingError(f"recording directory {directory} has {free} bytes free; "
                                 f"a recording needs at least {cfg.min_free_bytes}")
        if cfg.budget_bytes is not None and cfg.budget_bytes > free:
            self._warn(f"recording budget of {cfg.budget_bytes} bytes exceeds the {free} bytes free in "
                       f"{directory}: the recording stops if the disk fills up")
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
        label = sanitize_label(cfg.label)
        stem = f"{label}_{stamp}_{os.getpid()}"
        n = 1
        while (directory / f"{stem}.mcap").exists():  # two sessions of one label within a second
            n += 1
            stem = f"{label}-{n}_{stamp}_{os.getpid()}"
        self._dir = directory
        self._stem = stem
        self._part = 0
        try:
            self._open_part()
        except OSError as exc:
            self._abandon()
            raise RecordingError(f"cannot write a recording in {directory}: {exc.strerror or exc}") from exc

    def _part_path(self, part: int) -> Path:
        return self._dir / (f"{self._stem}.mcap" if part == 0 else f"{self._stem}.{part}.mcap")

    def _open_stream(self, path: Path) -> IO[bytes]:
        """Open a part for writing (a seam for tests that simulate a full disk)."""
        # Unbuffered: a write the disk cannot take is seen at once, and cut back (McapWriter.rollback).
        return open(path, "xb", buffering=0)  # noqa: SIM115 (owned by this object, closed in _finish_part)

    def _open_part(self) -> None:
        self.path = self._part_path(self._part)
        self._fh = self._open_stream(self.path)
        self._writer = McapWriter(self._fh, "ros2", f"sutton_rl {__version__}", self.config.compression)
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._part_has_meta = not self._defer
        if self._part_has_meta:
            self._writer.add_metadata(METADATA_NAME, self.metadata)
        for run in sorted(self._run_meta):  # every part describes its runs
            self._writer.add_metadata(RUN_METADATA_NAME, self._run_meta[run])
        self._reserve = self._new_reserve(self.path)
        self._commit()

    def _new_reserve(self, path: Path) -> SpaceReserve:
        """The space held for closing ``path`` (a seam for tests that simulate a full disk)."""
        return SpaceReserve(path)

    def _commit(self) -> None:
        """End the chunk in progress, once the space its closing records need is held (``OSError`` if not)."""
        w = self._writer
        assert w is not None and self._reserve is not None
        self._reserve.ensure(self._tail_bytes() + w.chunk_overhead())
        w.end_chunk()
        self._pending.clear()

    def _abandon(self) -> None:
        """Close and delete a part that could not even start."""
        fh, self._fh, self._writer = self._fh, None, None
        if self._reserve is not None:
            self._reserve.release()
            self._reserve = None
        if fh is not None:
            try:
                fh.close()
            except OSError:
                pass
            try:
                os.remove(self.path)
            except OSError:
                pass

    # -- state

    @property
    def paths(self) -> list[Path]:
        """The session's files now on disk, oldest first (the open part last)."""
        out = [p for p, _ in self._closed_parts if p.exists()]
        if self._fh is not None:
            out.append(self.path)
        return out

    @property
    def bytes_written(self) -> int:
        """Bytes written by this session so far, all parts (deleted ones included)."""
        return self._bytes_finished + (self._writer.position if self._writer is not None else 0)

    @property
    def active(self) -> bool:
        """True while writes are recorded (not closed, not stopped by budget or error)."""
        return not (self._closed or self._stopped)

    # -- budget

    def _final_size(self, group: Sequence[tuple[_ChannelSpec, int]] = (), meta_bytes: int = 0) -> int:
        """An upper bound of the file's size if ``group`` ((spec, data size) pairs) and a
        metadata record of ``meta_bytes`` were written now and the file then finished."""
        w = self._writer
        assert w is not None
        new = {spec.topic: spec for spec, _ in group if spec.topic not in self._channel_ids}
        raw = (w.pending_bytes + sum(MESSAGE_RECORD_BYTES + n for _, n in group)
               + sum(s.record_bytes() for s in new.values()))
        chunk = compressed_bound(raw) + w.chunk_overhead(len(new), len(group)) if raw else 0
        return w.position + meta_bytes + chunk + self._tail_bytes(tuple(new.values()), meta_bytes)

    def _tail_bytes(self, new: Sequence[_ChannelSpec] = (), meta_bytes: int = 0) -> int:
        """Upper bound of what closing writes after the data: the deferred and rosbag2 records, summary, footer."""
        w = self._writer
        assert w is not None
        summary = w.summary_bytes() + meta_bytes + sum(s.record_bytes() + 10 for s in new)
        rosbag2 = _ROSBAG2_FIXED + sum(self._specs[t].rosbag2_bytes() for t in self._channel_ids)
        rosbag2 += sum(s.rosbag2_bytes() for s in new)
        header = 0 if self._part_has_meta else 2 * metadata_record_bytes(METADATA_NAME, self.metadata) + _DEFERRED_SLACK
        return summary + rosbag2 + header + 64  # + the rosbag2 metadata index

    def _make_room(self, size: Callable[[], int]) -> bool:
        """Apply the budget policy before a write; True if it may go ahead.

        ``size`` gives the file's final size with the write (it changes after a rotation:
        a new part has its channels still to register).
        """
        if self._limit is None or size() <= self._limit:
            return True
        return BUDGET_POLICIES[self.config.on_budget](self, size)

    def _stop_at_budget(self, size: Callable[[], int]) -> bool:
        self.budget_reached = True
        self._stop(f"recording budget of {self.config.budget_bytes} bytes reached in {self.path}: "
                   "later messages are not recorded (learning goes on); raise budget_bytes or use "
                   "on_budget='rotate'")
        return False

    def _rotate(self, size: Callable[[], int]) -> bool:
        assert self._limit is not None and self.config.budget_bytes is not None
        self._finish_part()
        if self._stopped:  # the old part could not be finished: the disk is the problem
            return False
        self.rotations += 1
        self._part += 1
        budget = self.config.budget_bytes
        while self._closed_parts and sum(n for _, n in self._closed_parts) + self._limit > budget:
            old, _ = self._closed_parts.pop(0)
            try:
                os.remove(old)
            except OSError as exc:
                self._warn(f"cannot delete the old recording part {old}: {exc.strerror or exc}")
        self._open_part()
        if size() <= self._limit:
            return True
        # Not even an empty part holds it: drop this one write, the next may be smaller.
        if not self._warned_too_big:
            self._warned_too_big = True
            self._warn(f"a message group of about {size() - self._writer.position} bytes does not fit in a "
                       f"recording part of {self._limit} bytes: dropped, as will be any other such group "
                       "(counted in messages_dropped; raise part_bytes or budget_bytes)")
        return False

    def _stop(self, message: str) -> None:
        if not self._stopped:
            self._stopped = True
            self._warn(message)

    def _fail(self, exc: BaseException) -> None:
        """A write failed (a full disk): cut the file back to its last whole chunk and stop recording."""
        self.failed = f"{type(exc).__name__}: {exc}"
        self._lost.update(self._pending)
        self._pending.clear()
        w = self._writer
        if w is not None and not self._cut:
            try:
                w.rollback()
            except OSError:
                self._cut = True
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else self.failed
        self._stop(f"recording stopped: cannot write {self.path}: {reason} ({free_bytes(self._dir)} bytes free); "
                   "its whole trials until now are kept and the file is closed at the end; later messages are "
                   "not recorded (learning goes on)")

    @property
    def lost_trials(self) -> list[tuple[int, int]]:
        """``(run, trial)`` of the trials given to this recording not wholly in its file (a trial
        message dropped or cut off), sorted."""
        return sorted(self._lost)

    def lost_line(self) -> str | None:
        """One line naming the trials not written and why (None when every trial given was written)."""
        if not self._lost:
            return None
        runs: dict[int, list[int]] = {}
        for run, trial in self._lost:
            runs.setdefault(run, []).append(trial)
        named = "; ".join(f"run {run} trials {format_ranges(t)}" for run, t in sorted(runs.items()))
        why = self.failed or ("the recording budget was reached" if self.budget_reached
                              else "the recording had stopped")
        return f"recording {self.path}: {len(self._lost)} trials not written ({why}): {named}"

    # -- writing

    def _spec(self, topic: str, type_name: str, qos: Sequence[QosProfile] | None) -> _ChannelSpec:
        spec = self._spec_cache.get((topic, type_name))
        if spec is not None:
            return spec
        spec = self._specs.get(topic)
        if spec is None:
            name = normalize_type(type_name)
            profiles = tuple(qos) if qos is not None else contract_qos(topic)
            spec = _ChannelSpec(topic, name, message_definition(name), profiles)
            self._specs[topic] = spec
        elif spec.type_name != normalize_type(type_name):
            raise ValueError(f"topic {topic} is recorded as {spec.type_name}, not {type_name}")
        self._spec_cache[(topic, type_name)] = spec
        return spec

    def _channel(self, spec: _ChannelSpec) -> int:
        cid = self._channel_ids.get(spec.topic)
        if cid is None:
            w = self._writer
            assert w is not None
            sid = self._schema_ids.get(spec.type_name)
            if sid is None:
                sid = len(self._schema_ids) + 1
                w.register_schema(sid, spec.type_name, "ros2msg", spec.definition.encode())
                self._schema_ids[spec.type_name] = sid
            cid = len(self._channel_ids) + 1
            w.register_channel(cid, spec.topic, "cdr", sid,
                               {"offered_qos_profiles": spec.qos_text, "topic_type_hash": type_hash(spec.type_name)})
            self._channel_ids[spec.topic] = cid
        return cid

    def _write(self, items: Sequence[tuple[_ChannelSpec, bytes, int, int]], end_chunk: bool,
               trial: tuple[int, int] | None = None) -> bool:
        """Write messages as one unit (all or none); False when they were dropped.

        ``trial``: the ``(run, trial)`` they belong to, counted in :attr:`lost_trials` when
        they are not written (dropped now, or in a chunk a full disk cuts off later).
        """
        if self._closed or self._stopped:
            self.messages_dropped += len(items)
            self._lost.update([trial] if trial is not None else [])
            return False
        try:
            if self._limit is not None and not self._make_room(
                    lambda: self._final_size([(spec, len(data)) for spec, data, _, _ in items])):
                self.messages_dropped += len(items)
                self._lost.update([trial] if trial is not None else [])
                return False
            w = self._writer
            assert w is not None
            ids = self._channel_ids
            for spec, data, log_time, publish_time in items:
                w.add_message(ids.get(spec.topic) or self._channel(spec), log_time, data, publish_time)
            self.messages_written += len(items)
            if trial is not None:
                self._pending.append(trial)
            if end_chunk or w.pending_bytes >= CHUNK_BYTES:
                self._commit()
        except OSError as exc:
            self._lost.update([trial] if trial is not None else [])
            self._fail(exc)
            return False
        return True

    def write_trial(self, run: int, trial: int, steps: int, ret: float, end: int, rows: np.ndarray,
                    ns: str = "", log_time: int | None = None, clamped: int = 0, plant_trial: int | None = None,
                    overridden: Sequence[int] = ()) -> bool:
        """Write a trial's ``trial_summary`` and ``trial_trajectory``, then close the chunk.

        ``rows`` is the trajectory, ``float64[steps + 1, obs_dim + 2]`` (see
        :mod:`sutton_rl.core.records`); ``plant_trial`` (None: ``trial``) and ``overridden``
        as in the learner's records.  Returns False when the trial was not recorded.
        """
        rows = np.asarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] < 3:
            raise ValueError(f"rows of shape {rows.shape}: a trajectory is 2-D, obs_dim + 2 >= 3 columns")
        if self._closed or self._stopped:  # skip the packing too
            self.messages_dropped += 2
            self._lost.add((int(run), int(trial)))
            return False
        t = time.time_ns() if log_time is None else int(log_time)
        summary = _encode(records.summary_array(run, trial, steps, ret, end, clamped, plant_trial, len(overridden)))
        traj = _encode(records.trajectory_data(run, trial, rows, overridden),
                       records.trajectory_layout(rows.shape[0], rows.shape[1] - 2, len(overridden)))
        s_spec = self._spec(topic_name(ns, contract.TRIAL_SUMMARY), contract.TOPICS[contract.TRIAL_SUMMARY].type, None)
        t_spec = self._spec(topic_name(ns, contract.TRIAL_TRAJECTORY), contract.TOPICS[contract.TRIAL_TRAJECTORY].type,
                            None)
        return self._write([(s_spec, summary, t, t), (t_spec, traj, t, t)], end_chunk=True,
                           trial=(int(run), int(trial)))

    def write_weights(self, run: int, trial: int, weights: np.ndarray, ns: str = "",
                      log_time: int | None = None) -> bool:
        """Write a ``weights`` snapshot (``float64[table_size, n_actions]``; ``trial`` = trials done)."""
        w = np.asarray(weights, dtype=np.float64)
        if w.ndim != 2:
            raise ValueError(f"weights of shape {w.shape}: float64[table_size, n_actions]")
        if self._closed or self._stopped:
            self.messages_dropped += 1
            return False
        t = time.time_ns() if log_time is None else int(log_time)
        data = _encode(records.weights_data(run, trial, w), records.weights_layout(*w.shape))
        spec = self._spec(topic_name(ns, contract.WEIGHTS), contract.TOPICS[contract.WEIGHTS].type, None)
        return self._write([(spec, data, t, t)], end_chunk=True)

    def write_raw(self, topic: str, type_name: str, cdr_bytes: bytes, log_time: int,
                  publish_time: int | None = None, *, qos: Sequence[QosProfile] | None = None,
                  end_chunk: bool = False, trial: tuple[int, int] | None = None) -> bool:
        """Write serialized bytes as received (graph mode); the channel is registered on first use.

        ``qos`` are the publishers' offered profiles (default: the contract's, if the
        topic's base name is one of docs/TOPICS.md).  ``end_chunk`` closes the chunk after
        the message (the recorder node does so at the end of each trial); a chunk is also
        closed when it reaches :data:`CHUNK_BYTES`.  ``trial``: the ``(run, trial)`` of a trial
        summary or trajectory, named in :attr:`lost_trials` if it is not written.
        """
        spec = self.raw_channel(topic, type_name, qos)
        t = int(log_time)
        return self._write([(spec, bytes(cdr_bytes), t, t if publish_time is None else int(publish_time))], end_chunk,
                           trial)

    def raw_channel(self, topic: str, type_name: str, qos: Sequence[QosProfile] | None = None) -> _ChannelSpec:
        """The channel :meth:`write_raw` writes ``topic`` to, for :meth:`write_raw_to` (``ValueError`` as there)."""
        return self._spec(topic if topic.startswith("/") else "/" + topic, type_name, qos)

    def write_raw_to(self, channel: _ChannelSpec, cdr_bytes: bytes, log_time: int, publish_time: int,
                     end_chunk: bool = False, trial: tuple[int, int] | None = None) -> bool:
        """:meth:`write_raw` to a channel of :meth:`raw_channel`, bytes and integer times as rclpy gives them."""
        return self._write(((channel, cdr_bytes, log_time, publish_time),), end_chunk, trial)

    def write_raw_batch(self, channel: _ChannelSpec, datas: list[bytes], log_times: list[int],
                        publish_times: list[int]) -> bool:
        """:meth:`write_raw_to` of many messages of one channel: all written or none; only without a budget."""
        if self._limit is not None:  # a budget's edge falls between two messages: write_raw_to then
            raise ValueError("write_raw_batch: this recording has a budget; write message by message")
        if self._closed or self._stopped:
            self.messages_dropped += len(datas)
            return False
        try:
            w, cid = self._writer, self._channel_ids.get(channel.topic) or self._channel(channel)
            w.add_messages(cid, log_times, datas, publish_times)
            if w.pending_bytes >= CHUNK_BYTES:
                self._commit()
            self.messages_written += len(datas)
        except OSError as exc:
            self._fail(exc)
            return False
        return True

    def write_run_metadata(self, run: int, mapping: Mapping[str, str]) -> bool:
        """Write a ``sutton_rl.run`` metadata record: ``mapping`` plus ``run``.

        The latest record of each run is repeated at the start of every later part.
        """
        meta = {**_check_metadata("run metadata", mapping), "run": str(int(run))}
        if self._closed or self._stopped:
            return False
        try:
            size = 2 * metadata_record_bytes(RUN_METADATA_NAME, meta)
            if not self._make_room(lambda: self._final_size(meta_bytes=size)):
                return False
            assert self._writer is not None
            self._run_meta[int(run)] = meta
            self._writer.add_metadata(RUN_METADATA_NAME, meta)
            self._commit()  # flushes to the OS
        except OSError as exc:
            self._fail(exc)
            return False
        return True

    def set_metadata(self, mapping: Mapping[str, str]) -> bool:
        """Complete and write a deferred ``sutton_rl`` record (``defer_metadata=True``).

        The recorder node calls it when the first run starts, with that run's task and
        agent keys.  Only the first call counts (later parameters go to ``sutton_rl.run``
        records); a recording closed without a call gets the record it has.
        """
        if not self._defer:
            return False
        self._defer = False
        self.metadata.update(_check_metadata("metadata", mapping))
        if self._closed or self._stopped or self._part_has_meta:
            return False
        try:
            if not self._make_room(lambda: self._final_size()):
                return False
            assert self._writer is not None
            self._writer.add_metadata(METADATA_NAME, self.metadata)
            self._part_has_meta = True
            self._commit()
        except OSError as exc:
            self._fail(exc)
            return False
        return True

    def flush(self) -> None:
        """Close the chunk in progress and hand the bytes to the OS."""
        if self._closed or self._stopped or self._writer is None:
            return
        try:
            self._commit()
        except OSError as exc:
            self._fail(exc)

    # -- closing

    def _rosbag2_yaml(self) -> str:
        """The ``serialized_metadata`` of the current part's ``rosbag2`` record."""
        w = self._writer
        assert w is not None
        start = w.t_min or 0
        duration = max(0, w.t_max - start) if w.t_min is not None else 0
        topics = [(topic, self._specs[topic].type_name, self._specs[topic].qos, w.channel_count(cid))
                  for topic, cid in self._channel_ids.items()]
        return rosbag2_metadata(self.path.name, topics, start, duration, w.message_count)

    def _finish_part(self) -> None:
        """Write the rosbag2 record, summary and footer of the current part and close it.

        After a failed write too: the file was cut back to its last whole chunk, and the
        reserve, released first, holds room for what follows.
        """
        fh, writer = self._fh, self._writer
        if fh is None or writer is None:
            return
        if self.failed is None:
            try:
                self._commit()  # the chunk in progress is data: written while the reserve is held
            except OSError as exc:
                self._fail(exc)
        if self._reserve is not None:
            self._reserve.release()
            self._reserve = None
        if not self._cut:
            try:
                if not self._part_has_meta:  # deferred and never completed: what is known
                    writer.add_metadata(METADATA_NAME, self.metadata)
                    self._part_has_meta = True
                writer.add_metadata("rosbag2", {"serialized_metadata": self._rosbag2_yaml()})
                writer.finish()
            except OSError as exc:
                self._fail(exc)
                self._warn(f"cannot close {self.path} ({self.failed}): its whole chunks are kept without a "
                           f"summary; 'sutton-rl recover {self.path}' makes it readable by stock readers")
        try:
            fh.close()
        except OSError as exc:
            if self.failed is None:
                self._fail(exc)
        self._fh, self._writer = None, None
        try:
            size = self.path.stat().st_size
        except OSError:
            size = writer.position
        self._bytes_finished += size
        self._closed_parts.append((self.path, size))

    def close(self) -> None:
        """Finish the file (summary, statistics, indexes); idempotent, never raises for I/O."""
        if self._closed:
            return
        self._closed = True
        self._finish_part()
        line = self.lost_line()
        if line is not None and self.failed is not None:  # a budget stop said so already
            self._warn(line)

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else ("stopped" if self._stopped else "recording")
        return f"Recording({str(self.path)!r}, {state}, {self.messages_written} messages)"


#: What :class:`Recording` does when a write would pass the budget (``on_budget``).
BUDGET_POLICIES: dict[str, Callable[[Recording, Callable[[], int]], bool]] = {
    "stop": Recording._stop_at_budget,
    "rotate": Recording._rotate,
}
assert tuple(BUDGET_POLICIES) == BUDGET_POLICY_NAMES
