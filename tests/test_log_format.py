"""Signs in a bench run's log, and the format_version 1 -> 2 change (issue 10).

Format 2 follows seed 000 eq. 13: the motor speed is positive while extending. A format-1
log (speeds negative while extending) is converted on read, with a warning saying what
changed; the file itself is never rewritten. The format-1 log here is made from the
session's nominal run the way format 1 wrote it: speeds negated, the verdicts' plateau
speed a magnitude, ``run/format_version`` "1".
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from hil.analysis.records import recorded_strokes
from hil.analysis.replay import ReplayError, replay, replay_commanded
from hil.analysis.report import build_report
from hil.logs.reader import (
    LogFormatError,
    format_version_of,
    iter_messages,
    iter_raw,
    read_log,
    stroke_windows,
)
from hil.logs.schemas import FORMAT_VERSION


def _stored(path, topics) -> list[tuple[str, int, bytes]]:
    """The messages' bytes as the file holds them, read by the mcap library directly."""
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data)
                for _, c, m in make_reader(f).iter_messages(topics=topics)]


def _plateau_speeds(path) -> dict[str, float]:
    """Median /ema/state speed on each stroke's plateau (demand at its largest)."""
    info = read_log(path)
    state = [m for _, _, m in iter_messages(path, ["/ema/state"], ordered=False)]
    out = {}
    for w in stroke_windows(info.cases):
        ticks = [m for m in state if w.t_move_s < m["t_s"] <= w.t_end_s]
        dem = np.array([m["speed_demand_rpm"] for m in ticks])
        speed = np.array([m["speed_rpm"] for m in ticks])
        on = np.abs(dem) >= 0.995 * np.abs(dem).max()
        out[w.stroke] = float(np.median(speed[on]))
        assert np.all(np.sign(dem[on]) == np.sign(out[w.stroke]))  # demand signed alike
    return out


def test_bench_run_ema_state_speed_is_positive_extending_negative_retracting(nominal_log):
    assert read_log(nominal_log).format_version == FORMAT_VERSION == "2"
    speeds = _plateau_speeds(nominal_log)
    assert speeds["extend"] == pytest.approx(5000.0, rel=0.05)
    assert speeds["retract"] == pytest.approx(-5000.0, rel=0.05)
    # The verdicts carry the same signed plateau.
    values = {v["stroke"]: v["values"] for v in read_log(nominal_log).verdicts}
    assert values["extend"]["plateau_speed_rpm"] > 4500
    assert values["retract"]["plateau_speed_rpm"] < -4500


