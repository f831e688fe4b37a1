"""Reading run logs (docs/log-format.md): what a log holds, its messages, its attachments.

Every reader here checks what it reads against the CRCs MCAP has (:mod:`hil.logs.integrity`):
a damaged chunk is reported as damaged, never read as if it were whole. :func:`read_log`
walks the whole file, so it is the integrity check of a log; the message readers use an
intact summary's index when there is one and walk the file (a crashed run, a damaged
summary) when not.

The writer is :class:`hil.logs.writer.RunLog`, the topics and schemas are in
:mod:`hil.logs.schemas`.
"""

from __future__ import annotations

import heapq
import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import orjson
from mcap.reader import make_reader
from mcap.records import Channel

from hil.logs.integrity import (
    PARSE_ERRORS,
    ChunkRef,
    Damage,
    LogDamaged,
    LogError,
    Walk,
    chunk_data,
    chunk_messages,
    declared_channels,
    end_damage,
    footer,
    mapped,
    summary_damage,
    walk,
)
from hil.logs.schemas import FORMAT_VERSION
from hil.logs.writer import encode_message


class LogFormatError(ValueError):
    """The log's format_version is one this software cannot read (a newer one)."""


# What changed since each older format: the text of the warning a converted read gives.
CHANGES = {
    "1": "format 1 wrote the motor speed negative while extending; format 2 follows seed "
         "000 eq. 13 (positive while extending), so speeds were negated on read and the "
         "verdicts' plateau speed was given the stroke's sign",
}
_SPEED_TOPICS = ("/ema/state", "/model/ema/state")
CONVERTED_TOPICS = (*_SPEED_TOPICS, "/model/error", "/verdict", "/replay/stroke")


def conversion_warning(path: str | os.PathLike[str], version: str) -> str:
    return (f"{path}: run-log format_version {version}, converted to {FORMAT_VERSION} on "
            f"read: {CHANGES[version]}")


def _negated(v: Any) -> Any:
    return -v if isinstance(v, int | float) and not isinstance(v, bool) else v


def upgrade_message(version: str | None, topic: str, msg: dict[str, Any]) -> dict[str, Any]:
    """One decoded message of a ``version`` log, in the current format (a new dict when
    anything changes). ``version`` None or current: unchanged."""
    if version != "1" or topic not in CONVERTED_TOPICS:
        return msg
    msg = dict(msg)
    if topic in _SPEED_TOPICS:
        for k in ("speed_rpm", "speed_demand_rpm"):
            if k in msg:
                msg[k] = _negated(msg[k])
    elif topic == "/model/error":
        if "speed_rpm" in msg:
            msg["speed_rpm"] = _negated(msg["speed_rpm"])
    elif topic == "/replay/stroke":
        sig = msg.get("signals")
        if isinstance(sig, dict) and isinstance(sig.get("speed_rpm"), dict):
            speed = dict(sig["speed_rpm"])
            speed["max_error"] = _negated(speed.get("max_error"))
            msg["signals"] = {**sig, "speed_rpm": speed}
    elif topic == "/verdict":
        sign = {"extend": 1.0, "retract": -1.0}.get(msg.get("stroke"))
        if sign is not None:
            values = msg.get("values")
            if isinstance(values, dict) and isinstance(values.get("plateau_speed_rpm"),
                                                       int | float):
                msg["values"] = {**values, "plateau_speed_rpm":
                                 sign * abs(values["plateau_speed_rpm"])}
            meas = msg.get("measurements")
            m = meas.get("plateau_speed_rpm") if isinstance(meas, dict) else None
            if isinstance(m, dict) and isinstance(m.get("value"), int | float):
                m = dict(m, value=sign * abs(m["value"]))
                if sign < 0:  # a limit on the magnitude becomes one on the signed value
                    m["low"], m["high"] = _negated(m.get("high")), _negated(m.get("low"))
                msg["measurements"] = {**meas, "plateau_speed_rpm": m}
    return msg


