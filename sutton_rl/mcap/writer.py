"""A lean MCAP record writer: chunks, indexes, statistics, summary and footer.

It knows nothing of ROS or of sutton_rl's records: it writes the records of the MCAP
specification (https://mcap.dev/spec) and keeps the byte counts a disk budget needs
(:mod:`sutton_rl.mcap.recording` uses it; the rosbag2 specifics are in
:mod:`sutton_rl.mcap.metadata`).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Mapping
from typing import IO

import numpy as np

MAGIC = b"\x89MCAP0\r\n"
#: zstd level of the chunks: 1, the MCAP C++ library's "Default" that rosbag2 uses; on a
#: 120-step trajectory it took a fifth less time than level 3 for 0.5 % more bytes (measured).
ZSTD_LEVEL = 1

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
_OP_METADATA, _OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F

_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<BQHIQQ")  # record prefix + channel, sequence, log_time, publish_time
#: _MSG as a numpy record (31 bytes, packed), for :meth:`McapWriter.add_messages`.
_MSG_DTYPE = np.dtype([("op", "u1"), ("len", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                       ("log_time", "<u8"), ("publish_time", "<u8")])
#: Fewer messages than this are added one by one (the array's set-up costs more).
_BATCH_MIN = 8
_Q = struct.Struct("<Q")
_QQ = struct.Struct("<QQ")
_HQ = struct.Struct("<HQ")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")

#: Bytes an MCAP file needs beyond its data: data end, summary offsets, footer, magic.
_TAIL_BYTES = 13 + 7 * 26 + 29 + 8
#: Upper bound of a chunk record's framing (times, sizes, crc, compression name).
_CHUNK_FRAMING = 9 + 40 + 8
#: A chunk index record without its per-channel offsets.
_CHUNK_INDEX_BYTES = 9 + 32 + 4 + 8 + 8 + 8 + 16


def _s(text: str) -> bytes:
    raw = text.encode()
    return _U32.pack(len(raw)) + raw


def _map(mapping: Mapping[str, str]) -> bytes:
    body = b"".join(_s(k) + _s(v) for k, v in mapping.items())
    return _U32.pack(len(body)) + body


def _record(op: int, content: bytes) -> bytes:
    return _REC.pack(op, len(content)) + content


def compressed_bound(n: int) -> int:
    """An upper bound of ``n`` bytes once compressed (zstd / lz4 worst-case expansion, generously)."""
    return n + n // 128 + 64


def _zstd() -> Callable[[bytes], bytes]:
    import zstandard

    return zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress  # one context for the whole file


def _lz4() -> Callable[[bytes], bytes]:
    import lz4.frame

    return lz4.frame.compress


#: Chunk compressions by name, each a factory of a compression function (``zstd`` is what
#: docs/RECORDING.md prescribes; the libraries are the ones the mcap package reads with).
COMPRESSORS: dict[str, Callable[[], Callable[[bytes], bytes]]] = {"zstd": _zstd, "lz4": _lz4, "none": lambda: bytes}
COMPRESSIONS: tuple[str, ...] = tuple(COMPRESSORS)


class McapWriter:
    """A lean MCAP writer: one chunk per :meth:`end_chunk`, exact size bookkeeping.

    The ``mcap`` package's Writer builds every record in Python and creates a new zstd
    context for each chunk; with a chunk per trial that made recording cost more than
    learning.  This writer packs records with ``struct``, reuses one compressor, and
    knows at any time how many bytes the file would have if finished now, which the disk
    budget needs.  Layout: magic, header, metadata records and chunks (schemas and
    channels inside the chunk that first uses them, each chunk followed by its message
    indexes), data end, then the summary (schemas, channels, statistics, chunk indexes,
    metadata indexes, summary offsets), footer and magic, as the MCAP spec describes.
    """

    def __init__(self, fh: IO[bytes], profile: str, library: str, compression: str) -> None:
        self._fh = fh
        self._compression = "" if compression == "none" else compression
        self._compress = COMPRESSORS[compression]()
        self.position = 0
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._summary_len = 0  # bytes of the records above, kept as they are added
        self._counts: dict[int, int] = {}
        self.message_count = 0
        self.chunk_count = 0
        self.metadata_count = 0
        self.t_min: int | None = None
        self.t_max = 0
        self._chunk = bytearray()
        self._index: dict[int, list[int]] = {}  # channel -> flat [log_time, offset, ...] of the open chunk
        self._c_min = 0
        self._c_max = 0
        self._emit(MAGIC + _record(_OP_HEADER, _s(profile) + _s(library)))
        self._good = self._state()

    def _emit(self, data: bytes) -> None:
        view = memoryview(data)
        while view:  # an unbuffered file may take part of it (a disk filling up), then raise
            n = self._fh.write(view)
            if n is None:
                raise BlockingIOError("the MCAP file is non-blocking and took nothing")
            view = view[n:]
        self.position += len(data)

    # -- the last whole state (see rollback)

    def _state(self) -> tuple:
        return (self.position, len(self._schemas), len(self._channels), len(self._chunk_indexes),
                len(self._metadata_indexes), self._summary_len, dict(self._counts), self.message_count,
                self.chunk_count, self.metadata_count, self.t_min, self.t_max)

    @property
    def committed(self) -> int:
        """Bytes of the file up to the end of the last chunk (or metadata) written whole."""
        return self._good[0]

    @property
    def schemas_registered(self) -> int:
        """Schemas registered (ids ``1..n`` in the order of registration)."""
        return len(self._schemas)

    @property
    def channels_registered(self) -> int:
        """Channels registered (ids ``1..n`` in the order of registration)."""
        return len(self._channels)

    def rollback(self) -> None:
        """Forget everything since the last :meth:`end_chunk` that returned, and cut the file back to it.

        After a failed write (a full disk): the open chunk, a half-written chunk or metadata
        record and their indexes are gone, so :meth:`finish` writes a summary of whole chunks
        only.  Schemas and channels registered since are forgotten too (their records were in
        the lost chunk).  The file must be seekable; ``OSError`` if it cannot be cut.
        """
        (pos, n_schemas, n_channels, n_chunks, n_meta, self._summary_len, counts, self.message_count,
         self.chunk_count, self.metadata_count, self.t_min, self.t_max) = self._good
        self._fh.truncate(pos)
        self._fh.seek(pos)
        self.position = pos
        del self._schemas[n_schemas:], self._channels[n_channels:]
        del self._chunk_indexes[n_chunks:], self._metadata_indexes[n_meta:]
        self._counts = dict(counts)
        self._chunk = bytearray()
        self._index = {}

    # -- sizes

    @property
    def pending_bytes(self) -> int:
        """Uncompressed bytes of the chunk in progress."""
        return len(self._chunk)

    def chunk_overhead(self, extra_channels: int = 0, extra_messages: int = 0) -> int:
        """Bytes the open chunk adds beyond its compressed records when it is ended."""
        k = len(self._index) + extra_channels
        n = sum(len(v) for v in self._index.values()) // 2 + extra_messages
        return _CHUNK_FRAMING + 15 * k + 16 * n + _CHUNK_INDEX_BYTES + 10 * k

    def summary_bytes(self) -> int:
        """Bytes :meth:`finish` writes after the data (excluding the open chunk)."""
        return self._summary_len + 9 + 46 + 10 * len(self._counts) + _TAIL_BYTES

    # -- records

    def register_schema(self, schema_id: int, name: str, encoding: str, data: bytes) -> None:
        rec = _record(_OP_SCHEMA, _U16.pack(schema_id) + _s(name) + _s(encoding) + _U32.pack(len(data)) + data)
        self._schemas.append(rec)
        self._summary_len += len(rec)
        self._chunk += rec

    def register_channel(self, channel_id: int, topic: str, encoding: str, schema_id: int,
                         metadata: Mapping[str, str]) -> None:
        rec = _record(_OP_CHANNEL, _U16.pack(channel_id) + _U16.pack(schema_id) + _s(topic) + _s(encoding)
                      + _map(metadata))
        self._channels.append(rec)
        self._summary_len += len(rec)
        self._counts[channel_id] = 0
        self._chunk += rec

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        # The recorder's per-message path (tens of thousands a second): comparisons, not min()/max() calls.
        chunk = self._chunk
        index = self._index
        if not index:  # the chunk's first message
            self._c_min = self._c_max = log_time
        elif log_time < self._c_min:
            self._c_min = log_time
        elif log_time > self._c_max:
            self._c_max = log_time
        idx = index.get(channel_id)
        if idx is None:
            idx = index[channel_id] = []
        idx += (log_time, len(chunk))
        chunk += _MSG.pack(_OP_MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
        chunk += data
        self._counts[channel_id] += 1
        self.message_count += 1
        if self.t_min is None or log_time < self.t_min:
            self.t_min = log_time
        if log_time > self.t_max:
            self.t_max = log_time

    def add_messages(self, channel_id: int, log_times: list[int], datas: list[bytes],
                     publish_times: list[int]) -> None:
        """:meth:`add_message` for many messages of one channel (sequence 0), in order: the same bytes.

        The recorder's batches of one per-step topic, whose messages have one length: their
        records are built as one array (a loop of :meth:`add_message` otherwise).
        """
        n = len(datas)
        size = len(datas[0]) if n else 0
        if n < _BATCH_MIN or any(len(d) != size for d in datas):
            for log_time, data, publish_time in zip(log_times, datas, publish_times):
                self.add_message(channel_id, log_time, data, publish_time)
            return
        chunk = self._chunk
        step = _MSG.size + size
        recs = np.empty(n, dtype=np.dtype([("head", _MSG_DTYPE), ("data", "V", size)]) if size else _MSG_DTYPE)
        head = recs["head"] if size else recs
        head["op"], head["len"], head["channel"], head["sequence"] = _OP_MESSAGE, 22 + size, channel_id, 0
        head["log_time"], head["publish_time"] = log_times, publish_times
        if size:
            recs["data"] = np.frombuffer(b"".join(datas), dtype=f"V{size}")
        offsets = np.arange(len(chunk), len(chunk) + n * step, step, dtype=np.int64)
        chunk += recs.tobytes()
        lo, hi = min(log_times), max(log_times)
        index = self._index
        if not index:  # the chunk's first messages
            self._c_min, self._c_max = lo, hi
        else:
            self._c_min, self._c_max = min(self._c_min, lo), max(self._c_max, hi)
        idx = index.get(channel_id)
        if idx is None:
            idx = index[channel_id] = []
        idx += np.column_stack((np.asarray(log_times, dtype=np.int64), offsets)).ravel().tolist()
        self._counts[channel_id] += n
        self.message_count += n
        if self.t_min is None or lo < self.t_min:
            self.t_min = lo
        if hi > self.t_max:
            self.t_max = hi

    def channel_count(self, channel_id: int) -> int:
        """Messages written on a channel."""
        return self._counts.get(channel_id, 0)

    def add_metadata(self, name: str, mapping: Mapping[str, str]) -> None:
        rec = _record(_OP_METADATA, _s(name) + _map(mapping))
        offset = self.position
        self._emit(rec)
        index = _record(_OP_METADATA_INDEX, _QQ.pack(offset, len(rec)) + _s(name))
        self._metadata_indexes.append(index)
        self._summary_len += len(index)
        self.metadata_count += 1

    def end_chunk(self) -> None:
        """Write the chunk in progress (if it holds messages) and its indexes; flush to the OS."""
        if self._index:
            raw = bytes(self._chunk)
            comp = self._compress(raw)
            head = struct.pack("<QQQI", self._c_min, self._c_max, len(raw), zlib.crc32(raw)) + _s(self._compression)
            chunk_rec = _record(_OP_CHUNK, head + _Q.pack(len(comp)) + comp)
            start = self.position
            parts = [chunk_rec]
            offsets = []
            pos = start + len(chunk_rec)
            for cid, entries in self._index.items():
                arr = np.array(entries, dtype="<u8").tobytes()
                rec = _record(_OP_MESSAGE_INDEX, _U16.pack(cid) + _U32.pack(len(arr)) + arr)
                offsets.append(_HQ.pack(cid, pos))
                parts.append(rec)
                pos += len(rec)
            mi_len = pos - start - len(chunk_rec)
            off_map = b"".join(offsets)
            index = _record(
                _OP_CHUNK_INDEX,
                _QQ.pack(self._c_min, self._c_max) + _QQ.pack(start, len(chunk_rec)) + _U32.pack(len(off_map))
                + off_map + _Q.pack(mi_len) + _s(self._compression) + _QQ.pack(len(comp), len(raw)))
            self._emit(b"".join(parts))  # first: a failed write leaves no index of it
            self._chunk_indexes.append(index)
            self._summary_len += len(index)
            self.chunk_count += 1
            self._chunk = bytearray()
            self._index = {}
        self._fh.flush()
        self._good = self._state()

    def finish(self) -> None:
        """End the chunk, write data end, the summary and the footer (the file stays open)."""
        self.end_chunk()
        self._emit(_record(_OP_DATA_END, _U32.pack(0)))
        summary_start = self.position
        stats = (struct.pack("<QHIIIIQQ", self.message_count, len(self._schemas), len(self._channels), 0,
                             self.metadata_count, self.chunk_count, self.t_min or 0, self.t_max)
                 + _U32.pack(10 * len(self._counts))
                 + b"".join(_HQ.pack(c, n) for c, n in sorted(self._counts.items())))
        groups = [(_OP_SCHEMA, self._schemas), (_OP_CHANNEL, self._channels),
                  (_OP_STATISTICS, [_record(_OP_STATISTICS, stats)]), (_OP_CHUNK_INDEX, self._chunk_indexes),
                  (_OP_METADATA_INDEX, self._metadata_indexes)]
        body = bytearray()
        offsets = bytearray()
        for op, recs in groups:
            if recs:
                data = b"".join(recs)
                offsets += _record(_OP_SUMMARY_OFFSET, bytes([op]) + _QQ.pack(summary_start + len(body), len(data)))
                body += data
        offset_start = summary_start + len(body)
        body += offsets
        footer_head = _REC.pack(_OP_FOOTER, 20) + _QQ.pack(summary_start, offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(body))
        self._emit(bytes(body) + footer_head + _U32.pack(crc) + MAGIC)
        self._fh.flush()


#: A message record's framing (opcode, length, channel, sequence, two times).
MESSAGE_RECORD_BYTES = 31


def metadata_record_bytes(name: str, mapping: Mapping[str, str]) -> int:
    """Upper bound of a metadata record (and of its index) in bytes."""
    return 64 + len(name) + sum(len(k.encode()) + len(v.encode()) + 8 for k, v in mapping.items())
