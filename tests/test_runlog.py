"""The run log (hil/logs/) against the MCAP readers that will read it: mcap's own
Python readers (indexed and streaming), the schemas it declares, a crash at any byte,
and a second implementation (@mcap/core in Node, what Foxglove is built on)."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from collections import Counter
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from log_checks import (
    foxglove_rejects,
    node_counts,
    validate,
)
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from hil.logs import writer as writer_module
from hil.logs.integrity import LogError
from hil.logs.reader import iter_messages, read_attachments, read_log
from hil.logs.schemas import FORMAT_VERSION, TOPICS
from hil.logs.writer import RunLog, encode_message

ROOT = Path(__file__).resolve().parents[1]
EPOCH_NS = 1_765_620_000 * 10**9  # 2025-12-13T10:00:00Z
FLUSH_S = 0.5
RUN_S = 3.0
METADATA = {
    "plan": {"name": "smoke", "file": "plans/smoke.toml", "sha256": "0" * 64},
    "bench": {"name": "sim", "supply": "simulated HP 6032A"},
    "parameters": {"source": "sim_targets/ema/params.toml"},
    "software": {"ema_hil": "0.1.0", "git": "abc1234"},
    "run": {"operator": "test", "pacing": "virtual"},
}
PLAN_TOML = b'[plan]\nname = "smoke"\n'


# --- a synthetic run ----------------------------------------------------------------------

def _ema_state(t: float, k: int, moving: bool, extending: bool) -> dict:
    w = 2 * math.pi * 40.0 * t
    i = [10.0 * math.sin(w), 10.0 * math.sin(w - 2.0944), 10.0 * math.sin(w + 2.0944)]
    return {"t_s": t, "position_mm": 35.0 * (t % 1.5), "speed_rpm":
            (5000.0 if extending else -5000.0) * moving + 0.5 * math.sin(k),
            # every 7th tick as numpy values, as a loop working on arrays would pass them
            "phase_current_a": np.array(i) if k % 7 == 0 else i,
            "phase_current_arms": np.float32(7.0) if k % 7 == 0 else 7.07 * moving,
            "drive_mode": "CDM" if moving else "OFF",
            "acu_mode": ("MOVE_DOWN" if extending else "MOVE_UP") if moving else "HALTED",
            "v_dem_v": 20.0 * moving, "speed_demand_rpm": -5000.0 * moving,
            "vdc_v": 28.0 - 0.3 * math.sin(w), "idc_a": 9.0 * moving + 0.1 * math.cos(w)}


def _load_force(t: float, k: int) -> dict:
    return {"t_s": t, "demand_n": 1000.0 + t, "actual_n": 990.0 + t, "error_n": 10.0,
            "valve_cmd": 0.1 * math.sin(k), "valve_ff": 0.05, "bypass_open": t > 2.9,
            "rod_position_mm": 35.0 * (t % 1.5) + 0.01}


CASE_PHASES = {  # tick -> (stroke, phase)
    0: ("extend", "setup"), 200: ("extend", "moving"), 1400: ("extend", "judged"),
    1500: ("extend", "unloaded"), 1501: ("retract", "setup"), 1600: ("retract", "moving"),
    2800: ("retract", "judged"), 2900: ("retract", "unloaded")}


def _verdict(t: float, stroke: str) -> dict:
    return {"t_s": t, "case": "C1", "stroke": stroke, "passed": stroke == "extend",
            "measurements": {
                "stroke_time_s": {"value": 1.2, "unit": "s", "low": None, "high": 8.0,
                                  "passed": True},
                "peak_phase_current_arms": {"value": 31.5, "unit": "A", "low": 0.0,
                                            "high": 30.0 if stroke == "retract" else 40.0,
                                            "passed": stroke == "extend"}}}


def _write_run(path: Path, params_file: Path, *, ticks: int = int(RUN_S * 1000)):
    """Write the synthetic run; returns what was written: [(topic, log_time, message as
    JSON gives it back, run time it was written at)] and [(bytes on disk after the
    write, run time)] per write."""
    written, on_disk = [], []
    log = RunLog(path, start_epoch_ns=EPOCH_NS, metadata=METADATA, flush_period_s=FLUSH_S,
                 attachments=[("plan.toml", PLAN_TOML, "application/toml"),
                              ("", str(params_file), "application/toml")])
    now = 0.0

    def put(topic: str, t: float, msg: dict | None = None, *, level=None, text=""):
        nonlocal now
        now = max(now, t)
        if msg is None:
            log.event(t, level, text)
        else:
            log.write(topic, t, msg)
        log_time = EPOCH_NS + round(t * 1e9)
        if msg is None:
            sec, nsec = divmod(log_time, 10**9)
            msg = {"timestamp": {"sec": sec, "nsec": nsec},
                   "level": level if isinstance(level, int) else
                   {"INFO": 2, "WARNING": 3, "ERROR": 4}[level],
                   "message": text, "name": "hil", "file": "", "line": 0}
        written.append((topic, log_time, json.loads(encode_message(msg)), now))
        on_disk.append((path.stat().st_size, now))

    with log:
        for k in range(ticks):
            t = k / 1000
            stroke, phase = CASE_PHASES.get(k, (None, None))
            if phase is not None:
                put("/case", t, {"t_s": t, "case": "C1", "stroke": stroke, "phase": phase,
                                 "nz": 1.0, "vdc_v": 28.0})
                put("/events", t, level="INFO", text=f"C1 {stroke}: {phase}")
                if phase == "judged":
                    put("/verdict", t, _verdict(t, stroke))
            if k in (0, ticks - 1):  # programmed at the start, off at the end
                put("/supply/program", t, {"t_s": t, "output": k == 0,
                                           **({"vset_v": 28.0, "iset_a": 40.0} if k == 0
                                              else {})})
            moving = 200 <= k < 1400 or 1600 <= k < 2800
            put("/ema/state", t, _ema_state(t, k, moving, k < 1500))
            put("/load/force", t, _load_force(t, k))
            if k % 10 == 0:  # the supply is polled at 100 Hz
                put("/supply", t, {"t_s": t, "voltage_v": 27.9, "current_a": 9.0 * moving,
                                   "status": 1 if k % 20 else 3,
                                   "flags": ["CV"] if k % 20 else ["CV", "CC"],
                                   "vset_v": 28.0, "iset_a": 40.0})
            put("/loop/timing", t, {"t_s": t, "compute_us": 150.0 + k % 40,
                                    "lateness_us": 2.0, "overruns": k // 1000, "tick": k})
            if k == ticks - 1:  # the run's end: the safe state, after an interlock warning
                put("/interlock", t, {"t_s": t, "interlock": "motor-speed", "action": "warn",
                                      "priority": 3, "message": "motor speed 6600 rpm"})
                put("/safe_state", t, {"t_s": t, "step": 1, "name": "load to zero",
                                       "ok": True, "detail": "valve 0, bypass open",
                                       "trip_t_s": t, "host_s": 0.0, "reason": "end of run"})
            if k == 2000:  # a message logged late (its time is before the last one's)
                put("/events", t - 0.0005, level=3, text="late note")
    return written, on_disk


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("runlog")
    params = d / "params.toml"
    params.write_bytes(b"[motor]\nke = 0.0123\n")
    path = d / "logs" / "20251213-100000_smoke.mcap"
    written, on_disk = _write_run(path, params)
    return {"path": path, "written": written, "on_disk": on_disk,
            "params": params.read_bytes()}


def _key(topic: str, log_time: int, msg: dict) -> tuple:
    """Sorts messages by (log time, topic), which names one message in the synthetic run,
    and keeps the message to compare."""
    return (log_time, topic, msg)


def _sorted(messages) -> list[tuple]:
    return sorted(messages, key=lambda k: k[:2])


def test_the_fast_message_path_writes_mcaps_own_bytes(run, tmp_path, monkeypatch):
    """RunLog's add_message fast path (hil.logs.writer._ChunkWriter) against mcap's own
    Writer.add_message: the same synthetic run (chunks closed by size and by run time, a
    message logged late) gives the same file byte for byte."""
    params = tmp_path / "params.toml"
    params.write_bytes(b"[motor]\nke = 0.0123\n")
    os.utime(params, ns=(EPOCH_NS, EPOCH_NS))  # the attachment's create time is its mtime
    fast, stock = tmp_path / "fast.mcap", tmp_path / "stock.mcap"
    _write_run(fast, params)
    with RunLog(tmp_path / "probe.mcap", start_epoch_ns=EPOCH_NS, metadata=METADATA) as log:
        assert log._writer.fast, "the fast path is off: mcap's private writer state moved"
    monkeypatch.setattr(writer_module._ChunkWriter, "add_message", Writer.add_message)
    _write_run(stock, params)
    assert fast.read_bytes() == stock.read_bytes()


def test_idle_closes_a_half_full_chunk_and_a_flush_about_to_fall_due(tmp_path):
    """RunLog.idle (the real-time loop's housekeeping between ticks) closes the open chunk
    once it holds half of CHUNK_SIZE_BYTES, not before, and does the run-time flush that
    falls due within its horizon; both only ever move work out of the next tick."""
    log = RunLog(tmp_path / "idle.mcap", start_epoch_ns=EPOCH_NS, metadata=METADATA,
                 flush_period_s=FLUSH_S)
    stats = log._writer._stats
    msg = _load_force(0.0, 0)
    k = 0
    while log._writer.chunk_bytes() < writer_module.CHUNK_SIZE_BYTES // 3:
        log.write("/load/force", k * 1e-3, msg)
        k += 1
    chunks = stats.chunk_count
    log.idle(1e-3)
    assert stats.chunk_count == chunks and log._writer.chunk_bytes() > 0  # a third: kept
    while log._writer.chunk_bytes() < writer_module.CHUNK_SIZE_BYTES // 2:
        log.write("/load/force", k * 1e-3, msg)
        k += 1
    log.idle(1e-3)
    assert stats.chunk_count == chunks + 1 and log._writer.chunk_bytes() == 0
    before = log.next_flush_t_s
    t_last = before - 0.5e-3  # the next tick would flush
    log.write("/load/force", t_last, msg)
    log.idle(1e-3)
    assert log.next_flush_t_s == pytest.approx(t_last + FLUSH_S, abs=1e-8)
    assert log.next_flush_t_s > before
    log.close()
    log.idle(1e-3)  # closed: nothing happens
    got = list(iter_messages(tmp_path / "idle.mcap", topics=("/load/force",)))
    assert len(got) == k + 1 and read_log(tmp_path / "idle.mcap").complete


# --- the mcap Python readers --------------------------------------------------------------

def test_indexed_and_stream_readers_read_every_message_and_agree(run):
    expected = _sorted(_key(t, lt, m) for t, lt, m, _ in run["written"])
    with open(run["path"], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        indexed = [_key(c.topic, m.log_time, json.loads(m.data))
                   for _, c, m in reader.iter_messages()]
    assert [k[0] for k in indexed] == sorted(k[0] for k in indexed)  # log-time order
    channels, streamed = {}, []
    with open(run["path"], "rb") as f:
        for r in StreamReader(f).records:
            if isinstance(r, Message):
                streamed.append(_key(channels[r.channel_id], r.log_time, json.loads(r.data)))
            elif isinstance(r, Channel):
                channels[r.id] = r.topic
    assert _sorted(indexed) == expected
    assert _sorted(streamed) == expected

    counts = Counter(t for t, *_ in run["written"])
    stats = summary.statistics
    assert stats.message_count == len(run["written"])
    assert stats.schema_count == stats.channel_count == len(TOPICS) == 10
    by_topic = {c.topic: c for c in summary.channels.values()}
    assert set(by_topic) == set(TOPICS) == set(counts)
    for topic, channel in by_topic.items():
        assert stats.channel_message_counts[channel.id] == counts[topic]
        schema = summary.schemas[channel.schema_id]
        assert (channel.message_encoding, schema.encoding) == ("json", "jsonschema")
        assert schema.name == TOPICS[topic].schema_name
        assert json.loads(schema.data) == TOPICS[topic].schema
    assert summary.schemas[by_topic["/events"].schema_id].name == "foxglove.Log"
    assert stats.chunk_count > RUN_S / FLUSH_S
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}


def test_read_log_and_iter_messages_on_a_finished_file(run):
    info = read_log(run["path"])
    assert info.complete and info.format_version == FORMAT_VERSION
    counts = Counter(t for t, *_ in run["written"])
    assert {c.topic: c.message_count for c in info.channels} == counts
    assert {c.topic: c.schema_name for c in info.channels} == {
        t.name: t.schema_name for t in TOPICS.values()}
    assert info.start_ns == EPOCH_NS
    assert info.end_ns == EPOCH_NS + round((RUN_S - 0.001) * 1e9)
    assert info.duration_s == pytest.approx(RUN_S - 0.001)
    assert [c["phase"] for c in info.cases] == [p for _, p in CASE_PHASES.values()]
    assert [(v["stroke"], v["passed"]) for v in info.verdicts] == [
        ("extend", True), ("retract", False)]
    assert info.verdicts[0]["measurements"]["stroke_time_s"]["low"] is None

    got = list(iter_messages(run["path"]))
    assert [lt for _, lt, _ in got] == sorted(lt for _, lt, _ in got)
    assert _sorted(_key(*g) for g in got) == _sorted(_key(t, lt, m)
                                                     for t, lt, m, _ in run["written"])
    only = list(iter_messages(run["path"], topics=["/case", "/events"]))
    assert Counter(t for t, *_ in only) == {"/case": 8, "/events": 9}


def test_metadata_and_attachments_round_trip(run):
    info = read_log(run["path"])
    run_record = info.metadata.pop("run")
    assert info.metadata == {k: v for k, v in METADATA.items() if k != "run"}
    assert run_record.items() >= METADATA["run"].items()
    assert run_record["format_version"] == FORMAT_VERSION == "2"
    assert int(run_record["start_epoch_ns"]) == EPOCH_NS
    assert run_record["start_utc"] == "2025-12-13T10:00:00.000000000Z"
    assert float(run_record["flush_period_s"]) == FLUSH_S
    assert info.attachments == ["plan.toml", "params.toml"]  # a path's file name
    assert read_attachments(run["path"]) == {"plan.toml": PLAN_TOML,
                                             "params.toml": run["params"]}
    with open(run["path"], "rb") as f:
        media = {a.name: (a.media_type, a.log_time) for a in make_reader(f).iter_attachments()}
    assert media == {"plan.toml": ("application/toml", EPOCH_NS),
                     "params.toml": ("application/toml", EPOCH_NS)}


# --- the schemas --------------------------------------------------------------------------

def test_every_schema_is_valid_json_schema_with_described_fields():
    for topic in TOPICS.values():
        jsonschema.Draft202012Validator.check_schema(topic.schema)
        assert all("description" in p for p in topic.schema["properties"].values()), topic.name


def test_foxglove_can_read_every_schema():
    for topic in TOPICS.values():
        assert not foxglove_rejects(topic.schema), topic.name
    # the port rejects what Foxglove rejects (so the check above can fail)
    assert foxglove_rejects({"type": "object", "properties": {
        "x": {"type": ["number", "null"]}, "y": {"type": "null"}, "z": {"type": "object"},
        "w": {"type": "array", "items": {}}}}) and len(foxglove_rejects({
            "type": "object", "properties": {"x": {"type": ["number", "null"]},
                                             "z": {"type": "object"}}})) == 2


def test_every_message_validates_against_its_channel_schema(run):
    with open(run["path"], "rb") as f:
        n = 0
        for schema, channel, msg in make_reader(f).iter_messages():
            errors = validate(json.loads(msg.data), json.loads(schema.data))
            assert not errors, (channel.topic, errors)
            n += 1
    assert n == len(run["written"])


@pytest.mark.parametrize("topic, change", [
    ("/ema/state", {"drive_mode": "ON"}),
    ("/ema/state", {"phase_current_a": [1.0, 2.0]}),
    ("/ema/state", {"position_mm": "12"}),
    ("/load/force", {"bypass_open": 0}),
    ("/supply", {"flags": ["CV", "XX"]}),
    ("/supply", {"status": 1.5}),
    ("/case", {"phase": "running"}),
    ("/verdict", {"measurements": {"m": {"value": 1.0, "unit": "s"}}}),
    ("/events", {"level": 7}),
    ("/events", {"timestamp": {"sec": 1, "nsec": 10**9}}),
])
def test_the_schemas_reject_what_they_must(run, topic, change):
    good = next(m for t, _, m, _ in run["written"] if t == topic)
    assert not validate(good, TOPICS[topic].schema)
    assert validate({**good, **change}, TOPICS[topic].schema)
    required = TOPICS[topic].schema.get("required") or ["timestamp"]
    missing = {k: v for k, v in good.items() if k != required[-1]}
    if topic != "/events":  # foxglove.Log requires nothing
        assert validate(missing, TOPICS[topic].schema)


# --- crashes ------------------------------------------------------------------------------

def _required_at_cut(run, cut: int) -> tuple[float, set]:
    """What a process killed while the file was ``cut`` bytes long must have left: the
    run time of the write in progress then, and (topic, log time) of every message
    written at least flush_period_s of run time before it."""
    t_kill = next((t for size, t in run["on_disk"] if size > cut), run["on_disk"][-1][1])
    required = {(tp, lt) for tp, lt, _, at in run["written"] if at <= t_kill - FLUSH_S}
    return t_kill, required


def test_a_log_cut_anywhere_keeps_everything_older_than_the_flush_period(run, tmp_path):
    data = run["path"].read_bytes()
    with open(run["path"], "rb") as f:
        summary_start = make_reader(f).get_summary().chunk_indexes[-1].chunk_start_offset
    first_write = run["on_disk"][0][0]
    cuts = sorted({9, 40, first_write // 2, first_write + 5, *range(
        first_write, summary_start, (summary_start - first_write) // 4)[1:],
        summary_start + 3, len(data) - 1})
    written = {(t, lt): m for t, lt, m, _ in run["written"]}
    assert len(written) == len(run["written"])  # (topic, log time) names a message here
    previous: set = set()
    for cut in cuts:
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        t_kill, required = _required_at_cut(run, cut)
        got = list(iter_messages(p))
        if not got:  # cut before the first message reached the disk: an error, not a log
            assert not required, cut
            with pytest.raises(LogError, match="holds no message"):
                read_log(p)
            continue
        info = read_log(p)
        keys = [(t, lt) for t, lt, _ in got]
        assert not info.complete, cut
        assert required <= set(keys), (cut, t_kill, len(required - set(keys)))
        assert len(set(keys)) == len(keys), cut
        assert all(written.get((t, lt)) == m for t, lt, m in got), cut
        assert previous <= set(keys), cut  # a longer file never holds less
        assert [lt for _, lt, _ in got] == sorted(lt for _, lt, _ in got), cut
        assert info.message_count == len(got), cut
        if cut >= first_write:  # header, metadata and attachments were flushed first
            assert info.metadata["run"]["format_version"] == FORMAT_VERSION
            assert info.attachments == ["plan.toml", "params.toml"]
            assert read_attachments(p)["plan.toml"] == PLAN_TOML
        previous = set(keys)
    assert previous == set(written)  # cut in the summary: every message is there
    with pytest.raises(LogError, match="not an MCAP run log"):
        p = tmp_path / "tiny.mcap"
        p.write_bytes(data[:5])
        read_log(p)


def test_a_quiet_run_is_on_disk_within_the_flush_period_too(tmp_path):
    """10 messages a second never fill a chunk: only the flush by run time puts them on
    disk. After every write, a copy of the file as the OS has it (what a SIGKILL would
    leave) holds every message at least flush_period_s older than the newest."""
    path, snap = tmp_path / "quiet.mcap", tmp_path / "snap.mcap"
    with RunLog(path, start_epoch_ns=EPOCH_NS, metadata={}, flush_period_s=0.3) as log:
        for k in range(40):  # 10 Hz for 4 s
            t = k / 10
            log.write("/loop/timing", t, {"t_s": t, "compute_us": 1.0, "lateness_us": 0.0,
                                          "overruns": 0})
            shutil.copyfile(path, snap)
            on_disk = [(lt - EPOCH_NS) // 10**8 for _, lt, _ in iter_messages(snap)]
            assert on_disk[: k - 2] == list(range(k - 2)), k  # t <= t_now - 0.3 s
            if on_disk:
                assert not read_log(snap).complete
            else:  # nothing flushed yet: a file without a message is an error
                with pytest.raises(LogError, match="holds no message"):
                    read_log(snap)
    assert [lt for _, lt, _ in iter_messages(path)] == [EPOCH_NS + k * 10**8
                                                         for k in range(40)]
    with open(path, "rb") as f:  # a chunk ends at the first message 0.3 s after the last
        chunks = make_reader(f).get_summary().chunk_indexes
    assert [((c.message_start_time - EPOCH_NS) // 10**8,
             (c.message_end_time - EPOCH_NS) // 10**8) for c in chunks] == (
        [(0, 3)] + [(k, k + 2) for k in range(4, 40, 3)])  # 0-0.3 s, 0.4-0.6 s, ...


CHILD = textwrap.dedent("""
    import sys
    from hil.logs.writer import RunLog
    from hil.perf.log import bench_tick
    log = RunLog(sys.argv[1], start_epoch_ns=10**18, metadata={"plan": {"name": "kill"}},
                 flush_period_s=0.25)
    k = 0
    while True:
        t = k / 1000
        for topic, msg in bench_tick(t, k):
            log.write(topic, t, msg)
        if k % 50 == 0:
            print(t, flush=True)
        k += 1
""")


def test_sigkill_loses_at_most_the_flush_period(tmp_path):
    path = tmp_path / "killed.mcap"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], cwd=ROOT,
                             stdout=subprocess.PIPE, text=True)
    try:
        t_seen = 0.0
        for line in child.stdout:
            t_seen = float(line)
            if t_seen >= 1.5:
                break
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL and t_seen >= 1.5
    info = read_log(path)
    assert not info.complete and info.metadata["plan"] == {"name": "kill"}
    by_topic: dict[str, list[int]] = {}
    for topic, lt, _ in iter_messages(path):
        by_topic.setdefault(topic, []).append(lt)
    # The child was killed at some run time >= t_seen: everything up to t_seen - 0.25 s
    # is there, tick by tick, on all four topics.
    need = round((t_seen - 0.25) * 1000) + 1
    for topic in ("/ema/state", "/load/force", "/supply", "/loop/timing"):
        ticks = [(lt - 10**18) // 10**6 for lt in by_topic[topic]]
        assert ticks[:need] == list(range(need)), topic


# --- misuse and edges ---------------------------------------------------------------------

def test_topics_levels_and_closing(tmp_path):
    path = tmp_path / "a" / "b" / "edge.mcap"
    log = RunLog(path, start_epoch_ns=EPOCH_NS, metadata={})
    with pytest.raises(ValueError, match="unknown run-log topic"):
        log.write("/ema/State", 0.0, {})
    for bad in (0, 6, True, "LOUD"):
        with pytest.raises(ValueError, match="log level"):
            log.event(0.0, bad, "x")
    log.event(0.0, "warning", "lower-case level name")
    log.write("/ema/state", 0.001, {"t_s": 0.001, "phase_current_a": np.array(
        [1.0, math.nan, np.inf]), "speed_rpm": np.float32("nan"), "vdc_v": -math.inf,
        "drive_mode": "NaN mode"})
    log.close()
    log.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        log.write("/ema/state", 0.002, {})
    with pytest.raises(FileExistsError):  # a run log is never overwritten
        RunLog(path, start_epoch_ns=EPOCH_NS, metadata={})
    with pytest.raises(ValueError, match="format_version"):
        RunLog(tmp_path / "v.mcap", start_epoch_ns=EPOCH_NS,
               metadata={"run": {"format_version": "1"}})  # only readers convert old
    with pytest.raises(ValueError, match="str"):
        RunLog(tmp_path / "m.mcap", start_epoch_ns=EPOCH_NS, metadata={"run": {"n": 1}})
    got = list(iter_messages(path))
    assert got[0][2]["level"] == 3
    # Non-finite numbers, which JSON cannot carry, are null; a string is left alone.
    assert got[1][2] == {"t_s": 0.001, "phase_current_a": [1.0, None, None],
                         "speed_rpm": None, "vdc_v": None, "drive_mode": "NaN mode"}
    assert read_log(path).complete


def test_an_exception_still_finishes_the_file_and_says_why(tmp_path):
    path = tmp_path / "boom.mcap"
    with pytest.raises(RuntimeError, match="supply tripped"), \
            RunLog(path, start_epoch_ns=EPOCH_NS, metadata={}) as log:
        log.write("/supply", 1.25, {"t_s": 1.25, "voltage_v": 0.0, "current_a": 0.0,
                                    "status": 64, "flags": ["FOLD"]})
        raise RuntimeError("supply tripped")
    info = read_log(path)
    assert info.complete
    (_, lt, event), = iter_messages(path, topics=["/events"])
    assert lt == EPOCH_NS + 1_250_000_000 and event["level"] == 4
    assert "RuntimeError: supply tripped" in event["message"]


# --- a second implementation: @mcap/core --------------------------------------------------

def test_mcap_core_in_node_reads_what_python_reads(run, tmp_path):
    out = node_counts(run["path"])
    counts = Counter(t for t, *_ in run["written"])
    for how in ("indexed", "stream"):
        seen = out[how]
        assert "error" not in seen or seen["error"] is None, seen
        assert {t: v["count"] for t, v in seen["topics"].items()} == counts, how
        assert all(v["bad_json"] == 0 for v in seen["topics"].values()), how
        assert {t: (v["schema"], v["schema_encoding"], v["message_encoding"])
                for t, v in seen["topics"].items()} == {
            t.name: (t.schema_name, "jsonschema", "json") for t in TOPICS.values()}
        assert seen["metadata"] == ["plan", "bench", "parameters", "software", "run"]
        assert seen["attachments"] == ["plan.toml", "params.toml"]
    assert out["stream"]["done"] is True
    assert out["indexed"]["message_count"] == len(run["written"])
    assert out["indexed"]["topics"]["/ema/state"]["first_log_time"] == str(EPOCH_NS)

    # A crashed run: no index for either, and the linear read agrees with read_log.
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(run["path"].read_bytes()[: run["path"].stat().st_size * 3 // 5])
    out = node_counts(cut)
    assert out["indexed"].get("error")
    assert out["stream"]["done"] is False and out["stream"]["error"] is None
    python = {c.topic: c.message_count for c in read_log(cut).channels if c.message_count}
    assert {t: v["count"] for t, v in out["stream"]["topics"].items()} == python
