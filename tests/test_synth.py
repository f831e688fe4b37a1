"""``hil synth`` end to end on the simulated bench: the truth reaches the plant and never
the log (no leak), the same seed gives the same bytes (determinism), and the noise
presets change the data as docs/synth.md says.

The runs are short: 1.5 s at standstill (supply on, bypass open: the segment the noise is
measured on), then the first 1.5 s of an extension (ramp to the 5000 rpm plateau, where
the Hall offset moves the phase currents), averaged plant. Each takes a few seconds.

The host's clocks are injected (:class:`HostClock`: a fixed start time and a stopped
loop clock) rather than masked, so that "byte-identical" is literal; one CLI run on the
real clocks then shows that exactly the fields those clocks feed differ.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from hil.bench.config import load_bench
from hil.bench.execute import HostClock
from hil.bench.synth import PERTURBED, parse_effects, read_truth_model, synthesize, truth_path
from hil.cli import main
from hil.plans.plan_file import load_plan
from sim_targets.ema import load
from sim_targets.ema.effects import ALL
from sim_targets.ema.params import DEFAULT_PATH
from sim_targets.sensors import PRESETS

SHORT_PLAN = """\
[plan]
name = "short"
description = "1.5 s at standstill, then the first 1.5 s of an extension"
settle_s = 1.5

[defaults]
current_limit_a = 30.0
stroke_timeout_s = 1.5
strokes = ["extend"]

