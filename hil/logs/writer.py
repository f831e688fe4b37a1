"""The run log: one MCAP file per bench run, opened in Foxglove with no setup.

Every message is JSON (message encoding ``json``) on a channel whose schema is a JSON
Schema (schema encoding ``jsonschema``), so Foxglove knows every field's name and type
and can plot ``/ema/state.position_mm`` straight away; ``/events`` uses Foxglove's own
``foxglove.Log`` schema, so the Log panel shows it. docs/log-format.md is the format as
a product interface; this module is its one writer and its reference reader.

Time base: ``log_time = publish_time = start_epoch_ns + round(t_s * 1e9)``, with ``t_s``
the run time [s] (simulated time in a virtual-time run).

Crash safety: chunks are zstd-compressed and closed *by run time*: the first message
written at or after ``flush_period_s`` of run time since the last flush closes the open
chunk and flushes the file to the OS. A process killed at run time ``t`` (SIGKILL, a
crash) therefore leaves every message with ``t_s <= t - flush_period_s`` in the file; the
readers here read such a file (no summary, a torn last record) and say
``complete=False``.

Not thread-safe: one thread (the bench loop) writes.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import struct
import time
from collections.abc import Callable, Iterable, Mapping
from itertools import chain
from pathlib import Path
from typing import IO, Any

import orjson
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from hil import __version__
from hil.logs.integrity import CHANNEL_TABLE_CRC_KEY, CHANNEL_TABLE_KEY, table_crc
from hil.logs.schemas import FORMAT_VERSION, LOG_LEVELS, TOPICS, Topic, schema_data

LIBRARY = f"ema-hil/{__version__} runlog/{FORMAT_VERSION} {LIBRARY_IDENTIFIER}"

# Chunks are closed by run time (flush_period_s); chunk_size only caps one chunk's size,
# and it is kept small on purpose: closing a chunk (its message index and zstd, in the
# calling thread) costs ~1.5 us per message in it, so a 0.5 s chunk of ~2000 messages would
# stall one 1 ms tick by ~3 ms. At 32 KiB (~30 ms of a 4-topic 1 kHz run) the stall is
# ~0.3 ms, for a file ~5 % bigger than with 1 MiB chunks (runlog_benchmark; 16 KiB: ~0.2 ms
# and +15 %, 64 KiB: ~0.6 ms and +2 %).
CHUNK_SIZE_BYTES = 32 * 1024

# The next flush is due 1 ns (the log's time resolution) early, so that float rounding of
# t_s (0.1 + 0.2 > 0.3) never pushes a message at exactly flush_period_s out of the bound.
_T_SLACK_S = 1e-9


# A Message record's head: opcode, record length, channel id, sequence, log and publish
# time (the MCAP spec's field order; mcap's Message.write packs the same fields one call each).
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_OP_MESSAGE = int(Opcode.MESSAGE)
# A MessageIndex record's head: opcode, record length, channel id, entries' byte length.
_INDEX_HEAD = struct.Struct("<BQHI")
_OP_MESSAGE_INDEX = int(Opcode.MESSAGE_INDEX)
_MESSAGE_FIXED = _MESSAGE_HEAD.size - 9  # record bytes before the data (after opcode, length)


def _widen(span, empty: bool, log_time: int) -> None:
    """Widen the ``message_start_time`` .. ``message_end_time`` of ``span`` (mcap's file
    statistics or its open chunk) to ``log_time`` [ns], as mcap does (``empty``: the
    first message sets the start)."""
    if empty or log_time < span.message_start_time:
        span.message_start_time = log_time
    if log_time > span.message_end_time:
        span.message_end_time = log_time


class _PackedMessageIndex(MessageIndex):
    """mcap's MessageIndex record, written with one ``struct.pack`` for all its entries
    instead of two calls per message (the chunk's close, every ~30 ms of a bench run)."""

    def write(self, stream) -> None:
        n = len(self.records)
        stream.write(_INDEX_HEAD.pack(_OP_MESSAGE_INDEX, 6 + 16 * n, self.channel_id, 16 * n))
        stream.write(struct.pack(f"<{2 * n}Q", *chain.from_iterable(self.records)))


class _ChunkWriter(Writer):
    """mcap's :class:`~mcap.writer.Writer` with a cheaper ``add_message`` for chunked files.

    Why: the stock path builds a ``Message`` dataclass, then packs its five fields with five
    ``struct.pack`` calls, a seek back to patch the record length, and updates two sets of
    statistics through method calls: ~8 us of Python per message, three messages per
    1 ms bench tick. This one packs the record head in one call and updates the *same*
    statistics, chunk builder and message index as mcap does, in mcap's own objects, so
    the file is the stock writer's byte for byte (``tests/test_runlog.py`` writes one run
    both ways and compares the bytes). The chunk's message indexes are
    :class:`_PackedMessageIndex`, the same records packed in one call. Everything else
    (chunks, zstd, the summary) is mcap's own code.

    It reaches mcap's private writer state (``_Writer__statistics``,
    ``_Writer__chunk_builder``); if a future mcap renames it, ``fast`` is False and every
    message takes mcap's own ``add_message`` unchanged.
    """

    def __init__(self, *args, chunk_size: int, **kwargs):
        super().__init__(*args, chunk_size=chunk_size, **kwargs)
        self._stats = getattr(self, "_Writer__statistics", None)
        self._chunk = getattr(self, "_Writer__chunk_builder", None)
        self._chunk_limit = chunk_size
        records = getattr(self._chunk, "record_writer", None)
        self.fast = (self._stats is not None and self._chunk is not None
                     and hasattr(records, "_buffer")
                     and hasattr(self, "_Writer__maybe_finalize_chunk"))

    def chunk_bytes(self) -> int:
        """Bytes of records in the open chunk (0 when there is none)."""
        return self._chunk.count if self._chunk is not None else 0

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        if not self.fast:
            return super().add_message(channel_id, log_time, data, publish_time, sequence)
        st = self._stats  # Writer.add_message's statistics
        _widen(st, st.message_count == 0, log_time)
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        cb = self._chunk  # ChunkBuilder.add_message's
        _widen(cb, cb.num_messages == 0, log_time)
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = _PackedMessageIndex(
                channel_id=channel_id, records=[])
        buf = cb.record_writer._buffer  # the chunk's records (a BytesIO), read at its end
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        buf.write(_MESSAGE_HEAD.pack(_OP_MESSAGE, _MESSAGE_FIXED + len(data), channel_id,
                                     sequence, log_time, publish_time))
        buf.write(data)
        if buf.tell() > self._chunk_limit:
            self._Writer__maybe_finalize_chunk()


# --- writing ------------------------------------------------------------------------------

def _json_default(obj: Any) -> Any:
    """numpy scalars and arrays (and anything else with ``tolist``) become JSON values."""
    tolist = getattr(obj, "tolist", None)
    if tolist is None:
        raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
    return tolist()


def finite(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (JSON null)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite(v) for v in obj]
    tolist = getattr(obj, "tolist", None)  # numpy values, as _json_default converts them
    return obj if tolist is None else finite(tolist())


# check_circular off: messages are trees, and the check costs on every write.
_ENCODE = json.JSONEncoder(separators=(",", ":"), check_circular=False,
                           default=_json_default).encode
_ORJSON = orjson.dumps


def encode_message(msg: Mapping[str, Any]) -> bytes:
    """``msg`` as the compact JSON the log stores. NaN and +-inf, which JSON cannot carry
    (Foxglove would reject the message), become null.

    orjson first: ~10x cheaper than the standard library on a bench message (three per
    1 ms tick), and it writes non-finite floats as null itself. Anything it refuses
    (integers beyond 64 bits, keys that are not strings) takes the standard library's
    path, whose result is the same JSON values (orjson spells exponents ``1e-7`` where
    the standard library writes ``1e-07``; both read back to the same float)."""
    try:
        return _ORJSON(msg, default=_json_default)
    except (orjson.JSONEncodeError, TypeError):
        pass
    text = _ENCODE(msg)
    if "NaN" in text or "Infinity" in text:  # may be a string value: then nothing changes
        text = _ENCODE(finite(msg))
    return text.encode()


class RunLog:
    """The MCAP log of one bench run.

    ``path``: the file to create (parent directories too); an existing file is never
    overwritten (FileExistsError). ``start_epoch_ns``: wall-clock time of run time 0 [ns
    since the Unix epoch]. ``metadata``: name -> {key: value} string maps, one MCAP
    metadata record each (e.g. "plan", "bench", "parameters", "software", "run"); the
    "run" record also gets ``format_version`` (and start time, flush period) from here.
    ``attachments``: (name, data, media type); ``data`` is bytes, or a path (str or
    PathLike) whose bytes are stored, under the file's name when ``name`` is "".
    ``flush_period_s``: the most run time [s] a crash may lose. ``profile``: the MCAP
    header's profile ("" = no well-known profile). ``tee``: called with (topic, log time
    [ns], encoded message) after each message is written (``hil run --live``:
    :meth:`hil.logs.live.LiveView.offer`); it must not block.
    """

    def __init__(self, path: str | os.PathLike[str], *, start_epoch_ns: int,
                 metadata: Mapping[str, Mapping[str, str]],
                 attachments: Iterable[tuple[str, str | bytes | os.PathLike[str], str]] = (),
                 flush_period_s: float = 0.5, profile: str = "",
                 topics: Mapping[str, Topic] | None = None,
                 tee: Callable[[str, int, bytes], None] | None = None):
        topics = TOPICS if topics is None else topics
        self._tee = tee
        if not (isinstance(start_epoch_ns, int) and start_epoch_ns >= 0):
            raise ValueError(f"start_epoch_ns must be an int >= 0, got {start_epoch_ns!r}")
        if not (flush_period_s > 0 and math.isfinite(flush_period_s)):
            raise ValueError(f"flush_period_s must be > 0, got {flush_period_s!r}")
        records = _metadata_records(metadata, start_epoch_ns, flush_period_s)
        files = [_attachment(a) for a in attachments]  # read them before creating the log

        self.path = Path(path)
        self.start_epoch_ns = start_epoch_ns
        self.flush_period_s = float(flush_period_s)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = open(self.path, "xb")  # closed in close()
        try:
            # Data CRCs on: the DataEnd record's CRC is the only one MCAP has over the
            # metadata (hil.logs.integrity checks it); it costs one crc32 per flush.
            self._writer = _ChunkWriter(self._file, chunk_size=CHUNK_SIZE_BYTES,
                                        compression=CompressionType.ZSTD,
                                        enable_data_crcs=True)
            self._writer.start(profile=profile, library=LIBRARY)
            self._channels: dict[str, int] = {}
            for topic in topics.values():
                schema_id = self._writer.register_schema(
                    topic.schema_name, "jsonschema", schema_data(topic))
                self._channels[topic.name] = self._writer.register_channel(
                    topic.name, "json", schema_id)
            # The Channel records go into the first chunk, with the first messages; if a
            # crashed run's first chunk is damaged, this table (in a metadata record,
            # written before any chunk) still says which topic each channel id is.
            table = json.dumps({str(cid): {"topic": name, "schema": topics[name].schema_name}
                                for name, cid in self._channels.items()},
                               separators=(",", ":"))
            records["run"].update({CHANNEL_TABLE_KEY: table,
                                   CHANNEL_TABLE_CRC_KEY: table_crc(table)})
            for name, data in records.items():
                self._writer.add_metadata(name, data)
            for name, data, media_type, create_time in files:
                self._writer.add_attachment(create_time=create_time,
                                            log_time=start_epoch_ns, name=name,
                                            media_type=media_type, data=data)
            self._writer.flush()  # header, metadata and attachments survive a crash now
        except BaseException:
            # A log that never started holds nothing of the run: do not leave it behind
            # to block the next attempt at the same name.
            self._file.close()
            self.path.unlink(missing_ok=True)
            raise
        self._next_flush_t_s = self.flush_period_s - _T_SLACK_S
        self._last_t_s = 0.0
        self._closed = False

    # The hot path: ~5 calls per 1 ms tick (see runlog_benchmark for its cost).
    def write(self, topic: str, t_s: float, msg: Mapping[str, Any]) -> None:
        """Log ``msg`` on ``topic`` at run time ``t_s`` [s]. Unknown topic: ValueError.

        ``t_s`` should not go back between calls: the crash bound (flush_period_s) is
        counted on it, so a message logged late is safe only flush_period_s after the
        newest run time, and readers of a crashed log sort it back by log time."""
        channel_id = self._channels.get(topic)
        if channel_id is None:
            if self._closed:
                raise ValueError(f"run log {self.path} is closed")
            raise ValueError(f"unknown run-log topic {topic!r}; topics: {sorted(TOPICS)}")
        log_time = self.start_epoch_ns + round(t_s * 1e9)
        data = encode_message(msg)
        self._writer.add_message(channel_id, log_time, data, log_time)
        if self._tee is not None:  # after the log has it: a viewer never costs the log
            self._tee(topic, log_time, data)
        self._last_t_s = t_s
        if t_s >= self._next_flush_t_s:
            self.flush(t_s)

    def event(self, t_s: float, level: int | str, message: str, name: str = "hil") -> None:
        """A ``foxglove.Log`` on /events at run time ``t_s`` [s]; ``level`` 1..5 or
        DEBUG/INFO/WARNING/ERROR/FATAL."""
        lvl = LOG_LEVELS.get(level.upper()) if isinstance(level, str) else level
        if lvl not in LOG_LEVELS.values() or isinstance(lvl, bool):
            raise ValueError(f"log level must be 1..5 or one of {list(LOG_LEVELS)}, "
                             f"got {level!r}")
        sec, nsec = divmod(self.start_epoch_ns + round(t_s * 1e9), 1_000_000_000)
        self.write("/events", t_s, {"timestamp": {"sec": sec, "nsec": nsec}, "level": lvl,
                                    "message": str(message), "name": name, "file": "",
                                    "line": 0})

    def write_raw(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Store an already encoded message (a copy from another run log) as it is."""
        self._writer.add_message(self._channels[topic], log_time_ns, data, log_time_ns)

    def idle(self, horizon_s: float = 0.0) -> None:
        """Housekeeping for the time between two bench ticks (the real-time loop calls it
        when it has time to spare): close the open chunk once it holds half of
        ``CHUNK_SIZE_BYTES``, and do the run-time flush that is due within ``horizon_s``
        of run time [s] now. Either would otherwise fall inside the tick that fills the
        chunk or reaches the flush time, and a chunk's zstd costs a 1 ms tick 0.1-0.7 ms.
        Closing a chunk early only makes chunks smaller; flushing early only makes the
        crash bound tighter. Nothing to do, or a closed log: nothing happens."""
        if self._closed:
            return
        if self._last_t_s + horizon_s >= self._next_flush_t_s:
            self.flush(self._last_t_s)
        elif self._writer.chunk_bytes() >= CHUNK_SIZE_BYTES // 2:
            self._writer.flush()

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        """One more metadata record, e.g. results known only at the end ("timing")."""
        if self._closed:
            raise ValueError(f"run log {self.path} is closed")
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def flush(self, t_s: float | None = None) -> None:
        """Close the open chunk and hand everything written so far to the OS (no fsync: a
        killed process loses nothing handed over; a power cut may). ``write`` calls this
        every ``flush_period_s`` of run time; ``t_s`` restarts that period."""
        # Writer.flush() is mcap's public "finish the chunk in progress and flush the
        # stream" (mcap >= 1.6; C++ closeLastChunk, TypeScript flush). A size-only
        # chunk_size would bound the loss in bytes, not in run time, and a quiet run
        # would sit in memory for minutes.
        self._writer.flush()
        if t_s is not None:
            self._next_flush_t_s = t_s + self.flush_period_s - _T_SLACK_S

    def close(self) -> None:
        """Write the summary (index, statistics) and footer, fsync and close. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._channels = {}  # write() after close raises instead of writing past the footer
        try:
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def next_flush_t_s(self) -> float:
        """Run time [s] from which the next write closes the open chunk."""
        return self._next_flush_t_s

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is not None and not self._closed:
            # Say in the log itself why it ends here. A failure to say it must not hide
            # the exception that is propagating, nor keep the file from being finished.
            with contextlib.suppress(Exception):
                self.event(self._last_t_s, "ERROR",
                           f"run log closed on {exc_type.__name__}: {exc}")
        self.close()


def _metadata_records(metadata: Mapping[str, Mapping[str, str]], start_epoch_ns: int,
                      flush_period_s: float) -> dict[str, dict[str, str]]:
    """The caller's records, checked (MCAP metadata is str -> str), plus what RunLog owns
    in "run"."""
    out: dict[str, dict[str, str]] = {}
    for name, record in metadata.items():
        if not isinstance(name, str) or not isinstance(record, Mapping):
            raise ValueError(f"metadata must map names to {{str: str}}, got {name!r}")
        for k, v in record.items():
            if not (isinstance(k, str) and isinstance(v, str)):
                raise ValueError(f"metadata {name!r}: keys and values must be str, got "
                                 f"{k!r}: {v!r}")
        out[name] = dict(record)
    run = out.setdefault("run", {})
    if run.get("format_version", FORMAT_VERSION) != FORMAT_VERSION:
        raise ValueError(f"metadata run/format_version is written by RunLog "
                         f"({FORMAT_VERSION}), got {run['format_version']!r}")
    start = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(start_epoch_ns // 10**9))
    run.update(format_version=FORMAT_VERSION, start_epoch_ns=str(start_epoch_ns),
               start_utc=f"{start}.{start_epoch_ns % 10**9:09d}Z",
               flush_period_s=repr(float(flush_period_s)))
    return out


def _attachment(item: tuple[str, str | bytes | os.PathLike[str], str]
                ) -> tuple[str, bytes, str, int]:
    """(name, data, media type, create time [ns]) of one attachment argument."""
    name, data, media_type = item
    if isinstance(data, bytes | bytearray | memoryview):
        return name, bytes(data), media_type, 0
    p = Path(data)
    return name or p.name, p.read_bytes(), media_type, p.stat().st_mtime_ns
