"""Reading sutton_rl recordings back: :func:`load_log` / :func:`load_logs` give :class:`Log` objects.

Reading does not need ROS: the records are framed here and parsed with the ``mcap``
package's record classes, and the messages are decoded with the contract's CDR codec
(:func:`sutton_rl.contract.decode_multiarray`).  A file whose writer was killed (no summary
section, no footer, perhaps a cut-off last record) is read up to its last complete record,
and the log says what was recovered.  Anything that is not a readable sutton_rl recording of
this contract version raises :class:`LogError`, whose message names the file and why; a run
whose learner spoke another contract version is left out of its file, with a note.
"""

from __future__ import annotations

import io
import json
import struct
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from sutton_rl import contract
from sutton_rl.core import records
from sutton_rl.mcap.completeness import RunSteps, StepLedger, run_steps_from_keys
from sutton_rl.mcap.metadata import (
    FORMAT,
    METADATA_NAME,
    MISSING_TRIALS_KEY,
    RUN_METADATA_NAME,
    TRIALS_RECEIVED_KEY,
    format_ranges,
    normalize_type,
    parse_ranges,
)
from sutton_rl.mcap.writer import MAGIC

#: What every ``format`` this reader knows starts with (``sutton_rl-recording/1``).
FORMAT_PREFIX = FORMAT.rsplit("/", 1)[0] + "/"


class LogError(Exception):
    """A file is not a readable sutton_rl recording; the message names the file and why."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")




@dataclass(frozen=True)
class Trials:
    """One run's trial summaries, sorted by trial index (``end``: 1 goal, 2 truncated, 3 aborted)."""

    trial: np.ndarray  # int64
    steps: np.ndarray  # int64
    returns: np.ndarray  # float64
    end: np.ndarray  # int8

    def __len__(self) -> int:
        return len(self.trial)


@dataclass(frozen=True)
class WeightSnapshot:
    """A ``weights`` message: ``float64[table_size, n_actions]`` after ``trial`` trials of ``run``."""

    namespace: str
    run: int
    trial: int
    weights: np.ndarray