[[case]]
name = "nominal"
nz = 1.0
vdc = 28.0
"""
# Unusual values, so that finding one in the log could only be a leak: neither the
# nominal file nor CAN-resolution data holds 613.7, 7.3 or 13.37 in these spellings.
HIDDEN = ("hall_offset=offset_deg=13.37", "lock=unlock_force_n=613.7,travel_mm=7.3")
START_NS = 1_767_225_600_123_456_789  # 2026-01-01, an arbitrary fixed start time
FIXED = HostClock(wall_ns=lambda: START_NS, perf=lambda: 0.0)
STILL_S = 1.2  # the standstill segment analysed: this long before the stroke's setup


@pytest.fixture(scope="session")
def synth(tmp_path_factory):
    """``synth(seed=11, noise="default", effects=HIDDEN)`` -> SynthOutcome, one run per
    set of inputs; every run uses the same plan file (its path is in the log)."""
    root = tmp_path_factory.mktemp("synth")
    plan = root / "short.toml"
    plan.write_text(SHORT_PLAN)
    cfg = load_bench(None)
    cfg = replace(cfg, simulation=replace(cfg.simulation, fidelity="averaged"))
    cache = {}

    def run(name="", seed=11, noise="default", effects=HIDDEN):
        """``name``: a tag for a second run of the same inputs (else they share one)."""
        key = (name, seed, noise, effects)
        if key not in cache:
            stem = f"{name or 'run'}-{seed}-{noise}-{len(effects)}"
            cache[key] = synthesize(load_plan(plan), cfg, log_path=root / f"{stem}.mcap",
                                    effects=parse_effects(effects), noise=noise,
                                    perturb_pct=3.0, seed=seed, host_clock=FIXED)
        return cache[key]
    run.root, run.plan = root, plan
    return run


def records(path: Path):
    """(metadata {name: {k: v}}, attachments [(name, data, log_time, create_time)],
    messages [(topic, log_time, publish_time, data)]) of an MCAP file, raw."""
    with open(path, "rb") as f:
        r = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        att = [(a.name, a.data, a.log_time, a.create_time) for a in r.iter_attachments()]
        msgs = [(c.topic, m.log_time, m.publish_time, m.data)
                for _, c, m in r.iter_messages(log_time_order=True)]
    return meta, att, msgs


def decoded(msgs, topic):
    return [json.loads(d) for t, _, _, d in msgs if t == topic]


# --- no leak ------------------------------------------------------------------------------

def word(name: str) -> re.Pattern:
    """``name`` as a word: 'lock' in 'lock device', not in 'interlock' or 'effect_lock'
    (the section name is searched for on its own)."""
    return re.compile(rb"(?<![A-Za-z0-9_])" + re.escape(name.encode()) + rb"(?![A-Za-z0-9_])")


def spellings(v: float) -> set[str]:
    """How a number may be written: repr, %g, the usual roundings."""
    return {repr(v), f"{v:g}", f"{v:.6g}", f"{v:.5g}", f"{v:.4g}", f"{v:.3f}", f"{v:.2f}",
            f"{v:.1f}", json.dumps(v)}


def test_no_leak_metadata_attachments_and_bytes_hold_no_truth(synth):
    out = synth()
    meta, att, msgs = records(out.run.log_path)
    raw = out.run.log_path.read_bytes()
    truth = out.truth

    # What the log may say: synthetic, the preset, the PCT, the seed.
    assert meta["synth"] == {"synthetic": "True", "noise": "default", "perturb_pct": "3",
                             "seed": "11", "truth": meta["synth"]["truth"]}
    assert "not in this log" in meta["synth"]["truth"]
    # The parameter record and the attached file are the nominal ones, exactly.
    nominal = load()
    assert json.loads(meta["parameters"]["values"]) == {
        f"{s}.{k}": v for (s, k), v in nominal.values.items()}
    assert meta["parameters"]["source"] == str(DEFAULT_PATH)
    files = {name: data for name, data, _, _ in att}
    assert set(files) == {"short.toml", "params.toml"}
    assert files["params.toml"] == DEFAULT_PATH.read_bytes()
    assert json.loads(meta["bench"]["config"])["simulation"]["params"] == ""

    # Effect names and section names: only where the nominal file and record carry the
    # whole (switched-off) library, as in every log. Anywhere else -- other records,
    # the plan, every message, and the file's bytes around them -- none.
    allowed = files["params.toml"] + meta["parameters"]["values"].encode()
    elsewhere_meta = json.dumps({k: v for k, v in meta.items() if k != "parameters"}).encode()
    text_msgs = b"\n".join(d for _, _, _, d in msgs)
    for name in ALL:  # the library and the effect outside it
        for pat in (word(name), word(ALL[name].section)):
            assert not pat.search(elsewhere_meta), name
            assert not pat.search(files["short.toml"]), name
            assert not pat.search(text_msgs), name
            assert len(pat.findall(raw)) == len(pat.findall(allowed)), name

    # Truth values: the hidden effects' values in every usual spelling, the perturbed
    # parameters and the drawn sensor offsets by their full repr.
    effect_values = [p["value"] for e in truth["effects"] for p in e["params"].values()]
    assert sorted(effect_values) == [7.3, 13.37, 613.7]
    short = {s for v in effect_values for s in spellings(v)}
    full = {repr(p["truth"]) for p in truth["perturbation"]["params"].values()}
    full |= {repr(v) for v in truth["noise"]["offsets"].values()}
    assert len(full) == len(PERTURBED) + len(truth["noise"]["offsets"])
    side = out.truth_path.read_text()
    for v in effect_values:  # the grep finds them where they are written: the sidecar
        assert repr(v) in side, v
    for needle in full:
        assert needle in side, needle
    metadata_and_attachments = elsewhere_meta + allowed + files["short.toml"]
    for needle in short | full:
        assert needle.encode() not in metadata_and_attachments, needle
        # Compressed chunks are random-looking bytes: a 3-character needle would turn up
        # by chance (~4 % in 600 kB); 5 characters or more would not (~1e-6).
        if len(needle) >= 5:
            assert needle.encode() not in raw, needle
    for needle in full:  # data may hold 613.7 N by chance; not a 17-digit repr
        assert needle.encode() not in text_msgs, needle


def test_the_truth_is_in_the_plant_not_in_the_metadata(synth):
    with_effects, without = synth(), synth(effects=())
    meta_a, att_a, msgs_a = records(with_effects.run.log_path)
    meta_b, att_b, msgs_b = records(without.run.log_path)
    # Same seed, same noise and parameter errors, same plan: metadata and attachments are
    # the same whatever the truth holds, so they cannot tell it.
    assert meta_a == meta_b
    assert att_a == att_b
    # ... while the data show the Hall offset: other phase currents once the rotor turns.
    moving = [m for m in decoded(msgs_a, "/ema/state") if abs(m["speed_rpm"]) > 2000]
    base = {m["t_s"]: m for m in decoded(msgs_b, "/ema/state")}
    assert len(moving) > 200
    assert np.mean([abs(m["phase_current_arms"] - base[m["t_s"]]["phase_current_arms"])
                    for m in moving]) > 0.1
    assert with_effects.truth_params.effects == ["lock", "hall_offset"]
    assert without.truth_params.effects == []


# --- determinism --------------------------------------------------------------------------

def test_same_seed_same_bytes_other_seed_other_log(synth):
    a, a2, b = synth(), synth("again"), synth(seed=12)
    assert a.run.log_path.read_bytes() == a2.run.log_path.read_bytes()
    assert a.truth["log_sha256"] == a2.truth["log_sha256"]
    assert {k: v for k, v in a.truth.items() if k != "log"} == {
        k: v for k, v in a2.truth.items() if k != "log"}

    assert a.run.log_path.read_bytes() != b.run.log_path.read_bytes()
    meta_a, _, msgs_a = records(a.run.log_path)
    meta_b, _, msgs_b = records(b.run.log_path)
    # The seed is the only input that changed, and it shows where the log says it ...
    differ = {k for k in meta_a if meta_a[k] != meta_b[k]}
    assert differ == {"bench", "seed", "synth"}
    assert meta_b["seed"]["seed"] == "12" and meta_b["synth"]["seed"] == "12"
    # ... and in the data: other noise on the load cell, other parameter errors.
    fa = [m["actual_n"] for m in decoded(msgs_a, "/load/force")]
    fb = [m["actual_n"] for m in decoded(msgs_b, "/load/force")]
    assert len(fa) == len(fb) and fa != fb
    pa, pb = a.truth["perturbation"]["params"], b.truth["perturbation"]["params"]
    assert all(pa[k]["truth"] != pb[k]["truth"] for k in pa)


def test_only_the_host_clock_fields_differ_on_the_real_clocks(synth, capsys):
    """The same synthesis through the command line, on the real clocks: what differs
    from the fixed-clock run is exactly the fields the two host clocks feed."""
    out = synth.root / "cli.mcap"
    code = main(["synth", str(synth.plan), "--effect", HIDDEN[0], "--effect", HIDDEN[1],
                 "--seed", "11", "--perturb", "3", "--noise", "default", "--fidelity",
                 "averaged", "--out", str(out), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["log"] == str(out) and summary["passed"]
    assert Path(summary["truth"]) == truth_path(out) and truth_path(out).is_file()
    assert "hall_offset" not in json.dumps(summary)  # stdout holds no truth either
    assert main(["log", "info", str(out)]) == 0
    assert "SYNTHETIC (hil synth: noise default" in " ".join(capsys.readouterr().out.split())

    meta_f, att_f, msgs_f = records(synth().run.log_path)
    meta_r, att_r, msgs_r = records(out)
    start = int(meta_r["run"]["start_epoch_ns"])
    assert start != START_NS
    # 1. the start time: in the run record, and under every log/publish time (+ t_s)
    wall = {"start_epoch_ns", "start_utc"}
    assert {k: v for k, v in meta_r["run"].items() if k not in wall} == {
        k: v for k, v in meta_f["run"].items() if k not in wall}
    assert [(n, d, c) for n, d, _, c in att_r] == [(n, d, c) for n, d, _, c in att_f]
    assert {lt for _, _, lt, _ in att_r} == {start}
    assert len(msgs_r) == len(msgs_f)
    for (tr, lr, pr, dr), (tf, lf, pf, df) in zip(msgs_r, msgs_f, strict=True):
        assert tr == tf and lr - start == lf - START_NS and pr == lr and pf == lf
        if dr != df:
            mr, mf = json.loads(dr), json.loads(df)
            if tr == "/events":  # 2. the events' timestamps (the start time + t_s)
                assert mr.pop("timestamp") != mf.pop("timestamp")
                # the loop-timing event quotes the compute times (the perf clock)
                compute_us = re.compile(r"compute p50/p99/max [0-9/]+ us")
                if mr["message"].startswith("loop timing"):
                    assert "compute p50/p99/max 0/0/0 us" in mf["message"]
                    mr["message"] = compute_us.sub("", mr["message"])
                    mf["message"] = compute_us.sub("", mf["message"])
            elif tr == "/loop/timing":  # 3. the loop's compute time (the perf clock)
                assert mf["compute_us"] == 0.0
                mr.pop("compute_us"), mf.pop("compute_us")
            elif tr == "/safe_state":  # the safe state's host time (the perf clock)
                assert mf["host_s"] == 0.0
                mr.pop("host_s"), mf.pop("host_s")
            assert mr == mf, tr
    # 4. the timing record's compute statistics (the perf clock again)
    compute = {"compute_p50_us", "compute_p99_us", "compute_p999_us", "compute_max_us"}
    assert {k: v for k, v in meta_r["timing"].items() if k not in compute} == {
        k: v for k, v in meta_f["timing"].items() if k not in compute}
    assert {k for k in meta_r if meta_r[k] != meta_f[k]} == {"run", "timing"}


# --- noise presets ------------------------------------------------------------------------

def still(path: Path) -> dict[str, np.ndarray]:
    """The standstill segment's samples per signal (the last STILL_S before the setup)."""
    _, _, msgs = records(path)
    t_setup = next(m["t_s"] for m in decoded(msgs, "/case") if m["phase"] == "setup")

    def keep(m):
        return t_setup - STILL_S <= m["t_s"] < t_setup

    st = [m for m in decoded(msgs, "/ema/state") if keep(m)]
    lf = [m for m in decoded(msgs, "/load/force") if keep(m)]
    return {"acu.i_a": np.array([m["phase_current_a"][0] for m in st]),
            "acu.i_b": np.array([m["phase_current_a"][1] for m in st]),
            "acu.vdc": np.array([m["vdc_v"] for m in st]),
            "io.load_cell": np.array([m["actual_n"] for m in lf]),
            "io.lvdt": np.array([m["rod_position_mm"] for m in lf]) * 1e-3}


