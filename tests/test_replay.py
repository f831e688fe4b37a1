"""Replay: the model driven open loop with a run's recorded inputs, compared with it.

One nominal case (extension + retraction) is run on the simulated bench (averaged plant,
~4 s) and replayed with the same model; then with deliberately wrong parameters; and a
run killed with SIGKILL is recovered and replayed.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.analysis.records import recorded_strokes
from hil.analysis.replay import replay
from hil.cli import main
from hil.logs.reader import read_log

ROOT = Path(__file__).resolve().parents[1]
PARAMS = ROOT / "sim_targets" / "ema" / "params.toml"


@pytest.fixture(scope="module")
def run_log(nominal_log):
    return nominal_log


def _variant(tmp_path, key, factor):
    text = PARAMS.read_text()
    m = re.search(rf"^({key}\s*=\s*{{ value = )([0-9.eE+-]+)", text, re.M)
    p = tmp_path / f"{key}.toml"
    p.write_text(text[:m.start(2)] + repr(float(m.group(2)) * factor) + text[m.end(2):])
    return p


@pytest.fixture(scope="module")
def same(run_log, tmp_path_factory):
    return replay(run_log, fidelity="averaged", out_dir=tmp_path_factory.mktemp("cmp"))


def test_replay_with_the_same_model_reproduces_the_retraction_to_can_resolution(same, prm):
    """The record is what the ACU reports: its Hall count (one edge = 0.017 mm) and its
    Hall-timed speed. The replay starts the rotor from the recorded count, which places it
    only within one edge, so the first edges of the ramp and the approach (which starts
    from the count) come at slightly different times; on the plateau the replay agrees to
    the CAN frames' 1 rpm and 0.01 A."""
    ret = next(s for s in same.strokes if s.stroke.direction == "retract")
    sig = ret.signals
    edge_mm = (prm["transmission", "screw_lead"] / prm["transmission", "gear_ratio"]
               / (6 * prm["motor", "pole_pairs"])) * 1e3
    assert sig["position_mm"]["rmse"] < edge_mm
    assert sig["speed_rpm"]["rmse_by_phase"]["plateau"] < 1.0
    assert sig["phase_current_arms"]["rmse_by_phase"]["plateau"] < 0.03
    assert sig["speed_rpm"]["rmse"] < 30.0
    assert sig["phase_current_arms"]["rmse"] < 0.2
    assert sig["speed_rpm"]["correlation"] > 0.9999


def test_the_extension_follows_the_record_until_the_pulsing_drifts(same):
    """Why the extension is not reproduced to its end: with the aiding load the drive
    pulses between Grounded Mode and CDM, a limit cycle whose phase depends sensitively on
    the state: a sub-rpm difference flips one Grounded/CDM decision of the 100 Hz PI and
    from there the phase drifts. The record cannot carry the plant's inputs exactly (the
    load cell as a 1 ms average quantised to 0.5 N, the bus voltage every 10 ms, and in
    the bench the efficiency sees the instantaneous force, in the replay the tick mean).
    Even the world's exact tick-averaged force, unquantised, drifts after ~1-2 s (issue
    note). The replay follows the record to CAN resolution through the ramp and the first
    pulses (the extension starts on the retracted stop, where the rotor angle is known)."""
    ext = next(s for s in same.strokes if s.stroke.direction == "extend")
    s = ext.stroke
    err = np.abs(ext.model["speed_rpm"] - s.rec["speed_rpm"])
    first = s.t - s.t_cmd <= 0.8
    assert np.any(s.drive[first] == "GROUNDED")  # pulses already in that window
    assert err[first].max() < 2.0
    assert ext.signals["speed_rpm"]["where"]["phase"] in ("plateau", "approach")
    assert ext.signals["position_mm"]["rmse"] < 0.1  # the stroke itself still agrees


@pytest.mark.parametrize("key, factor", [("coulomb_torque", 1.3), ("ke", 0.9)])
def test_a_wrong_parameter_shows_a_clear_localised_error(run_log, same, tmp_path, key, factor):
    wrong = replay(run_log, params=str(_variant(tmp_path, key, factor)))
    ok_r = next(s for s in same.strokes if s.stroke.direction == "retract").signals
    bad_r = next(s for s in wrong.strokes if s.stroke.direction == "retract").signals
    # The current is what a torque error shows first: on the plateau (where the replay's
    # own error is at CAN resolution) many times the replay's own error.
    bad_i = bad_r["phase_current_arms"]["rmse_by_phase"]["plateau"]
    assert bad_i > 10 * ok_r["phase_current_arms"]["rmse_by_phase"]["plateau"]
    assert bad_i > 0.1
    # The speed error sits in the transients (ramp, approach), where the PI is catching up.
    by_phase = bad_r["speed_rpm"]["rmse_by_phase"]
    assert max(by_phase["ramp"], by_phase["approach"]) > 3 * by_phase["plateau"]