def _checked_version(path, metadata: dict[str, dict[str, str]]) -> str | None:
    """The file's format_version, if this software reads it (None: not a RunLog file)."""
    version = metadata.get("run", {}).get("format_version")
    if version is not None and version != FORMAT_VERSION and version not in CHANGES:
        raise LogFormatError(f"{path}: run-log format_version {version!r} is not one this "
                             f"ema-hil reads (it writes {FORMAT_VERSION} and converts "
                             f"{', '.join(sorted(CHANGES))}); use a newer ema-hil")
    return version


def format_version_of(path: str | os.PathLike[str]) -> str | None:
    """The ``run`` metadata's format_version of a log (checked: a newer one raises
    :class:`LogFormatError`), through an intact summary or a walk of the file."""
    path = Path(path)
    with open(path, "rb") as f, mapped(f, path) as mm:
        if footer(mm) is not None and summary_damage(mm) is None:
            f.seek(0)
            try:
                for m in make_reader(f).iter_metadata():
                    if m.name == "run":
                        return _checked_version(path, {"run": dict(m.metadata)})
                return None
            except PARSE_ERRORS:
                pass  # no usable summary: walk the file instead
        w = walk(mm, finished=footer(mm) is not None)
    return _checked_version(path, {m.name: dict(m.metadata) for m in w.metadata})


@dataclass(frozen=True)
class ChannelInfo:
    topic: str
    schema_name: str
    message_count: int