@dataclass(frozen=True)
class Log:
    """One recording file: its ``sutton_rl`` metadata and what its messages hold.

    ``trials`` and ``trajectory()`` are keyed by ``(namespace, run)``; ``closed`` says
    whether the file has its footer, ``truncated`` describes a cut-off last record (or is
    ``None``), and ``notes`` lists what the reader skipped or repaired.  ``steps``: per
    ``(namespace, run)`` of a file holding per-step topics (graph mode), the per-step messages
    it holds per trial against those the trial summaries imply, counted from the file's
    messages (:mod:`sutton_rl.mcap.completeness`); ``recorder_steps``: per run, the counts the
    recorder wrote at close (absent when it never closed the file).
    """

    path: Path
    meta: Mapping[str, Any]
    run_meta: Mapping[int, Mapping[str, Any]]
    trials: Mapping[tuple[str, int], Trials]
    weights: tuple[WeightSnapshot, ...]
    closed: bool
    truncated: str | None
    notes: tuple[str, ...]
    _trajectories: Mapping[tuple[str, int, int], tuple[int, int]] = field(repr=False, default_factory=dict)
    steps: Mapping[tuple[str, int], RunSteps] = field(default_factory=dict)
    recorder_steps: Mapping[int, RunSteps] = field(default_factory=dict)

    @property
    def task(self) -> str:
        return str(self.meta["task"])

    @property
    def label(self) -> str:
        return str(self.meta.get("label") or self.path.stem)

    @property
    def n_trials(self) -> int:
        """Trial summaries read from the file (all runs)."""
        return sum(len(t) for t in self.trials.values())

    def agent(self, run: int | None = None) -> Mapping[str, Any]:
        """The agent configuration (JSON form) of ``run``: its ``sutton_rl.run`` record if any."""
        if run is not None and run in self.run_meta and "agent" in self.run_meta[run]:
            return self.run_meta[run]["agent"]
        return self.meta["agent"]

    def max_steps(self, run: int | None = None) -> int | None:
        """The task's per-trial step cap (``task_config.max_steps``), ``None`` if unknown or unlimited."""
        src = self.run_meta.get(run, {}) if run is not None else {}
        cfg = src.get("task_config") or self.meta.get("task_config") or {}
        v = cfg.get("max_steps") if isinstance(cfg, Mapping) else None
        return int(v) if v is not None else None

    @property
    def recovery(self) -> str | None:
        """What was recovered from an unclosed file, in words (``None`` for a closed file)."""
        if self.closed:
            return None
        runs = len(self.trials)
        text = (
            f"recovered {self.n_trials} complete trials ({runs} run{'s' if runs != 1 else ''}, "
            f"{len(self.weights)} weight snapshot{'s' if len(self.weights) != 1 else ''}) from an unclosed file "
            "(no summary section or footer)"
        )
        if self.truncated:
            return f"{text}; the last record was truncated ({self.truncated})"
        return f"{text}; it ends at a record boundary"

    def trajectory_keys(self) -> list[tuple[str, int, int]]:
        """``(namespace, run, trial)`` of every recorded trajectory."""
        return sorted(self._trajectories)

    def trajectory(self, namespace: str, run: int, trial: int) -> np.ndarray:
        """Trial ``trial`` of ``run``: rows ``[x…, action, reward]`` (``float64[steps + 1, obs_dim + 2]``).

        Read from the file on demand (only the chunk that holds it is decompressed).
        """
        payload, _ = self._trajectory_message(namespace, run, trial)
        return payload

    def _trajectory_message(self, namespace: str, run: int, trial: int) -> tuple[np.ndarray, np.ndarray]:
        """``(rows, overridden steps)`` of a recorded ``trial_trajectory``."""
        key = (namespace, int(run), int(trial))
        if key not in self._trajectories:
            raise KeyError(f"{self.path}: no trajectory for namespace {namespace!r}, run {run}, trial {trial}")
        offset, ordinal = self._trajectories[key]
        with open(self.path, "rb") as fh:
            fh.seek(offset)
            head = fh.read(9)
            (length,) = struct.unpack_from("<Q", head, 1)
            body = fh.read(length)
        if head[0] == Opcode.CHUNK:
            msgs = [r for r in breakup_chunk(Chunk.read(_stream(body))) if isinstance(r, Message)]
            msg = msgs[ordinal]
        else:
            msg = Message.read(_stream(body), length)
        dims, off, data = contract.decode_multiarray(msg.data)
        cols = dims[1][1] if len(dims) >= 2 else None
        payload = np.array(data[off:], dtype=np.float64)
        if not cols:
            raise LogError(self.path, f"trajectory of run {run}, trial {trial} has no column dimension in its layout")
        return payload.reshape(-1, cols), records.trajectory_overridden(data, off)

    def overridden(self, namespace: str, run: int, trial: int) -> np.ndarray:
        """The rows of trial ``trial`` whose action the plant chose, not the learner (``int64``; docs/TOPICS.md)."""
        return self._trajectory_message(namespace, run, trial)[1]

    def last_weights(self, namespace: str | None = None, run: int | None = None) -> WeightSnapshot | None:
        """The snapshot with the most trials of ``run`` (default: the lowest run that has one)."""
        snaps = [s for s in self.weights if (namespace is None or s.namespace == namespace)]
        if run is None and snaps:
            run = min(s.run for s in snaps)
        snaps = [s for s in snaps if s.run == run]
        return max(snaps, key=lambda s: s.trial) if snaps else None


def _stream(body: bytes | memoryview) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _type_of(schema_name: str) -> str:
    """A schema's message type as ``pkg/msg/Type`` (``''`` if it is not a message type name)."""
    try:
        return normalize_type(schema_name)
    except ValueError:
        return ""


_JSON_KEYS = ("task_config", "agent", "run_seeds")
_INT_KEYS = ("trials", "seed", "run", TRIALS_RECEIVED_KEY)


def _parse_meta(path: Path, name: str, raw: Mapping[str, str]) -> dict[str, Any]:
    """A metadata record's values in their types; :class:`LogError` for a foreign or malformed one.

    The ``sutton_rl`` record must carry this contract version (:func:`contract.check_version`).
    """
    out: dict[str, Any] = dict(raw)
    fmt = raw.get("format")
    if fmt is not None and not fmt.startswith(FORMAT_PREFIX):
        raise LogError(path, f"metadata {name!r} has format {fmt!r}; this reader knows {FORMAT_PREFIX}1")
    if name == METADATA_NAME:
        try:
            contract.check_version(raw.get(contract.VERSION_KEY), f"the {name!r} metadata")
        except contract.ContractVersionError as exc:
            raise LogError(path, str(exc)) from None
    for key in _JSON_KEYS:
        if key in raw:
            try:
                out[key] = json.loads(raw[key])
            except json.JSONDecodeError as exc:
                raise LogError(path, f"metadata {name!r} key {key!r} is not valid JSON ({exc})") from None
    for key in _INT_KEYS:
        if key in raw:
            try:
                out[key] = int(raw[key])
            except ValueError:
                raise LogError(path, f"metadata {name!r} key {key!r} = {raw[key]!r} is not an integer") from None
    if MISSING_TRIALS_KEY in raw:
        try:
            out[MISSING_TRIALS_KEY] = parse_ranges(raw[MISSING_TRIALS_KEY])
        except ValueError as exc:
            raise LogError(path, f"metadata {name!r} key {MISSING_TRIALS_KEY!r}: {exc}") from None
    agent = out.get("agent")
    if agent is not None and not isinstance(agent, Mapping):
        raise LogError(path, f"metadata {name!r} key 'agent' is not a JSON object")
    return out


