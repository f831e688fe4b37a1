"""Bench configuration: all-simulation default, real-bench files, clear refusals."""

from __future__ import annotations

import pytest

from hil.config import ConfigError, load_bench


def write(tmp_path, text):
    p = tmp_path / "bench.toml"
    p.write_text(text)
    return p


def test_default_needs_no_file_and_is_all_simulation():
    cfg = load_bench(None)
    assert cfg.simulated
    assert cfg.supply.address == "GPIB0::5::INSTR"
    assert cfg.acu.interface == "virtual" and cfg.acu.channel != cfg.load_servo.channel


def test_shipped_bench_files_are_valid():
    sim = load_bench("benches/sim.toml")
    assert sim.simulated
    real = load_bench("benches/example-real.toml")
    assert not real.simulated
    assert real.supply.backend == "visa" and real.acu.interface == "socketcan"


@pytest.mark.parametrize("text, words", [
    ("[supply]\nbackend = 'serial'\n", ["[supply].backend", "'sim', 'visa'"]),
    ("[supply]\nv_max = 70\n", ["[supply].v_max", "70", "0..60"]),
    ("[supply]\nv_max = 'high'\n", ["[supply].v_max", "must be a number"]),
    ("[supply]\nvoltage = 28\n", ["unknown key [supply].voltage", "v_max"]),
    ("[psu]\n", ["unknown section [psu]"]),
    ("[acu]\nbitrate = 5e5\ninterface = 'canbus'\n", ["[acu].interface", "'socketcan'"]),
    ("[acu]\nbitrate = 500000.5\n", ["[acu].bitrate", "whole number"]),
    ("[supply]\nv_min = 30\nv_max = 20\n", ["v_min", "below v_max"]),
    ("[supply]\nbackend = 'visa'\n", ["mixed bench", "supply real"]),
    ("[acu]\nchannel = 'x'\n[load_servo]\nchannel = 'x'\n", ["must differ"]),
    ("[supply\n", ["not valid TOML"]),
])
def test_bad_files_name_the_file_the_key_and_the_reason(tmp_path, text, words):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_bench(p)
    msg = str(exc.value)
    assert str(p) in msg
    for w in words:
        assert w in msg


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_bench(tmp_path / "nope.toml")
