"""Rewriting an unclosed recording into a complete, indexed MCAP file (``sutton-rl recover``).

A recorder killed with SIGKILL (or a machine that lost power) leaves a file with no summary
section and no footer, perhaps with a cut-off last record.  The project's reader
(:mod:`sutton_rl.mcap.reader`) reads such a file up to its last complete record, but stock
readers do not: ``mcap``'s seeking reader wants the footer and summary (it fails with
``RecordLengthLimitExceeded`` reading the cut-off tail as a footer), and rosbags wants the
``rosbag2`` record a recorder writes at close.  :func:`recover` copies every complete record
into a new file and writes what closing would have:

* the schemas, channels and messages of every complete chunk (CRC checked: a damaged chunk
  is left out and counted) and every loose record, in the order they were written, one
  output chunk per input chunk, with message indexes and chunk indexes;
* the metadata records as they were, then, for a graph recording, one last ``sutton_rl.run``
  record per run with what the recorder writes at close, counted from the file's messages
  (``trials_received``, ``missing_trials`` and the per-step counts of
  :mod:`sutton_rl.mcap.completeness`); a ``sutton_rl.recovery`` record naming the source and
  what was cut off; and the ``rosbag2`` record (message counts, QoS, times);
* statistics, the summary section and the footer (:class:`sutton_rl.mcap.writer.McapWriter`).

The output is written next to the source as ``<stem>.recovered.mcap`` (or where asked), under
a temporary name first, so a failed recovery never leaves a half file under the final name;
the source is never changed.
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from sutton_rl import __version__, contract
from sutton_rl.files import WriteFailed, atomic_open
from sutton_rl.mcap.completeness import StepLedger
from sutton_rl.mcap.metadata import (
    METADATA_NAME,
    RECOVERY_METADATA_NAME,
    RUN_METADATA_NAME,
    TrialLedger,
    normalize_type,
    qos_from_yaml,
    rosbag2_metadata,
)
from sutton_rl.mcap.reader import LogError, walk_records
from sutton_rl.mcap.writer import McapWriter

#: The suffix of a recovered file's name: ``<stem>.recovered.mcap``.
SUFFIX = ".recovered.mcap"
#: Metadata records not copied: rebuilt from the content (``rosbag2``), or added anew.
_REBUILT = ("rosbag2", RECOVERY_METADATA_NAME)


#: Record classes of the loose (unchunked) records that are copied.
_LOOSE = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.METADATA: Metadata}


class RecoverError(Exception):
    """The file cannot be recovered (or needs no recovery); the message names it and why."""


@dataclass(frozen=True)
class Recovered:
    """What :func:`recover` wrote: counts of what was kept and what was left out."""

    source: Path
    output: Path
    messages: int
    chunks: int
    trials: int  # trial summaries kept
    skipped_chunks: int = 0  # complete but damaged (CRC, or a record that does not parse): left out
    orphan_messages: int = 0  # on a channel whose record was lost with a damaged chunk
    truncated: str | None = None  # the cut-off last record of the source
    notes: tuple[str, ...] = field(default_factory=tuple)

    def describe(self) -> str:
        """One line for the command's output."""
        text = (f"recovered {self.trials} trial summaries, {self.messages} messages in {self.chunks} chunks from "
                f"{self.source} into {self.output}")
        lost = []
        if self.truncated:
            lost.append(f"the cut-off last record ({self.truncated}) is not recoverable")
        if self.skipped_chunks:
            lost.append(f"{self.skipped_chunks} damaged chunks or records left out")
        if self.orphan_messages:
            lost.append(f"{self.orphan_messages} messages on unknown channels left out")
        return text + (f"; {'; '.join(lost)}" if lost else "")


def default_output(source: Path) -> Path:
    """``<dir>/<stem>.recovered.mcap`` for ``<dir>/<stem>.mcap``."""
    name = source.name[: -len(".mcap")] if source.name.endswith(".mcap") else source.name
    return source.with_name(name + SUFFIX)