def test_the_comparison_log_carries_model_beside_record(same):
    info = read_log(same.out)
    counts = {c.topic: c.message_count for c in info.channels}
    ticks = sum(s.stroke.t.size for s in same.strokes)
    assert counts["/model/ema/state"] == counts["/model/error"] == ticks
    assert counts["/replay/stroke"] == 2 and counts["/ema/state"] > ticks
    assert info.metadata["replay"]["fidelity"] == "averaged"


def test_replay_cli_json(run_log, tmp_path, capsys):
    assert main(["replay", str(run_log), "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [s["stroke"] for s in out["strokes"]] == ["extend", "retract"]
    assert set(out["strokes"][0]["signals"]) == {"position_mm", "speed_rpm",
                                                 "phase_current_arms", "idc_a"}


@pytest.mark.parametrize("content", [b"not an mcap file at all\n", b""])
def test_a_file_that_is_not_mcap_gets_a_clear_error(tmp_path, capsys, content):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    for argv in (["replay", str(bad)], ["replay", str(bad), "--play", "--port", "0"],
                 ["report", str(bad), "--out", str(tmp_path / "rep")], ["log", "info", str(bad)],
                 ["log", "recover", str(bad), "-o", str(tmp_path / "r.mcap")]):
        assert main(argv) == 3, argv
        err = capsys.readouterr().err
        assert str(bad) in err and "Traceback" not in err


def test_a_log_without_the_needed_channels_gets_a_clear_error(tmp_path, capsys):
    from hil.logs.writer import RunLog

    p = tmp_path / "events_only.mcap"
    with RunLog(p, start_epoch_ns=0, metadata={}) as log:
        log.event(0.0, 2, "hello")
    assert main(["replay", str(p)]) == 3
    assert "no ticks recorded" in capsys.readouterr().err


KILL_PLAN = """
import time
NAME = "killme"
def run(bench):
    bench.supply(28.0, 30.0, settle_s=0.1)
    for k in range(20):
        bench.stroke("extend" if k % 2 == 0 else "retract", 1.0, timeout_s=20.0, case=f"s{k}")
        print(f"T {bench.t:.3f}", flush=True)
        if bench.t > 15.0:
            time.sleep(600)  # the run stands still here, at a run time the test knows
"""


def test_a_run_killed_by_sigkill_is_recovered_and_replayed(tmp_path, capsys):
    plan = tmp_path / "killme.py"
    plan.write_text(KILL_PLAN)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", str(plan), "--fidelity",
                             "averaged", "--json", "--out", str(tmp_path / "logs")],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    reached = 0.0
    deadline = time.monotonic() + 600  # generous: a loaded machine runs the plan slowly
    for line in proc.stdout:  # the script prints its run time after every stroke
        if line.startswith("T "):
            reached = float(line.split()[1])
            if reached > 15.0 or time.monotonic() > deadline:
                break
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    damaged = next((tmp_path / "logs").glob("*.mcap"))
    assert not read_log(damaged).complete

    fixed = tmp_path / "fixed.mcap"
    assert main(["log", "recover", str(damaged), "-o", str(fixed)]) == 0
    err = capsys.readouterr().err
    assert "no summary" in err and "lost" in err
    info = read_log(fixed)
    assert info.complete
    # The run stood at `reached` s of run time when it was killed: at most the flush
    # period (0.5 s of run time) may be missing from its end.
    assert reached > 15.0
    start_ns = int(info.metadata["run"]["start_epoch_ns"])
    last_s = (info.end_ns - start_ns) / 1e9
    assert reached - 0.5 - 1e-3 <= last_s <= reached + 1e-3

    damaged_strokes, _, damaged_warnings = recorded_strokes(damaged)
    fixed_strokes, _, fixed_warnings = recorded_strokes(fixed)
    assert len(damaged_strokes) == len(fixed_strokes) >= 2
    assert any("no summary" in w for w in damaged_warnings)
    assert not any("no summary" in w for w in fixed_warnings)
    res = replay(damaged)
    assert res.warnings and "no summary" in res.warnings[0]
    done = [s for s in res.strokes if s.stroke.complete]
    assert done and all(s.signals["position_mm"]["rmse"] < 0.1 for s in done)


def test_recover_refuses_a_file_with_nothing_left(run_log, tmp_path, capsys):
    stub = tmp_path / "stub.mcap"
    stub.write_bytes(run_log.read_bytes()[:30])  # the magic and a torn header
    assert main(["log", "recover", str(stub), "-o", str(tmp_path / "r.mcap")]) == 3
    assert "nothing to recover" in capsys.readouterr().err
    assert not (tmp_path / "r.mcap").exists()


def test_a_simulated_run_re_run_from_its_commands_reproduces_every_tick(run_log, capsys):
    """Self-consistency with complete inputs: the supply program, the valve commands and
    the ACU requests, with the latencies of their paths. Every tick of both strokes,
    extension pulsing included, to within half the resolution of the frame that carried
    the value (0.01 mm, 1 rpm, 0.01 A, 0.5 N): numerical precision of the record."""
    from hil.analysis.replay import replay_commanded

    res = replay_commanded(run_log)
    assert res["ticks"] > 10_000
    for name, err in res["max_error_lsb"].items():
        assert err <= 0.5 + 1e-6, (name, err)
    assert main(["replay", str(run_log), "--commanded"]) == 0
    assert "reproduced" in capsys.readouterr().out


def test_the_commanded_replay_needs_a_simulated_run(run_log, tmp_path, capsys):
    from mcap.writer import Writer  # a copy whose metadata says "real bench"

    from hil.logs.reader import iter_raw

    info = read_log(run_log)
    p = tmp_path / "real.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        meta = dict(info.metadata)
        meta["bench"] = {**meta["bench"], "simulated": "False"}
        for name, data in meta.items():
            w.add_metadata(name, data)
        sid = w.register_schema("s", "jsonschema", b"{}")
        ch = {}
        for topic, t, data in iter_raw(run_log, ("/ema/state", "/case")):
            if topic not in ch:
                ch[topic] = w.register_channel(topic, "json", sid)
            w.add_message(ch[topic], t, data, t)
        w.finish()
    assert main(["replay", str(p), "--commanded"]) == 3
    assert "not a simulated run" in capsys.readouterr().err


def test_a_source_resistance_of_the_model_does_not_drop_the_recorded_bus_voltage_again(
        run_log, prm):
    """The record's bus voltage is the ACU's own, behind the harness: a model with a
    source resistance replays exactly as one without (the drop is already in the input;
    the supply readback is where the resistance shows, gap.supply_prediction)."""
    from hil.analysis.replay import replay_stroke

    s = recorded_strokes(run_log)[0][1]  # the retraction: 25 A peaks, a 2.5 V drop at 0.1 ohm
    plain = replay_stroke(prm, "averaged", s)
    harness = replay_stroke(prm.with_values({("effect_source_resistance", "r_source_ohm"): 0.1}),
                            "averaged", s)
    for k in ("position_mm", "speed_rpm", "phase_current_arms", "idc_a", "v_dem_v"):
        np.testing.assert_array_equal(harness[k], plain[k])


def test_the_replayed_lvdt_carries_the_models_backlash(run_log, prm):
    """The model's LVDT is its rod beyond the backlash, plus the load cell's give: half the
    free play ahead of the ACU's count under tension, behind it under compression."""
    from hil.analysis.replay import replay_stroke

    s = recorded_strokes(run_log)[0][0]  # the extension: tension, then compression near its end
    f = s.rec["force_n"]
    give_mm = f / prm["load_servo", "load_cell_stiffness"] * 1e3
    for backlash_mm in (0.0, 0.15):
        m = replay_stroke(prm.with_values({("effect_backlash", "backlash_mm"): backlash_mm}),
                          "averaged", s)
        play = m["rod_position_mm"] - m["position_mm"] - give_mm
        tension, compression = play[f > 300.0], play[f < -50.0]
        assert tension.size > 1000 and compression.size > 100
        assert np.median(tension) == pytest.approx(backlash_mm / 2, abs=0.003)
        assert np.median(compression) == pytest.approx(-backlash_mm / 2, abs=0.003)
