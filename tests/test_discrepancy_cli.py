"""``hil discrepancy`` as a user meets it: the verdict on a clean record, the JSON keys a
script reads, the model file it writes, and bad input refused with one line."""

from __future__ import annotations

import pytest
from mcap.writer import Writer

from hil.analysis.discrepancy.model_file import ModelFileError, with_effect, write_model
from hil.cli import main
from sim_targets.ema import load
from sim_targets.ema.params import DEFAULT_PATH

KEYS = {"verdict", "effect", "params", "candidates", "localisation", "rmse_before",
        "rmse_after", "model_out", "separating_plan"}


def test_the_model_file_changes_only_the_effect_values(tmp_path):
    text = DEFAULT_PATH.read_text()
    new = with_effect(text, "lock", {"unlock_force_n": 612.5, "travel_mm": 3.0}, "x")
    changed = [(a, b) for a, b in zip(text.splitlines(), new.splitlines(), strict=True)
               if a != b]
    assert len(changed) == 2 and all("value = " in b for _, b in changed)
    p = write_model(DEFAULT_PATH, "friction", {"coulomb_nm": 0.02}, tmp_path / "m.toml",
                    "fitted by a test\non two lines")
    prm = load(p)
    assert prm.effects == ["friction"] and prm["effect_friction", "coulomb_nm"] == 0.02
    assert p.read_text().startswith("# fitted by a test\n# on two lines\n")
    with pytest.raises(ModelFileError, match="no nonexistent_key under \\[effect_friction\\]"):
        with_effect(text, "friction", {"nonexistent_key": 1.0}, "x")
    assert not list(tmp_path.glob("*.tmp"))


def test_a_value_fitted_onto_its_bound_is_put_on_it_not_refused(tmp_path):
    """Measured in CI's iron-loss run: a coefficient on its bound mapped to eddy_w =
    -2.2e-16, and the own-model step's parameter file was refused (0 <= eddy_w)."""
    from hil.analysis.discrepancy.candidates import on_bounds
    from sim_targets.ema.params import ParameterError

    got = on_bounds("iron_loss", {"hysteresis_w": 3.0, "eddy_w": -2.220446049250313e-16})
    assert got == {"hysteresis_w": 3.0, "eddy_w": 0.0}
    assert on_bounds("backdrive_efficiency", {"ratio": 1.2 + 1e-15}) == {"ratio": 1.2}
    assert on_bounds("iron_loss", {"eddy_w": -1e-3}) == {"eddy_w": -1e-3}  # not rounding
    write_model(DEFAULT_PATH, "iron_loss", got, tmp_path / "m.toml", "on its bound")
    with pytest.raises(ParameterError, match="eddy_w"):
        write_model(DEFAULT_PATH, "iron_loss", {"eddy_w": -1e-3}, tmp_path / "n.toml", "x")


def _clean(capsys, argv, *needles):
    assert main(argv) == 3
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1, err
    for n in needles:
        assert n in err, err


def test_bad_input_gets_one_line_and_exit_3(tmp_path, capsys, nominal_log):
    _clean(capsys, ["discrepancy", str(tmp_path / "nope.mcap")], "nope.mcap: no such file")
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n")
    _clean(capsys, ["discrepancy", str(text), "--out", str(tmp_path / "o")], "notes.mcap")
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        cid = w.register_channel("/foo", "json", sid)
        w.add_message(cid, 0, b"{}", 0)
        w.finish()
    _clean(capsys, ["discrepancy", str(other), "--out", str(tmp_path / "o")], "other.mcap",
           "missing")
    _clean(capsys, ["discrepancy", str(nominal_log), "--tolerance", "50"],
           "--tolerance 50", "0 < PCT <= 25")
    bad = tmp_path / "bad.toml"
    bad.write_text("[motor]\nresistance = 'x'\n")
    _clean(capsys, ["discrepancy", str(nominal_log), "--model", str(bad), "--out",
                    str(tmp_path / "o")], "--model", "bad.toml")
    assert not (tmp_path / "o" / "summary.json").exists()