def _as_format(src, dst, version: str) -> None:
    """Copy a format-2 log as an older/newer ema-hil would have written it."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile="", library=f"ema-hil/old runlog/{version}")
        sid = {k: w.register_schema(s.name, s.encoding, s.data)
               for k, s in summary.schemas.items()}
        cid = {k: w.register_channel(c.topic, c.message_encoding, sid[c.schema_id])
               for k, c in summary.channels.items()}
        for m in reader.iter_metadata():
            meta = dict(m.metadata)
            if m.name == "run":
                meta["format_version"] = version
            w.add_metadata(m.name, meta)
        for _, channel, msg in reader.iter_messages(log_time_order=False):
            data = json.loads(msg.data)
            if version == "1" and channel.topic == "/ema/state":
                data["speed_rpm"] = -data["speed_rpm"]
                data["speed_demand_rpm"] = -data["speed_demand_rpm"]
            if version == "1" and channel.topic == "/verdict" and "values" in data:
                v = data["values"]
                v["plateau_speed_rpm"] = abs(v["plateau_speed_rpm"])
            w.add_message(cid[channel.id], msg.log_time, json.dumps(data).encode(),
                          msg.publish_time)
        w.finish()


@pytest.fixture(scope="module")
def v1_log(nominal_log, tmp_path_factory):
    path = tmp_path_factory.mktemp("v1") / "format1.mcap"
    _as_format(nominal_log, path, "1")
    return path


def test_format_1_is_converted_on_read_with_a_warning(v1_log, nominal_log):
    info = read_log(v1_log)
    assert info.format_version == "1" and info.converted_from == "1"
    (warning,) = info.warnings
    assert "format_version 1" in warning and "negative while extending" in warning
    assert "positive while extending" in warning
    # Converted, the stored speeds (which were negated) read as the format-2 run's.
    assert _plateau_speeds(v1_log) == pytest.approx(_plateau_speeds(nominal_log))
    new = [m for _, _, m in iter_messages(nominal_log, ["/ema/state"], ordered=False)]
    old = [m for _, _, m in iter_messages(v1_log, ["/ema/state"], ordered=False)]
    assert [m["speed_rpm"] for m in old] == [m["speed_rpm"] for m in new]
    # The verdict's plateau (a magnitude in format 1) gets the stroke's sign back.
    plateau = {v["stroke"]: v["values"]["plateau_speed_rpm"] for v in info.verdicts}
    assert plateau["extend"] > 0 > plateau["retract"]
    # iter_raw re-encodes the topics that changed and leaves the others' bytes alone.
    topics = ["/ema/state", "/load/force"]
    raw = sorted(iter_raw(v1_log, topics), key=lambda m: (m[0], m[1]))
    stored = sorted(_stored(v1_log, topics), key=lambda m: (m[0], m[1]))
    assert [m[:2] for m in raw] == [m[:2] for m in stored]
    force = [(r[2], s[2]) for r, s in zip(raw, stored, strict=True) if r[0] == "/load/force"]
    assert force and all(r == s for r, s in force)
    speeds = [(json.loads(r[2])["speed_rpm"], json.loads(s[2])["speed_rpm"])
              for r, s in zip(raw, stored, strict=True) if r[0] == "/ema/state"]
    assert any(s != 0 for _, s in speeds) and all(r == -s for r, s in speeds)
    assert format_version_of(v1_log) == "1" and format_version_of(nominal_log) == "2"


def test_consumers_of_a_format_1_log_see_format_2_and_say_so(v1_log, nominal_log, tmp_path):
    strokes, _, warnings = recorded_strokes(v1_log)
    assert any("negative while extending" in w for w in warnings)
    ext = next(s for s in strokes if s.direction == "extend")
    assert np.median(ext.rec["speed_rpm"]) > 4000
    # The replay reads the same record as from the format-2 original, so it compares
    # the model with the same numbers.
    originals, _, _ = recorded_strokes(nominal_log)
    for old, new in zip(strokes, originals, strict=True):
        for k in new.rec:
            np.testing.assert_array_equal(old.rec[k], new.rec[k])
    b = replay(v1_log, out_dir=tmp_path / "b")
    assert any("format_version 1" in w for w in b.warnings)
    ret = next(s for s in b.strokes if s.stroke.direction == "retract")
    assert ret.signals["speed_rpm"]["rmse_by_phase"]["plateau"] < 1.0  # model and record agree
    # The comparison log it writes is format 2, with the record converted.
    copied = [m for _, _, m in iter_messages(b.out, ["/ema/state"], ordered=False)]
    assert read_log(b.out).converted_from is None
    assert np.median([m["speed_rpm"] for m in copied[:3000]]) > 0
    rep = build_report(v1_log, tmp_path / "report")
    assert any("format_version 1" in w for w in rep.warnings)
    assert "converted on read" in rep.markdown_path.read_text()
    # A commanded re-run needs the model that made the log: refused, saying why.
    with pytest.raises(ReplayError, match="format_version 1 was simulated by the model "
                                          "before issue 10"):
        replay_commanded(v1_log)


def test_a_newer_format_is_refused_with_what_to_do(nominal_log, tmp_path):
    path = tmp_path / "format3.mcap"
    _as_format(nominal_log, path, "3")
    with pytest.raises(LogFormatError, match="format_version '3' is not one this ema-hil "
                                             "reads.*use a newer ema-hil"):
        read_log(path)
    with pytest.raises(LogFormatError):
        next(iter_messages(path, ["/ema/state"]))


def test_since_ns_skips_the_chunks_before_it_and_keeps_every_message_after(nominal_log):
    full = list(iter_messages(nominal_log, ["/ema/state"]))
    since = full[len(full) // 2][1]
    part = list(iter_messages(nominal_log, ["/ema/state"], since_ns=since))
    after = [x for x in full if x[1] >= since]
    assert [x for x in part if x[1] >= since] == after  # nothing from there on is lost
    assert len(after) <= len(part) < len(full) // 2 + 2000  # the earlier chunks unread