@dataclass
class LogInfo:
    """What ``hil log info`` shows. Times are log times [ns since the Unix epoch]."""

    path: Path
    # True: the run finished its log (summary and footer there, their CRC holds) and
    # nothing is damaged. False: a crashed run (read by scanning) or a damaged file.
    complete: bool
    profile: str
    library: str
    channels: list[ChannelInfo]  # message counts: the intact messages
    start_ns: int | None  # first message's log time (None: no message)
    end_ns: int | None  # last message's log time
    metadata: dict[str, dict[str, str]]
    attachments: list[str]
    cases: list[dict[str, Any]] = field(default_factory=list)  # /case, in log-time order
    verdicts: list[dict[str, Any]] = field(default_factory=list)  # /verdict, likewise
    damage: list[Damage] = field(default_factory=list)  # what failed its check
    converted_from: str | None = None  # the file's older format_version, if converted
    warnings: list[str] = field(default_factory=list)  # e.g. what a conversion changed

    @property
    def duration_s(self) -> float:
        """First to last message [s] (0 without messages)."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def message_count(self) -> int:
        return sum(c.message_count for c in self.channels)

    @property
    def format_version(self) -> str | None:
        """The format_version the file was written in (see ``converted_from``)."""
        return self.metadata.get("run", {}).get("format_version")

    @property
    def run_start_ns(self) -> int | None:
        """Run time 0 [ns since the Unix epoch] (metadata run/start_epoch_ns), if known."""
        return run_start(self.metadata.get("run", {}))

    def require_intact(self) -> None:
        """Raise :class:`LogDamaged` if any message, metadata or attachment may be lost
        or wrong (damage to the index alone is not: everything is read by scanning)."""
        lost = [d for d in self.damage if d.loses_data]
        if lost:
            raise LogDamaged(self.path, lost, self.run_start_ns)

    def damage_text(self) -> list[str]:
        """Each damaged stretch in one sentence (run times where the run start is known)."""
        return [d.describe(self.run_start_ns) for d in self.damage]


def run_start(run: dict[str, str]) -> int | None:
    """``start_epoch_ns`` of a "run" metadata record [ns], None if absent or not a
    plausible time (metadata has no CRC: a damaged value must not pass for one)."""
    text = run.get("start_epoch_ns", "")
    return int(text) if text.isascii() and text.isdigit() and len(text) <= 20 else None


def read_log(path: str | os.PathLike[str]) -> LogInfo:
    """Channels, counts, time span, metadata, attachment names, the /case and /verdict
    messages and the damage of a run log, from a walk of the whole file that checks every
    CRC (a finished, intact file gives ``complete=True``). A file that is not MCAP, or
    holds no intact message, raises :class:`LogError` (:class:`LogDamaged` when damage
    took its messages)."""
    path = Path(path)
    counts: dict[int, int] = {}
    marked: list[tuple[int, int, int, int, bytes]] = []  # /case, /verdict messages
    channels: dict[int, Channel] = {}
    times: list[int] = []

    def visit(w: Walk, ref: ChunkRef, raw: bytes) -> None:
        if not channels:  # no summary: the "run" metadata record's table, until replaced
            channels.update(declared_channels(w.metadata))
        channels.update(w.channels)
        times.extend((ref.start_ns, ref.end_ns))
        for cid, n in ref.counts:
            counts[cid] = counts.get(cid, 0) + n
        ids = {i for i in ref.channels if i in channels
               and channels[i].topic in ("/case", "/verdict")}
        if ids:
            marked.extend((t, ref.offset, len(marked), cid, data)
                          for cid, t, data in chunk_messages(raw) if cid in ids)

    with open(path, "rb") as f, mapped(f, path) as mm:
        damage: list[Damage] = []
        summary = None
        if footer(mm) is not None:
            found = summary_damage(mm)
            if found is None:
                summary = _summary(f)
                if summary is None:
                    found = Damage("summary", 0, 0, "it does not parse", loses_data=False)
            if found is not None:
                damage.append(found)
        if summary is not None:
            channels.update(summary.channels)
        w = walk(mm, finished=footer(mm) is not None, on_chunk=visit)
        damage += w.damage
        found = end_damage(mm, w)
        if found is not None:
            damage.append(found)
        size = len(mm)
    if summary is not None and summary.statistics is not None and not damage:
        held = sum(counts.values())
        if summary.statistics.message_count != held:
            damage.append(Damage("data section", 0, 0, f"the summary counts "
                                 f"{summary.statistics.message_count} messages but the "
                                 f"data section holds {held}"))
    schemas = {**(summary.schemas if summary is not None else {}), **w.schemas}
    header = w.header
    info = LogInfo(
        path=path, complete=summary is not None and w.finished and not damage,
        profile=header.profile if header else "", library=header.library if header else "",
        channels=[ChannelInfo(c.topic, schemas[c.schema_id].name
                              if c.schema_id in schemas else "", counts.get(c.id, 0))
                  for c in sorted(channels.values(), key=lambda c: c.id)],
        start_ns=min(times) if times else None, end_ns=max(times) if times else None,
        metadata={m.name: dict(m.metadata) for m in w.metadata},
        attachments=[a.name for a in w.attachments], damage=damage)
    unknown = sum(n for i, n in counts.items() if i not in channels)
    if unknown:
        info.damage.append(Damage("channels", 0, 0, f"{unknown} intact message(s) are on "
                                  "channels no intact record declares"))
    if not times:
        if any(d.loses_data for d in damage):
            raise LogDamaged(path, [d for d in damage if d.loses_data], info.run_start_ns)
        raise LogError(f"{path}: holds no message ({_contents(w, size)}); a run log has "
                       "at least its first tick")
    marked.sort(key=lambda m: m[:3])
    version = _checked_version(path, info.metadata)
    for t, _, _, cid, data in marked:
        topic = channels[cid].topic
        (info.cases if topic == "/case" else info.verdicts).append(
            upgrade_message(version, topic, _decode(path, topic, t, data)))
    if version is not None and version != FORMAT_VERSION:
        info.converted_from = version
        info.warnings.append(conversion_warning(path, version))
    return info


def _contents(w: Walk, size: int) -> str:
    """What a file of ``size`` bytes without messages has, in words (``w``: its walk)."""
    parts = [f"{size} bytes"]
    if w.header is None:
        parts.append("not even a whole header after the MCAP magic")
    else:
        parts.append(f"a header, {len(w.metadata)} metadata and {len(w.attachments)} "
                     "attachment record(s)")
    if w.torn_at is not None:
        parts.append(f"cut short at byte {w.torn_at}")
    return ", ".join(parts)


def _summary(f: IO[bytes]):
    """The summary section (its CRC already checked), or None if it does not parse."""
    f.seek(0)
    try:
        return make_reader(f).get_summary()
    except PARSE_ERRORS:
        return None
    finally:
        f.seek(0)


def _start_ns(f: IO[bytes]) -> int | None:
    """Run time 0 [ns] from the "run" metadata record, through the summary's index."""
    f.seek(0)
    try:
        reader = make_reader(f)
        return run_start(next((m.metadata for m in reader.iter_metadata()
                               if m.name == "run"), {}))
    except PARSE_ERRORS:
        return None


