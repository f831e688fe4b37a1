"""The command line's small truths: a subcommand's usage error shows that subcommand's
usage; a file of the wrong kind is refused naming the kind expected and the kind it is."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.cli import main

ROOT = Path(__file__).resolve().parents[1]
PLAN = str(ROOT / "plans" / "six_case.toml")
BENCH = str(ROOT / "benches" / "sim.toml")
PARAMS = str(ROOT / "sim_targets" / "ema" / "params.toml")


@pytest.mark.parametrize("argv, usage", [
    (["run", PLAN, "--fast"], "usage: hil run "),
    (["plan", "check", PLAN, "--fast"], "usage: hil plan check "),
    (["log", "info", "x.mcap", "--bogus"], "usage: hil log info "),
    (["bench", "realtime", "--nope"], "usage: hil bench realtime "),
    (["simulate", "--nz", "1", "--vdc", "28", "--direction", "extend", "extra"],
     "usage: hil simulate "),
])
def test_a_subcommand_usage_error_shows_its_own_usage(argv, usage, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert err.startswith(usage), err
    assert "unrecognized arguments" in err


def test_the_top_level_usage_error_is_the_top_levels(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--bogus"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.startswith("usage: hil [-h]")


@pytest.mark.parametrize("argv, expected, actual", [
    (["simulate", "--nz", "1", "--vdc", "28", "--direction", "extend", "--params", PLAN],
     "a parameter file", "a plan"),
    (["simulate", "--nz", "1", "--vdc", "28", "--direction", "extend", "--params", BENCH],
     "a parameter file", "a bench file"),
    (["run", BENCH], "a plan", "a bench file"),
    (["run", PARAMS], "a plan", "a parameter file"),
    (["plan", "check", PLAN, "--bench", PLAN], "a bench file", "a plan"),
    (["run", PLAN, "--bench", PARAMS], "a bench file", "a parameter file"),
])
def test_a_file_of_the_wrong_kind_names_the_kind_expected(argv, expected, actual, capsys):
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 3
    assert f": not {expected}: it is {actual} (" in err, err
    assert "must be a number" not in err and "unknown" not in err


def test_plan_check_at_80_columns_never_splits_a_criterion_name(capsys, monkeypatch):
    from hil.plans.criteria import MEASUREMENTS

    monkeypatch.setenv("COLUMNS", "80")
    assert main(["plan", "check", PLAN]) == 0
    out = capsys.readouterr().out
    assert max(map(len, out.splitlines())) <= 80
    names = [m for m in MEASUREMENTS if m in Path(PLAN).read_text()]
    assert "peak_phase_current_arms" in names and len(names) >= 5
    for name in names:
        assert name in out, f"{name} split across lines"


def test_plan_check_shows_the_ambient_only_when_a_case_states_one(capsys, tmp_path):
    assert main(["plan", "check", PLAN]) == 0
    assert "ambient" not in capsys.readouterr().out
    cold = tmp_path / "cold.toml"
    cold.write_text(Path(PLAN).read_text().replace('name = "normal-low"',
                                                   'name = "normal-low"\nambient_c = -20.0', 1))
    assert main(["plan", "check", str(cold), "--json"]) == 0
    cases = __import__("json").loads(capsys.readouterr().out)["cases"]
    assert [c["ambient_c"] for c in cases][:3] == [None, -20.0, None]
    assert main(["plan", "check", str(cold)]) == 0
    out = capsys.readouterr().out
    assert "ambient" in out and "-20 C" in out and "20 C" in out


def test_doctor_title_has_one_pair_of_parentheses(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "120")
    assert main(["doctor"]) == 0
    out = capsys.readouterr().out
    assert "bench check (the built-in all-simulation bench)" in out
    assert "((" not in out and "))" not in out