def _stream(body: bytes | memoryview) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


class _Copier:
    """Copies records into a :class:`McapWriter`, keeping the ids, and counts what it sees."""

    def __init__(self, writer: McapWriter) -> None:
        self.w = writer
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.orphans = 0
        self.summaries = 0
        self.trials = TrialLedger()
        self.steps: dict[str, StepLedger] = {}  # namespace -> per-step counts

    def definition(self, rec: Schema | Channel) -> None:
        if isinstance(rec, Schema):
            if rec.id not in self.schemas:
                self.schemas[rec.id] = rec
                self.w.register_schema(rec.id, rec.name, rec.encoding, bytes(rec.data))
        elif rec.id not in self.channels:
            self.channels[rec.id] = rec
            self.w.register_channel(rec.id, rec.topic, rec.message_encoding, rec.schema_id, dict(rec.metadata))

    def message(self, msg: Message) -> None:
        ch = self.channels.get(msg.channel_id)
        if ch is None:
            self.orphans += 1
            return
        self.w.add_message(msg.channel_id, msg.log_time, bytes(msg.data), msg.publish_time, msg.sequence)
        ns, _, base = ch.topic.rpartition("/")
        if base in contract.STEP_TOPICS:
            self.steps.setdefault(ns, StepLedger()).saw_step(base, msg.data)
        elif base == contract.TRIAL_SUMMARY:
            try:
                values = contract.multiarray_data(bytes(msg.data))
            except ValueError:
                return
            key = contract.trial_key(values)
            if len(values) == len(contract.SUMMARY_FIELDS) and key is not None:  # else copied, not counted
                self.summaries += 1
                self.trials.saw(*key)
                self.steps.setdefault(ns, StepLedger()).saw_summary(values)

    def meta(self, md: Metadata) -> None:
        if md.name in _REBUILT:
            return
        self.metadata.append((md.name, dict(md.metadata)))
        self.w.add_metadata(md.name, md.metadata)


def _closing_records(copier: _Copier) -> Iterator[dict[str, str]]:
    """The ``sutton_rl.run`` records a recorder writes at close, for a graph recording of one pair."""
    head = next((m for name, m in copier.metadata if name == METADATA_NAME), {})
    if head.get("mode") != "graph":
        return  # the runner's files: nothing is received, so nothing can be missing
    latest: dict[int, dict[str, str]] = {}
    for name, m in copier.metadata:
        if name == RUN_METADATA_NAME and str(m.get("run", "")).isdigit():
            latest[int(m["run"])] = m
    for run, m in latest.items():
        try:
            copier.trials.announce(run, int(m.get("trials", "0") or 0))
        except ValueError:
            copier.trials.announce(run, 0)
    namespaces = [ns for ns, ledger in copier.steps.items() if ledger.runs]
    steps = copier.steps[namespaces[0]] if len(namespaces) == 1 else None
    for run in sorted(set(latest) | set(steps.runs if steps else ())):
        out = dict(latest.get(run, {}))
        if run in copier.trials.runs:
            out.update(copier.trials.keys(run))
        if steps is not None and run in steps.runs:
            out.update(steps.run(run).keys())
        out["run"] = str(run)
        yield out


def _rosbag2_record(copier: _Copier, file_name: str) -> dict[str, str]:
    w = copier.w
    topics = []
    for cid, ch in sorted(copier.channels.items()):
        schema = copier.schemas.get(ch.schema_id)
        try:
            type_name = normalize_type(schema.name) if schema is not None else ""
        except ValueError:
            type_name = schema.name if schema is not None else ""
        try:
            qos = qos_from_yaml(ch.metadata.get("offered_qos_profiles", ""))
        except ValueError:
            qos = ()
        topics.append((ch.topic, type_name, qos, w.channel_count(cid)))
    start = w.t_min or 0
    duration = max(0, w.t_max - start) if w.t_min is not None else 0
    return {"serialized_metadata": rosbag2_metadata(file_name, topics, start, duration, w.message_count)}