# Quantisation after the sensor: the CAN frame's step (ACU) or the I/O module's converter.
AFTER = {"acu.i_a": 0.01, "acu.i_b": 0.01, "acu.vdc": 0.01, "io.load_cell": 0.5,
         "io.lvdt": 10.0 / 32767 * 0.03}
SENSOR = {"acu.i_a": "acu.phase_current", "acu.i_b": "acu.phase_current",
          "acu.vdc": "acu.bus_voltage", "io.load_cell": "io.load_cell", "io.lvdt": "io.lvdt"}


def test_noise_presets_change_the_data_as_documented(synth):
    runs = {p: synth(noise=p) for p in ("none", "default", "high")}
    data = {p: still(o.run.log_path) for p, o in runs.items()}
    for ch, sensor in SENSOR.items():
        clean = data["none"][ch]
        assert clean.size >= 1000
        assert clean.std() < 0.02 * PRESETS["default"][sensor].std, ch  # ideal sensors
        # vdc travels in the 10 ms ACU_POWER frame (~120 independent samples here), which
        # is to carry the mean over its period: its noise is then not the per-sample std,
        # so only its offset is checked. The 1 ms channels are checked for both.
        per_sample = ch != "acu.vdc"
        n_eff = clean.size if per_sample else clean.size / 10
        for preset in ("default", "high"):
            s = PRESETS[preset][sensor]
            x = data[preset][ch]
            want = math.sqrt(s.std ** 2 + (s.lsb ** 2 + AFTER[ch] ** 2) / 12.0)
            if per_sample:
                assert x.std() == pytest.approx(want, rel=4 / math.sqrt(2 * n_eff)), (ch,
                                                                                      preset)
            # Its offset: the mean moved from the ideal reading by the drawn offset.
            offset = runs[preset].truth["noise"]["offsets"][ch]
            tol = 4 * want / math.sqrt(n_eff) + s.lsb + AFTER[ch]
            assert x.mean() - clean.mean() == pytest.approx(offset, abs=tol), (ch, preset)
        if per_sample:
            assert data["high"][ch].std() > 2.5 * data["default"][ch].std(), ch


