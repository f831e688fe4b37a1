"""``hil synth`` without a run: the library listing, the truth model for every effect of
the registry, the parameter errors, and bad input (one line, exit 3, nothing written)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.bench.synth import (
    PERTURBED,
    SynthError,
    check_pct,
    draw_errors,
    parse_effects,
    truth_model,
    truth_path,
)
from hil.cli import main
from sim_targets.ema import load
from sim_targets.ema.effects import ALL, OUTSIDE

ROOT = Path(__file__).resolve().parents[1]
PLAN = """\
[plan]
name = "tiny"
[defaults]
current_limit_a = 30.0
stroke_timeout_s = 0.5
strokes = ["extend"]
[[case]]
name = "c"
nz = 1.0
vdc = VDC
"""


# --- the library --------------------------------------------------------------------------

def test_list_effects_json_is_the_registry(capsys):
    assert main(["synth", "--list-effects", "--json"]) == 0
    lib = {e["name"]: e for e in json.loads(capsys.readouterr().out)["effects"]}
    assert list(lib) == list(ALL)  # the library's, then the one outside it
    assert [n for n, e in lib.items() if not e["in_library"]] == list(OUTSIDE)
    for name, eff in ALL.items():
        got = lib[name]
        assert got["description"] == eff.description and got["section"] == eff.section
        assert [p["key"] for p in got["params"]] == [p.key for p in eff.params]
        for g, p in zip(got["params"], eff.params, strict=True):
            assert (g["unit"], g["default"], g["off"], g["min"], g["max"]) == (
                p.unit, p.default, p.off, p.bounds.lo, p.bounds.hi)
            assert g["bounds"] == p.bounds.text(p.key)


def test_list_effects_table_names_every_effect_and_parameter(capsys):
    assert main(["synth", "--list-effects"]) == 0
    text = capsys.readouterr().out
    for eff in ALL.values():
        assert eff.name in text
        for p in eff.params:
            assert p.key in text and f"{p.default:g}" in text


def test_help_says_which_fidelity_is_the_default_and_why(capsys):
    with pytest.raises(SystemExit):
        main(["synth", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "switching unless it says otherwise" in text
    assert "averaged: for sweeps" in text and "171 s against 229 s switching" in text
    assert "none = ideal sensors" in text and "Exit codes" in text


# --- the truth model, for every effect of the registry -----------------------------------

@pytest.mark.parametrize("name", list(ALL))
def test_every_effect_switches_on_in_the_truth_at_its_default(name):
    nominal = load()
    effects = parse_effects([name])
    eff = ALL[name]
    assert effects == {name: {p.key: p.default for p in eff.params}}
    errors, _ = draw_errors(nominal, 3.0, seed=1)
    truth = truth_model(nominal, effects, errors)
    assert truth.effects == [name] and nominal.effects == []
    for p in eff.params:
        assert truth[eff.section, p.key] == p.default
    # With a value at the top of its bounds too.
    top = eff.params[0]
    spec = f"{name}={top.key}={top.bounds.hi!r}"
    assert truth_model(nominal, parse_effects([spec]), errors)[eff.section, top.key] == \
        top.bounds.hi


def test_two_effects_and_no_effect():
    nominal = load()
    errors, _ = draw_errors(nominal, 3.0, seed=2)
    both = truth_model(nominal, parse_effects(["lock", "backlash=backlash_mm=0.4"]), errors)
    assert both.effects == ["lock", "backlash"]
    assert both["effect_backlash", "backlash_mm"] == 0.4
    assert truth_model(nominal, {}, errors).effects == []


def test_the_errors_fall_on_the_physical_parameters_only():
    nominal = load()
    errors, capped = draw_errors(nominal, 3.0, seed=5)
    assert set(errors) == set(PERTURBED) and not capped
    for key, v in errors.items():
        assert v != nominal[key] and abs(v / nominal[key] - 1.0) <= 0.03
    truth = truth_model(nominal, {}, errors)
    untouched = {k for k in nominal.values if k not in PERTURBED}
    assert all(truth[k] == nominal[k] for k in untouched)
    # Firmware constants, geometry, numerics, the rig's servo and supply: none perturbed.
    assert not {s for s, _ in PERTURBED} & {"acu", "electronics", "kinematics", "simulation",
                                             "load_servo", "supply"}
    assert ("transmission", "gear_ratio") not in PERTURBED
    assert ("transmission", "screw_lead") not in PERTURBED


def test_the_errors_are_seeded_uniform_and_stay_physical():
    nominal = load()
    assert draw_errors(nominal, 3.0, 9) == draw_errors(nominal, 3.0, 9)
    assert draw_errors(nominal, 3.0, 9)[0] != draw_errors(nominal, 3.0, 10)[0]
    assert draw_errors(nominal, 0.0, 9)[0] == {k: nominal[k] for k in PERTURBED}
    ratios = [v / nominal[k] - 1.0 for s in range(300)
              for k, v in draw_errors(nominal, 10.0, s)[0].items()
              if k != ("efficiency", "eta_inf")]
    assert min(ratios) >= -0.1 and max(ratios) <= 0.1
    assert min(ratios) < -0.09 and max(ratios) > 0.09  # the band is used to its edges
    caps = 0
    for s in range(300):  # at 20 % eta_inf could exceed eta_0: it is held at eta_0
        errors, capped = draw_errors(nominal, 20.0, s)
        assert errors["efficiency", "eta_inf"] <= errors["efficiency", "eta_0"]
        caps += capped
        truth_model(nominal, {}, errors)  # valid: eta_0 < 1, every range held
    assert caps > 0


def test_pct_and_sidecar_name():
    assert check_pct("2.5") == 2.5 and check_pct(0) == 0.0
    with pytest.raises(SynthError, match="--perturb = 21 is out of range; allowed 0 <= pct "
                                         "<= 20 %"):
        check_pct(21)
    assert truth_path("d/run.mcap") == Path("d/run.truth.json")
    assert truth_path("d/run") == Path("d/run.truth.json")


# --- bad input: one line, exit 3, nothing written -----------------------------------------

def synth_cli(tmp_path: Path, capsys, *args: str, vdc: str = "28.0", plan: str | None = None):
    p = tmp_path / "tiny.toml"
    p.write_text(PLAN.replace("VDC", vdc) if plan is None else plan)
    out = tmp_path / "out" / "s.mcap"
    code = main(["synth", str(p), "--fidelity", "averaged", "--out", str(out), *args])
    return code, capsys.readouterr(), out


@pytest.mark.parametrize("args, needle", [
    (["--effect", "warp"], "unknown effect 'warp'; the library has: lock, "),
    (["--effect", "lock=force=3"], "effect lock has no parameter 'force'; its parameters: "
                                   "unlock_force_n, travel_mm"),
    (["--effect", "lock=unlock_force_n=abc"], "lock.unlock_force_n must be a number, got 'abc'"),
    (["--effect", "lock=unlock_force_n=9000"], "--effect lock.unlock_force_n = 9000.0 is out "
                                               "of range; allowed 0 <= unlock_force_n <= 5000 N"),
    (["--effect", "lock=unlock_force_n"], "'unlock_force_n' is not key=value"),
    (["--effect", "lock", "--effect", "lock=travel_mm=5"], "--effect lock is given twice"),
    (["--perturb", "25"], "--perturb = 25.0 is out of range; allowed 0 <= pct <= 20 %"),
    (["--perturb", "-1"], "--perturb = -1.0 is out of range"),
    (["--perturb", "lots"], "--perturb must be a number with 0 <= pct <= 20 %, got 'lots'"),
    (["--perturb", "nan"], "--perturb = nan is out of range"),
    (["--seed", "-3"], "--seed = -3 is out of range; allowed 0 <= seed <= 999999 (a whole number)"),
    (["--seed", "1.5"], "--seed must be a number"),
    (["--noise", "loud"], "--noise 'loud' is not a preset; choose one of none, default, high"),
    (["--bench", str(ROOT / "benches" / "example-real.toml")],
     "hil synth runs on the simulated bench;"),
    (["--bench", "missing-bench.toml"], "missing-bench.toml: bench configuration file not "
                                        "found"),
])
def test_bad_options_are_refused_with_one_line_and_nothing_written(tmp_path, capsys, args,
                                                                   needle):
    code, cap, out = synth_cli(tmp_path, capsys, *args)
    assert_refused(code, cap, out, needle)


@pytest.mark.parametrize("plan, vdc, needle", [
    ("[plan\n", "28", "tiny.toml: not valid TOML"),
    (None, "70", "vdc = 70 is out of range"),
    (None, "40.0", "asks for Vdc 40 V, outside the bench envelope 0..34 V"),
    ("[plan]\nname = 'x'\n", "28", "tiny.toml"),
])
def test_a_bad_plan_is_refused_with_one_line_and_nothing_written(tmp_path, capsys, plan, vdc,
                                                                 needle):
    text = None if plan is None else plan
    code, cap, out = synth_cli(tmp_path, capsys, vdc=vdc, plan=text)
    assert_refused(code, cap, out, needle)


def test_a_missing_plan_file(tmp_path, capsys):
    out = tmp_path / "out" / "s.mcap"
    code = main(["synth", str(tmp_path / "nope.toml"), "--out", str(out)])
    assert_refused(code, capsys.readouterr(), out, "nope.toml: plan file not found")


@pytest.mark.parametrize("existing", ["log", "truth"])
def test_an_existing_log_or_truth_is_never_overwritten(tmp_path, capsys, existing):
    out = tmp_path / "out" / "s.mcap"
    out.parent.mkdir()
    victim = out if existing == "log" else truth_path(out)
    victim.write_text("keep me")
    code, cap, _ = synth_cli(tmp_path, capsys)
    assert code == 3 and "exists; hil synth never overwrites" in cap.err
    assert len(cap.err.strip().splitlines()) == 1
    assert victim.read_text() == "keep me" and sorted(out.parent.iterdir()) == [victim]


def test_usage_errors_exit_2(tmp_path, capsys):
    assert main(["synth"]) == 2
    assert main(["synth", "plan.toml"]) == 2  # no --out
    assert "a PLAN and --out LOG are needed" in capsys.readouterr().err


def assert_refused(code: int, cap, out: Path, needle: str) -> None:
    assert code == 3, cap.err
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("hil synth: ") and "Traceback" not in cap.err
    assert needle in lines[0], (needle, lines[0])
    assert cap.out == ""
    assert not out.exists() and not truth_path(out).exists() and not out.parent.exists()


# --- the simulated bench's noise keys and plant override ---------------------------------

@pytest.mark.parametrize("text, needle", [
    ('[simulation]\nnoise = "loud"\n', "[simulation].noise = 'loud' is not allowed; choose "
                                       "one of 'none', 'default', 'high'"),
    ("[simulation]\nseed = -1\n", "[simulation].seed = -1 is out of range; allowed 0 <= seed "
                                  "<= 999999 (a whole number)"),
    ("[simulation]\nseed = 2.5\n", "[simulation].seed = 2.5 must be a whole number"),
])
def test_bench_file_noise_keys_are_checked(tmp_path, text, needle):
    from hil.bench.config import ConfigError, load_bench

    f = tmp_path / "b.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_bench(f)
    assert needle in str(exc.value)


def test_a_noisy_bench_reads_through_sensors_and_runs_the_plant_it_is_given(tmp_path):
    from dataclasses import replace

    from hil.bench.config import load_bench
    from hil.bench.devices import open_bench
    from sim_targets.sensors import AcuSensors, LoadSensors, SupplySensors

    f = tmp_path / "b.toml"
    f.write_text('[simulation]\nfidelity = "averaged"\nnoise = "high"\nseed = 4\n')
    cfg = load_bench(f)
    truth = load().with_values({("motor", "ke"): 0.0125})
    with open_bench(cfg, plant_params=truth) as b:
        assert b.world.plant.params is truth
        assert (b.sensors.preset, b.sensors.seed) == ("high", 4)
        ports = [b.sim_port(k) for k in ("supply", "acu", "load_servo")]
        assert [type(p) for p in ports] == [SupplySensors, AcuSensors, LoadSensors]
    quiet = replace(cfg, simulation=replace(cfg.simulation, noise="none"))
    with open_bench(quiet) as b:
        assert b.sensors is None and b.sim_port("acu") is b.world
        assert b.world.plant.params.values == load().values