def walk_records(path: Path, data: bytes, state: Any) -> Iterator[tuple[int, int, int]]:
    """``(opcode, start, end)`` of each complete record of an MCAP file's bytes, in order.

    Stops after the footer, or at a record cut off by the end of the file; sets
    ``state.closed`` (a footer was reached) and ``state.truncated`` (what was cut off, or
    None).  :class:`LogError` if the bytes do not start with the MCAP magic.  Shared by the
    reader and :mod:`sutton_rl.mcap.recover`.
    """
    n = len(data)
    state.closed, state.truncated = False, None
    if n < len(MAGIC) or data[: len(MAGIC)] != MAGIC:
        if MAGIC.startswith(data[: len(MAGIC)]) and n < len(MAGIC):
            raise LogError(path, f"truncated inside the MCAP magic ({n} bytes)")
        raise LogError(path, "not an MCAP file (the first bytes are not the MCAP magic)")
    pos = len(MAGIC)
    while pos < n:
        if n - pos < 9:
            state.truncated = f"{n - pos} bytes of a record's opcode and length at byte {pos}"
            return
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + length
        if end > n:
            name = Opcode(op).name.lower() if op in Opcode._value2member_map_ else f"opcode 0x{op:02x}"
            state.truncated = f"{name} record at byte {pos}, {n - pos - 9} of its {length} bytes"
            return
        yield op, pos, end
        pos = end
        if op == Opcode.FOOTER:
            state.closed = True
            return