# --- the truth file -----------------------------------------------------------------------

def test_the_truth_file_holds_the_truth_and_rebuilds_the_plant(synth):
    out = synth()
    t = out.truth
    assert out.truth_path == truth_path(out.run.log_path)
    assert out.truth_path.name == out.run.log_path.stem + ".truth.json"
    assert t["log"] == out.run.log_path.name and t["seed"] == 11 and t["fidelity"] == "averaged"
    assert [e["name"] for e in t["effects"]] == ["hall_offset", "lock"]
    assert t["effects"][1]["params"]["unlock_force_n"] == {
        "value": 613.7, "unit": "N", "default": 600.0, "off": 0.0}
    errors = t["perturbation"]["params"]
    assert set(errors) == {f"{s}.{k}" for s, k in PERTURBED}
    assert all(abs(e["error_pct"]) <= 3.0 and e["truth"] != e["nominal"]
               for e in errors.values())
    assert t["noise"]["preset"] == "default" and set(t["noise"]["offsets"]) >= {"io.load_cell"}
    rebuilt = read_truth_model(out.truth_path)
    assert rebuilt.values == out.truth_params.values
    nominal = load()
    changed = {k for k in nominal.values if nominal.values[k] != rebuilt.values[k]}
    assert changed == set(PERTURBED) | {("effect_hall_offset", "offset_deg"),
                                        ("effect_lock", "unlock_force_n"),
                                        ("effect_lock", "travel_mm")}