def _decode(path: Path, topic: str, t_ns: int, data: bytes) -> dict[str, Any]:
    """A message's JSON object; anything else is a LogError naming it."""
    try:
        # orjson: ~3x the standard library's speed on a run log's ~230,000 messages. What
        # it refuses (a NaN literal, an integer beyond 64 bits) goes to the standard
        # library, so the values read are json.loads's on every input.
        out = orjson.loads(data)
    except orjson.JSONDecodeError:
        out = None
    try:
        out = json.loads(data) if out is None else out
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LogError(f"{path}: the message on {topic} at log time {t_ns} ns is not "
                       f"JSON ({exc}), though its chunk passed its CRC check: the file was "
                       "written that way") from None
    if not isinstance(out, dict):
        raise LogError(f"{path}: the message on {topic} at log time {t_ns} ns is "
                       f"a JSON {type(out).__name__}, not an object")
    return out


def iter_messages(path: str | os.PathLike[str], topics: Iterable[str] | None = None,
                  *, ordered: bool = True, since_ns: int | None = None
                  ) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, log_time [ns], decoded message) of every message, in log-time order (ties
    in file order), optionally only on ``topics``. Works on crashed runs as well; damage
    raises :class:`LogDamaged` (a message that is not a JSON object, :class:`LogError`).
    ``ordered=False`` gives file order instead, which a RunLog writes in log-time order
    per tick anyway, and skips the ordering heap. Messages of an older format come
    converted (:data:`CHANGES`). ``since_ns``: chunks that end before this log time are
    not read (the messages of the chunks that are read all come, earlier ones too)."""
    p = Path(path)
    version = format_version_of(p)
    for topic, t, data in _iter(p, topics, ordered, since_ns):
        yield topic, t, upgrade_message(version, topic, _decode(p, topic, t, data))


def iter_raw(path: str | os.PathLike[str], topics: Iterable[str] | None = None,
             *, ordered: bool = True) -> Iterator[tuple[str, int, bytes]]:
    """Like :func:`iter_messages`, without decoding: the stored JSON bytes (re-encoded
    where an older format's conversion changes a message)."""
    p = Path(path)
    version = format_version_of(p)
    convert = version not in (None, FORMAT_VERSION)
    for topic, t, data in _iter(p, topics, ordered):
        if convert and topic in CONVERTED_TOPICS:
            # The writer's own encoding (orjson), as if the run had written this format.
            data = encode_message(upgrade_message(version, topic, _decode(p, topic, t, data)))
        yield topic, t, data


def _iter(path: Path, topics: Iterable[str] | None, ordered: bool,
          since_ns: int | None = None) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log time [ns], data) of the messages of ``path``, each chunk's CRC checked
    as it is read. An intact summary gives the chunks; without one the file is walked
    first, and damage found there is raised before the first message."""
    wanted = None if topics is None else set(topics)
    with open(path, "rb") as f, mapped(f, path) as mm:
        summary = _summary(f) if footer(mm) is not None and summary_damage(mm) is None \
            else None
        start_ns = None
        if summary is not None and summary.chunk_indexes:
            refs = [ChunkRef(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length,
                             c.message_start_time, c.message_end_time,
                             frozenset(c.message_index_offsets)) for c in summary.chunk_indexes]
            channels = dict(summary.channels)
        else:
            w = walk(mm, finished=footer(mm) is not None)
            start_ns = run_start(next((m.metadata for m in w.metadata if m.name == "run"),
                                      {}))
            lost = [d for d in w.damage if d.loses_data]
            if lost:
                raise LogDamaged(path, lost, start_ns)
            refs, channels = w.chunks, {**declared_channels(w.metadata), **w.channels}
        topic = {i: c.topic for i, c in channels.items()
                 if wanted is None or c.topic in wanted}
        refs = sorted(refs, key=(lambda r: (r.start_ns, r.offset)) if ordered
                      else (lambda r: r.offset))
        heap: list[tuple[int, int, int, str, bytes]] = []
        seq = 0
        for ref in refs:
            if not ref.channels & (topic.keys() | (ref.channels - channels.keys())):
                continue  # none of the wanted channels in it
            if since_ns is not None and ref.end_ns < since_ns:
                continue  # over before the time asked for
            # Nothing still to come starts before ref.start_ns: release what is older.
            while heap and heap[0][0] < ref.start_ns:
                t, _, _, name, data = heapq.heappop(heap)
                yield name, t, data
            if not 0 <= ref.offset < ref.end <= len(mm):
                raise LogDamaged(path, [Damage("summary", ref.offset, 0, "a chunk index "
                                               "points outside the file")], start_ns)
            raw, reason, _ = chunk_data(mm, ref.offset, ref.end)
            if raw is None:
                raise LogDamaged(path, [Damage("chunk", ref.offset, ref.end - ref.offset,
                                               reason, True, ref.start_ns, ref.end_ns)],
                                 start_ns if start_ns is not None else _start_ns(f))
            for cid, t, data in chunk_messages(raw):
                name = topic.get(cid)
                if name is None:
                    if cid in channels:
                        continue  # a channel not asked for
                    raise LogError(f"{path}: a message on channel {cid}, which no intact "
                                   "record declares")
                if ordered:
                    heapq.heappush(heap, (t, ref.offset, seq, name, data))
                    seq += 1
                else:
                    yield name, t, data
        while heap:
            t, _, _, name, data = heapq.heappop(heap)
            yield name, t, data


def read_attachments(path: str | os.PathLike[str]) -> dict[str, bytes]:
    """Attachment name -> data (e.g. the plan and parameter files of the run), each
    checked against its CRC; damage that may have hit one raises :class:`LogDamaged`."""
    path = Path(path)
    with open(path, "rb") as f, mapped(f, path) as mm:
        w = walk(mm, finished=footer(mm) is not None)
    lost = [d for d in w.damage if d.loses_data]
    if lost:
        raise LogDamaged(path, lost)
    return {a.name: a.data for a in w.attachments}


@dataclass(frozen=True)
class StrokeWindow:
    """A stroke as the log delimits it: from its ``/case`` "moving" message to the next
    ``/case`` message (normally "judged"; "ended" in an imported log, whose strokes are
    never judged; none if the log ends inside the stroke)."""

    case: str
    stroke: str  # extend / retract
    nz: float
    vdc_v: float
    t_move_s: float  # run time of the move command [s]
    t_end_s: float | None  # run time of the next /case message [s]; None: the log ends
    judged: bool  # that next message is the stroke's "judged"
    end_phase: str | None = None  # the phase of that next message (None: the log ends)
    ambient_c: float = 20.0  # the case's declared ambient [degC] (20: none declared)

    @property
    def closed(self) -> bool:
        """The stroke ran to its end in the log: judged, or an imported stroke "ended"."""
        return self.end_phase in ("judged", "ended")


def stroke_windows(cases: list[dict[str, Any]]) -> list[StrokeWindow]:
    """The strokes of a run from its ``/case`` messages (``LogInfo.cases``)."""
    out = []
    for k, c in enumerate(cases):
        if c.get("phase") != "moving":
            continue
        nxt = cases[k + 1] if k + 1 < len(cases) else None
        nz, vdc = c.get("nz"), c.get("vdc_v")
        out.append(StrokeWindow(str(c.get("case", "")), str(c.get("stroke", "")),
                                float("nan") if nz is None else float(nz),
                                float("nan") if vdc is None else float(vdc), float(c["t_s"]),
                                None if nxt is None else float(nxt["t_s"]),
                                nxt is not None and nxt.get("phase") == "judged",
                                None if nxt is None else str(nxt.get("phase")),
                                float(c.get("ambient_c", 20.0))))
    return out