class _Reader:
    """Sequential (non-seeking) reading of one file, record by record, up to the last whole one.

    mcap's own ``StreamReader`` cannot say where a cut-off file ends nor step over a
    damaged chunk, so the framing (opcode, length) is walked here and each complete
    record is parsed with mcap's record classes.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.meta: dict[str, Any] | None = None
        self.run_meta: dict[int, dict[str, Any]] = {}
        self.rows: dict[tuple[str, int], dict[int, tuple[int, float, int]]] = defaultdict(dict)
        self.weights: list[WeightSnapshot] = []
        self.trajectories: dict[tuple[str, int, int], tuple[int, int]] = {}
        self.notes: list[str] = []
        self.step_ledgers: dict[str, StepLedger] = {}  # per namespace: the file's per-step messages
        self.closed = False
        self.truncated: str | None = None
        self._counts: dict[str, int] = defaultdict(int)

    def _note_once(self, kind: str, text: str) -> None:
        self._counts[kind] += 1
        if self._counts[kind] == 1:
            self.notes.append(text)

    def read(self) -> Log:
        path = self.path
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise LogError(path, f"cannot read: {exc.strerror or exc}") from None
        mv = memoryview(data)
        first = True
        for op, pos, end in walk_records(path, data, self):
            if first:
                if op != Opcode.HEADER:
                    raise LogError(path, f"the first record is not an MCAP header (opcode 0x{op:02x})")
                Header.read(_stream(mv[pos + 9 : end]))
                first = False
            else:
                self._record(op, mv[pos + 9 : end], pos, end - pos - 9)
        n = len(data)
        if first:
            raise LogError(path, f"truncated inside the MCAP header (the file is {n} bytes)")
        if self.meta is None:
            how = "" if self.closed else " (the file is unclosed: its writer may have stopped before writing it)"
            raise LogError(path, f"no 'sutton_rl' metadata record: not a sutton_rl recording{how}")
        for key in ("task", "agent"):
            if key not in self.meta:
                raise LogError(path, f"the 'sutton_rl' metadata has no {key!r} key")
        self._check_runs()
        for kind, count in self._counts.items():
            if count > 1:
                self.notes.append(f"{count} × {kind}")
        trials = {}
        for key, by_trial in sorted(self.rows.items()):
            idx = np.array(sorted(by_trial), dtype=np.int64)
            vals = [by_trial[i] for i in idx]
            trials[key] = Trials(
                idx,
                np.array([v[0] for v in vals], dtype=np.int64),
                np.array([v[1] for v in vals], dtype=np.float64),
                np.array([v[2] for v in vals], dtype=np.int8),
            )
        steps = {(ns, run): ledger.run(run) for ns, ledger in sorted(self.step_ledgers.items())
                 if self._has_step_channels(ns) for run in ledger.runs if (ns, run) in trials}
        recorder_steps = {}
        for run, rm in sorted(self.run_meta.items()):
            try:
                counted = run_steps_from_keys(run, rm)
            except ValueError as exc:
                self.notes.append(f"run {run}: {exc}; ignored")
                continue
            if counted is not None:
                recorder_steps[run] = counted
        return Log(path, self.meta, self.run_meta, trials, tuple(self.weights), self.closed, self.truncated,
                   tuple(self.notes), self.trajectories, steps, recorder_steps)

    def _check_runs(self) -> None:
        """Leave out the runs of a learner of another contract version; note the trials never received.

        A ``sutton_rl.run`` record carries the version its learner announced (the file's
        own, when the runner wrote it); only the latest record of each run counts.
        """
        for run, rm in sorted(self.run_meta.items()):
            try:
                contract.check_version(rm.get(contract.VERSION_KEY, self.meta.get(contract.VERSION_KEY)),
                                       f"run {run}'s learner")
            except contract.ContractVersionError as exc:
                self.notes.append(f"run {run} left out: {exc}")
                self.rows = defaultdict(dict, {k: v for k, v in self.rows.items() if k[1] != run})
                self.weights = [w for w in self.weights if w.run != run]
                self.trajectories = {k: v for k, v in self.trajectories.items() if k[1] != run}
                continue
            missing = rm.get(MISSING_TRIALS_KEY)
            if missing:
                self.notes.append(f"run {run}: the recorder never received {len(missing)} of its {rm.get('trials')} "
                                  f"trials ({format_ranges(missing)})")

    def _record(self, op: int, body: memoryview, pos: int, length: int) -> None:
        if op == Opcode.CHUNK:
            try:
                recs = breakup_chunk(Chunk.read(_stream(body)), validate_crc=True)
            except Exception as exc:  # a damaged chunk: report it and read on
                self.notes.append(f"chunk at byte {pos} is damaged and was skipped ({type(exc).__name__}: {exc})")
                return
            ordinal = 0
            for rec in recs:
                if isinstance(rec, Message):
                    self._message(rec, pos, ordinal)
                    ordinal += 1
                else:
                    self._definition(rec)
        elif op == Opcode.MESSAGE:
            self._message(Message.read(_stream(body), length), pos, 0)
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
            self._definition((Schema if op == Opcode.SCHEMA else Channel).read(_stream(body)))
        elif op == Opcode.METADATA:
            md = Metadata.read(_stream(body))
            if md.name == METADATA_NAME:
                if self.meta is None:
                    self.meta = _parse_meta(self.path, md.name, md.metadata)
                else:
                    self._note_once(f"repeated {METADATA_NAME!r} metadata",
                                    f"a repeated {METADATA_NAME!r} metadata record was ignored")
            elif md.name == RUN_METADATA_NAME:
                rm = _parse_meta(self.path, md.name, md.metadata)
                if "run" not in rm:
                    self.notes.append(f"a 'sutton_rl.run' record at byte {pos} has no 'run' key; ignored")
                else:
                    self.run_meta[rm["run"]] = rm

    def _has_step_channels(self, ns: str) -> bool:
        """True when the file records a per-step topic of namespace ``ns`` (graph mode)."""
        return any(c.topic.rpartition("/")[0] == ns and c.topic.rpartition("/")[2] in contract.STEP_TOPICS
                   for c in self.channels.values())

    def _definition(self, rec: object) -> None:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec

    def _message(self, msg: Message, pos: int, ordinal: int) -> None:
        ch = self.channels.get(msg.channel_id)
        if ch is None:
            self._note_once("messages on unknown channels",
                            f"a message on unknown channel {msg.channel_id} was skipped")
            return
        ns, _, topic = ch.topic.rpartition("/")
        if topic in contract.STEP_TOPICS:  # graph mode: counted, for the per-step completeness
            ledger = self.step_ledgers.get(ns)
            if ledger is None:
                ledger = self.step_ledgers[ns] = StepLedger()
            ledger.saw_step(topic, msg.data)
            return
        if topic not in contract.TRIAL_TOPICS:
            return
        schema = self.schemas.get(ch.schema_id)
        expected = contract.TOPICS[topic].type
        if schema is not None and _type_of(schema.name) != expected:
            self._note_once(f"{ch.topic} messages of type {schema.name}",
                            f"{ch.topic} has type {schema.name}, not {expected}; skipped")
            return
        try:
            dims, off, data = contract.decode_multiarray(msg.data)
        except ValueError as exc:
            self._note_once(f"undecodable {topic} messages", f"an undecodable {ch.topic} message was skipped ({exc})")
            return
        if topic == contract.TRIAL_SUMMARY:
            if len(data) != len(contract.SUMMARY_FIELDS):
                self._note_once(f"bad {topic} messages", f"a {ch.topic} message with {len(data)} values "
                                f"(expected {len(contract.SUMMARY_FIELDS)}) was skipped")
                return
            run, trial, steps, ret, end = data.tolist()[:5]  # clamped, plant_trial, overridden: not analysed here
            if (contract.trial_key(data) is None or not 0 <= steps <= 2**53 or not float(steps).is_integer()
                    or end not in contract.END_NAMES):
                self._note_once(f"bad {topic} messages", f"a {ch.topic} message whose run, trial, steps or end is "
                                f"not a valid number ({data[:5].tolist()}) was skipped")
                return
            table = self.rows[(ns, int(run))]
            if int(trial) in table:
                self._note_once("repeated trial summaries", f"a repeated summary of run {int(run)}, trial "
                                f"{int(trial)} was ignored (the first one is kept)")
                return
            table[int(trial)] = (int(steps), float(ret), int(end))
            ledger = self.step_ledgers.get(ns)
            if ledger is None:
                ledger = self.step_ledgers[ns] = StepLedger()
            ledger.saw_summary(data)
            return
        if len(data) < contract.TRIAL_HEADER or off < contract.TRIAL_HEADER:
            self._note_once(f"bad {topic} messages",
                            f"a {ch.topic} message without its [run, trial] header was skipped")
            return
        key = contract.trial_key(data)
        if key is None:
            self._note_once(f"bad {topic} messages", f"a {ch.topic} message whose [run, trial] header "
                            f"{data[:2].tolist()} is not two whole numbers >= 0 was skipped")
            return
        run, trial = key
        if topic == contract.TRIAL_TRAJECTORY:
            self.trajectories.setdefault((ns, run, trial), (pos, ordinal))
            return
        if len(dims) < 2 or dims[0][1] * dims[1][1] != len(data) - off:
            self._note_once(f"bad {topic} messages",
                            f"a {ch.topic} message whose layout does not match its {len(data) - off} weights "
                            "was skipped")
            return
        w = np.array(data[off:], dtype=np.float64).reshape(dims[0][1], dims[1][1])
        self.weights.append(WeightSnapshot(ns, run, trial, w))


def load_log(path: str | Path) -> Log:
    """Read one recording file; raises :class:`LogError` if it is not a readable sutton_rl log."""
    return _Reader(Path(path)).read()


def log_files(paths: Iterable[str | Path]) -> list[Path]:
    """The files named, with each directory replaced by its ``*.mcap`` files (recursively, sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(q for q in p.rglob("*.mcap") if q.is_file())
            if not found:
                raise LogError(p, "a directory with no .mcap files")
            out += found
        else:
            out.append(p)
    return out


def load_logs(paths: Iterable[str | Path], errors: list[LogError] | None = None) -> list[Log]:
    """Read every file (directories: their ``*.mcap`` files, recursively).

    Without ``errors`` the first bad file raises :class:`LogError`; with a list, each
    :class:`LogError` is appended to it and the other files are still read.
    """
    logs = []
    for p in paths:
        try:
            files = log_files([p])
        except LogError as exc:
            if errors is None:
                raise
            errors.append(exc)
            continue
        for f in files:
            if not f.exists():
                exc = LogError(f, "no such file")
            else:
                try:
                    logs.append(load_log(f))
                    continue
                except LogError as e:
                    exc = e
            if errors is None:
                raise exc
            errors.append(exc)
    return logs