def recover(source: str | os.PathLike[str], output: str | os.PathLike[str] | None = None) -> Recovered:
    """Rewrite the unclosed MCAP file ``source`` into a complete, indexed file (see the module docstring).

    :class:`RecoverError` (one line) when ``source`` cannot be read, is no MCAP file, is
    already closed, or when ``output`` exists.
    """
    src = Path(source)
    out = Path(output) if output is not None else default_output(src)
    try:
        data = src.read_bytes()
    except OSError as exc:
        raise RecoverError(f"{src}: cannot read: {exc.strerror or exc}") from None
    state = SimpleNamespace(closed=False, truncated=None)
    try:
        framing = list(walk_records(src, data, state))
    except LogError as exc:
        raise RecoverError(str(exc)) from None
    if not framing or data[framing[0][1]] != Opcode.HEADER:
        raise RecoverError(f"{src}: no MCAP header record: nothing to recover")
    if state.closed:
        raise RecoverError(f"{src} is complete (it has its summary and footer): nothing to recover")
    if out.exists():
        raise RecoverError(f"{out} exists: not overwritten (remove it, or give another --out)")
    mv = memoryview(data)
    _, pos, end = framing[0]
    header = Header.read(_stream(mv[pos + 9: end]))
    skipped = 0
    notes: list[str] = []
    try:
        with atomic_open(out, "the recovered recording") as fh:
            w = McapWriter(fh, header.profile, f"{header.library} (recovered by sutton_rl {__version__})", "zstd")
            copier = _Copier(w)
            for op, pos, end in framing[1:]:
                body = mv[pos + 9: end]
                if op == Opcode.CHUNK:
                    try:
                        recs = list(breakup_chunk(Chunk.read(_stream(body)), validate_crc=True))
                    except Exception as exc:  # noqa: BLE001 - mcap raises several types for a damaged chunk
                        skipped += 1
                        notes.append(f"chunk at byte {pos} is damaged and was left out ({type(exc).__name__})")
                        continue
                    for rec in recs:
                        if isinstance(rec, Message):
                            copier.message(rec)
                        elif isinstance(rec, (Schema, Channel)):
                            copier.definition(rec)
                    w.end_chunk()
                elif op in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA):
                    try:
                        rec = (Message.read(_stream(body), end - pos - 9) if op == Opcode.MESSAGE
                               else _LOOSE[op].read(_stream(body)))
                    except Exception as exc:  # noqa: BLE001 - a damaged record: mcap raises what its parsing meets
                        skipped += 1
                        notes.append(f"a {Opcode(op).name.lower()} record at byte {pos} is damaged and was left out "
                                     f"({type(exc).__name__})")
                        continue
                    if isinstance(rec, Message):
                        copier.message(rec)
                    elif isinstance(rec, Metadata):
                        copier.meta(rec)
                    else:
                        copier.definition(rec)
                elif op == Opcode.ATTACHMENT:
                    notes.append(f"an attachment at byte {pos} was left out (sutton_rl writes none)")
                # Indexes, statistics, data end and summary records are rebuilt by the writer.
            w.end_chunk()
            for meta in _closing_records(copier):
                w.add_metadata(RUN_METADATA_NAME, meta)
            w.add_metadata(RECOVERY_METADATA_NAME, {
                "source": src.name, "source_bytes": str(len(data)), "truncated": state.truncated or "",
                "skipped_chunks": str(skipped), "orphan_messages": str(copier.orphans), "version": __version__})
            w.add_metadata("rosbag2", _rosbag2_record(copier, out.name))
            w.finish()
            messages, chunks = w.message_count, w.chunk_count
    except WriteFailed as exc:  # one line: the path, the free bytes; nothing is left behind
        raise RecoverError(str(exc)) from None
    return Recovered(src, out, messages, chunks, copier.summaries, skipped, copier.orphans, state.truncated,
                     tuple(notes))

