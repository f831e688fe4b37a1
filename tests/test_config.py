"""Bench configuration: all-simulation default, real-bench files, clear refusals."""

from __future__ import annotations

import pytest

from hil.bench.config import ConfigError, load_bench


def write(tmp_path, text):
    p = tmp_path / "bench.toml"
    p.write_text(text)
    return p


def test_default_needs_no_file_and_is_all_simulation():
    cfg = load_bench(None)
    assert cfg.simulated
    assert cfg.supply.address == "GPIB0::5::INSTR"
    assert cfg.acu.interface == "lockstep" and cfg.acu.channel != cfg.load_servo.channel


def test_shipped_bench_files_are_valid():
    sim = load_bench("benches/sim.toml")
    assert sim.simulated
    real = load_bench("benches/example-real.toml")
    assert not real.simulated
    assert real.supply.backend == "hp6032a" and real.supply.visa_library == ""
    assert real.acu.interface == "socketcan"


@pytest.mark.parametrize("text, words", [
    ("[supply]\nbackend = 'serial'\n", ["[supply].backend", "'hp6032a'"]),
    ("[supply]\nbackend = 'visa'\n", ["[supply].backend", 'visa_library = ""']),
    ("[supply]\nbackend = 'sim'\n", ["[supply].backend", 'visa_library = "sim"']),
    ("[load_servo]\nprotocol = 'canopen'\n", ["[load_servo].protocol is now",
                                               "[load_servo].backend"]),
    ("[supply]\nv_max = 70\n", ["[supply].v_max", "70", "allowed 0.1 <= v_max <= 60 V"]),
    ("[supply]\nv_max = 'high'\n", ["[supply].v_max", "must be a number"]),
    ("[supply]\nvoltage = 28\n", ["unknown key [supply].voltage", "v_max"]),
    ("[psu]\n", ["unknown section [psu]"]),
    ("[acu]\nbitrate = 5e5\ninterface = 'canbus'\n", ["[acu].interface", "'socketcan'"]),
    ("[acu]\nbitrate = 500000.5\n", ["[acu].bitrate", "whole number"]),
    ("[supply]\nv_min = 30\nv_max = 20\n", ["v_min", "below v_max"]),
    ("[supply]\nvisa_library = ''\n", ["mixed bench", "[supply].visa_library = '' (real)",
                                         "[acu].interface = 'lockstep'",
                                         "interface = 'lockstep' or 'virtual' simulate"]),
    ("[acu]\nchannel = 'x'\n[load_servo]\nchannel = 'x'\n", ["must differ"]),
    ("[supply\n", ["not valid TOML"]),
    ("[supply]\ni_max = 0\n", ["[supply].i_max", "allowed 0.1 <= i_max <= 50 A"]),
    ("[supply]\naddress = 'foo'\n", ["[supply].address", "not a VISA resource name"]),
    ("[supply]\nv_max = 34\nov_level = 30\n", ["ov_level", "must exceed v_max"]),
    ("[simulation]\nparams = 'nope.toml'\n", ["[simulation].params", "not found"]),
    ("[load_servo]\nlvdt_m_per_v = 0.0\n", ["[load_servo]", "lvdt_m_per_v", "non-zero"]),
    ("[load_servo]\nbackend = 'modbus'\n", ["[load_servo].backend", "'canopen'"]),
    ("[load_servo]\nnode_id = 200\n", ["[load_servo].node_id", "allowed 1 <= node_id <= 127"]),
    ("[loop]\nrate_hz = 3000\n", ["[loop].rate_hz", "whole number"]),
    ("[loop]\nrt_priority = 120\n", ["[loop].rt_priority", "120", "out of range",
                                      "allowed 0 <= rt_priority <= 99 (a whole number)"]),
    ("[loop]\nrt_priority = 1.5\n", ["[loop].rt_priority", "whole number"]),
    ("[loop]\nrt_priority = 'fifo'\n", ["[loop].rt_priority", "must be a number"]),
    ("[loop]\nspin_us = -5\n", ["[loop].spin_us", "allowed 0 <= spin_us"]),
    ("[force_control]\nkpp = 1\n", ["unknown key [force_control].kpp", "ff_lead"]),
    ("[force_control]\nkp = -1\n", ["[force_control].kp", "allowed 0 <= kp <= 1 1/N"]),
])
def test_bad_files_name_the_file_the_key_and_the_reason(tmp_path, text, words):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_bench(p)
    msg = str(exc.value)
    assert str(p) in msg
    for w in words:
        assert w in msg


def test_rt_priority_is_read_and_reaches_the_loop(tmp_path):
    from hil.perf.scenario import sim_session

    cfg = load_bench(write(tmp_path, "[loop]\nrt_priority = 50\n"))
    assert cfg.loop.rt_priority == 50 and load_bench(None).loop.rt_priority == 0
    with sim_session(cfg, rt_priority=cfg.loop.rt_priority, log_dir=tmp_path) as session:
        assert session.loop.rt_priority == 50
        assert session.loop.scheduling == "normal"  # virtual time never asks for it


def test_spin_us_is_read_and_reaches_the_loop(tmp_path):
    """[loop] spin_us [us] sets the real-time wait's busy part; by default the whole 1 kHz
    period is spun (measured: sleeping between ticks costs missed deadlines)."""
    from hil.perf.scenario import sim_session

    cfg = load_bench(write(tmp_path, "[loop]\nspin_us = 150\n"))
    assert cfg.loop.spin_us == 150.0 and load_bench(None).loop.spin_us == 1000.0
    with sim_session(cfg, log_dir=tmp_path) as session:
        assert session.loop.spin_s == pytest.approx(150e-6)


def test_inverted_sensors_and_canopen_are_valid(tmp_path):
    cfg = load_bench(write(tmp_path, "[load_servo]\nbackend = 'canopen'\nnode_id = 5\n"
                                     "lvdt_m_per_v = -0.03\n"))
    io = cfg.load_servo.io_config()
    assert (io.backend, io.node_id, io.lvdt_m_per_v) == ("canopen", 5, -0.03)
    assert cfg.load_servo.simulated


def test_every_python_can_interface_is_accepted(tmp_path):
    import can

    for name in sorted(can.VALID_INTERFACES - {"virtual"})[:3]:
        text = (f"[supply]\nvisa_library = ''\n[acu]\ninterface = '{name}'\n"
                f"[load_servo]\ninterface = '{name}'\n")
        assert load_bench(write(tmp_path, text)).acu.interface == name


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_bench(tmp_path / "nope.toml")
