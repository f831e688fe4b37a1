"""Bench configuration: which backend and address each device has.

A bench file is TOML with one table per device. Every key is optional: a missing file,
section or key takes the all-simulation default, so ``hil run`` needs no file on a laptop
or in CI. Each device section names its ``backend`` (the driver, from the tables of
:mod:`hil.bench.backends`); a device is simulated exactly when its transport is:
``[supply] visa_library = "sim"`` (our VISA library with the HP 6032A model behind it), a
CAN ``interface = "lockstep"`` (our in-process bus; python-can's ``"virtual"`` works too) with
the simulated peer on it.
Mixed benches (real supply, simulated ACU...) are not supported: the simulated devices
share one simulated world, which cannot be coupled to real hardware. A bad file is refused
with the file, the key and the reason, before any device is opened.

Example (a real bench)::

    [supply]
    backend = "hp6032a"
    address = "GPIB0::5::INSTR"
    visa_library = ""          # "" = the system VISA (NI-VISA, Keysight), "@py" = pyvisa-py,
                               # "sim" = the simulated supply (the default)
    v_min = 13.0               # the bench envelope: the plan's 14-32.2 V band plus margin
    v_max = 34.0

    [acu]
    backend = "acu-dbc"
    interface = "socketcan"
    channel = "can0"

    [load_servo]
    backend = "canopen"        # a CiA 401 I/O module; "io-dbc" = drivers/load_io.dbc
    node_id = 5
    interface = "socketcan"
    channel = "can1"
    load_cell_n_per_mv_v = 5000.0

    [force_control]            # the rig's own servo: gains and nominal hydraulics
    piston_area = 6.4e-4
    valve_flow_gain = 8.91e-8

    [loop]
    rate_hz = 1000.0
    overrun_limit = 10
    rt_priority = 50           # SCHED_FIFO for the real-time loop (0 = normal scheduling)
    spin_us = 1000.0           # busy-wait before each deadline [us] (>= period: never sleep)
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import can
from pyvisa import rname

from drivers.can_bus import CanConfig
from drivers.file_kinds import wrong_kind
from drivers.load_servo import LoadIoConfig
from drivers.ranges import Range, check_number, key_text, quoted, type_name
from hil.bench.backends import backend_names
from hil.bench.force_control import ForceControlConfig
from hil.plans.safety import InterlockSetting, parse_interlocks

_IO = LoadIoConfig()  # the driver's defaults are the bench file's defaults


class ConfigError(ValueError):
    """A bench file is unreadable or a key is unknown, of the wrong type or out of range."""


# A key's rule: a Range for numbers, a tuple of allowed strings, or str.
Rule = Range | tuple[str, ...] | type

CAN_INTERFACES = tuple(sorted(can.VALID_INTERFACES))  # python-can's own name table
# CAN interfaces that put the simulated peers on the bus: "lockstep", ours (in-process,
# zero-copy: sim_targets/can_lockstep.py, a python-can plugin), the default; and
# python-can's own "virtual" (deep-copies every frame: 8x the lockstep bus's cost a tick).
SIM_CAN_INTERFACES = ("lockstep", "virtual")
SIM_VISA = "sim"  # [supply].visa_library naming our simulated VISA library
# Keys of earlier bench files, refused with what replaced them.
RENAMED = {
    ("supply", "backend", "sim"): 'the simulated supply is now chosen by visa_library = "sim" '
                                  '(the default), with backend = "hp6032a"',
    ("supply", "backend", "visa"): 'a real supply is now backend = "hp6032a" with '
                                   'visa_library = "" (system VISA) or "@py" (pyvisa-py)',
    ("load_servo", "protocol", None): "[load_servo].protocol is now [load_servo].backend "
                                      '("io-dbc" or "canopen")',
}
SECTIONS = ("supply", "acu", "load_servo", "simulation", "loop", "force_control")


@dataclass(frozen=True)
class SupplyConfig:
    backend: str = "hp6032a"  # the driver (hil.bench.backends)
    address: str = "GPIB0::5::INSTR"
    # pyvisa library: "sim" = our simulated one (the HP 6032A model behind it), "" = the
    # system VISA (NI-VISA, Keysight IO), "@py" = pyvisa-py, or a library path.
    visa_library: str = SIM_VISA
    timeout_ms: float = 2000.0  # GPIB transaction timeout [ms]
    v_min: float = 0.0  # bench envelope [V]: setpoints outside are refused before sending
    v_max: float = 34.0
    i_max: float = 50.0  # [A]
    ov_level: float = 36.0  # front-panel OV trip of the simulated unit [V] (sim only)
    monitor_period: float = 0.1  # supply monitor poll period [s]

    RULES = {"backend": backend_names("supply"), "address": str, "visa_library": str,
             "timeout_ms": Range(10.0, 60000.0, unit="ms"), "v_min": Range(0.0, 60.0, unit="V"),
             "v_max": Range(0.1, 60.0, unit="V"), "i_max": Range(0.1, 50.0, unit="A"),
             "ov_level": Range(0.0, 64.0, unit="V"),
             "monitor_period": Range(0.01, 10.0, unit="s")}

    @property
    def simulated(self) -> bool:
        return self.visa_library == SIM_VISA


@dataclass(frozen=True)
class CanDeviceConfig:
    backend: str = "acu-dbc"  # the driver (hil.bench.backends)
    interface: str = SIM_CAN_INTERFACES[0]
    channel: str = ""
    bitrate: int = 1_000_000
    feedback_timeout: float = _IO.feedback_timeout  # silence beyond this is reported [s]

    RULES = {"backend": backend_names("acu"), "interface": CAN_INTERFACES, "channel": str,
             "bitrate": Range(10_000, 8_000_000, unit="bit/s", integer=True),
             "feedback_timeout": Range(0.002, 10.0, unit="s")}

    @property
    def simulated(self) -> bool:
        return self.interface in SIM_CAN_INTERFACES


@dataclass(frozen=True)
class LoadServoConfig(CanDeviceConfig):
    """The load servo's I/O module: its backend on the CAN bus and the calibration of
    its channels (the fields of :class:`drivers.load_servo.LoadIoConfig`)."""

    backend: str = "io-dbc"  # "io-dbc": drivers/load_io.dbc; "canopen": a CiA 401 module
    node_id: int = 1  # CANopen node id (backend "canopen")
    load_cell_n_per_mv_v: float = _IO.load_cell_n_per_mv_v  # N per mV/V (sign = polarity)
    load_cell_offset_n: float = _IO.load_cell_offset_n
    lvdt_m_per_v: float = _IO.lvdt_m_per_v  # m per V of conditioner output (sign too)
    lvdt_offset_m: float = _IO.lvdt_offset_m
    valve_full_scale_v: float = _IO.valve_full_scale_v  # amplifier input at 100 % [V]

    RULES = {**CanDeviceConfig.RULES, "backend": backend_names("load_servo"),
             "node_id": Range(1, 127, integer=True),
             "load_cell_n_per_mv_v": Range(-1e6, 1e6, unit="N/(mV/V)"),
             "load_cell_offset_n": Range(-1e5, 1e5, unit="N"),
             "lvdt_m_per_v": Range(-10.0, 10.0, unit="m/V"),
             "lvdt_offset_m": Range(-10.0, 10.0, unit="m"),
             "valve_full_scale_v": Range(0.1, 10.0, unit="V")}

    def io_config(self, channel: str | None = None) -> LoadIoConfig:
        """The driver's configuration (on ``channel`` instead of the configured one: the
        simulated bench gives each bench its own virtual channel)."""
        return LoadIoConfig(
            backend=self.backend, can=CanConfig(self.interface, channel or self.channel,
                                           self.bitrate),
            node_id=self.node_id, load_cell_n_per_mv_v=self.load_cell_n_per_mv_v,
            load_cell_offset_n=self.load_cell_offset_n, lvdt_m_per_v=self.lvdt_m_per_v,
            lvdt_offset_m=self.lvdt_offset_m, valve_full_scale_v=self.valve_full_scale_v,
            feedback_timeout=self.feedback_timeout)


SEED_RANGE = Range(0, 999_999, integer=True)  # the noise seed; ample for any sweep


@dataclass(frozen=True)
class SimulationConfig:
    fidelity: str = "switching"  # plant fidelity of the simulated world
    params: str = ""  # plant parameter file ("" = the shipped sim_targets/ema/params.toml)
    # Sensor noise of the simulated peers (sim_targets/sensors.py PRESETS, docs/synth.md):
    # "none" (ideal sensors), "default", "high"; drawn from ``seed``, so a run repeats.
    noise: str = "none"
    seed: int = 0

    RULES = {"fidelity": ("switching", "averaged"), "params": str, "noise": str,
             "seed": SEED_RANGE}


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = 1000.0  # bench loop rate; in simulation the world ticks at 1 / rate
    overrun_limit: int = 10  # consecutive overruns that abort a real-time run
    # Real time only: SCHED_FIFO priority of the loop's thread (1..99; 0 = the normal
    # scheduler). A bench PC runs its loop so; it needs the right (root, CAP_SYS_NICE).
    rt_priority: int = 0
    # Real time only: how long before each deadline the loop busy-waits instead of
    # sleeping [us]; a period or more (the default is the 1 kHz period) never sleeps.
    # Spinning keeps the loop's core awake and its caches warm: on a 2-core VM, sleeping
    # all but 200 us of each 1 ms period cost 2.5-4x the missed deadlines (hil bench
    # realtime --spin-us). A bench PC gives its loop a core; lower it to share the core.
    spin_us: float = 1000.0

    RULES = {"rate_hz": Range(10.0, 10_000.0, unit="Hz"),
             "overrun_limit": Range(1, 100_000, integer=True),
             "rt_priority": Range(0, 99, integer=True),
             "spin_us": Range(0.0, 1_000_000.0, unit="us")}


@dataclass(frozen=True)
class BenchConfig:
    supply: SupplyConfig = field(default_factory=SupplyConfig)
    acu: CanDeviceConfig = field(default_factory=lambda: CanDeviceConfig(channel="hil-acu"))
    load_servo: LoadServoConfig = field(
        default_factory=lambda: LoadServoConfig(channel="hil-load-io"))
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    force_control: ForceControlConfig = field(default_factory=ForceControlConfig)
    # [interlocks.<name>]: the bench's settings of the declared interlocks
    # (hil.plans.safety.INTERLOCKS; unnamed ones keep their defaults)
    interlocks: tuple[InterlockSetting, ...] = ()
    source: str = "the built-in all-simulation bench"  # no file: what messages call it

    @property
    def simulated(self) -> bool:
        """True when every device is simulated (then one SimWorld stands behind them)."""
        return self.supply.simulated and self.acu.simulated and self.load_servo.simulated

    def as_dict(self) -> dict[str, Any]:
        """Plain data for log metadata."""
        out: dict[str, Any] = {"source": self.source}
        for sec in SECTIONS:
            obj = getattr(self, sec)
            out[sec] = {f.name: getattr(obj, f.name) for f in fields(obj)}
        out["interlocks"] = {s.name: {"action": s.action, "priority": s.priority,
                                      "enabled": s.enabled, **s.thresholds}
                             for s in self.interlocks}
        return out


def _check(path: str, sec: str, key: str, value: Any, rule: Rule) -> Any:
    where = f"{path}: [{sec}].{key}"
    if rule is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {type_name(value)} "
                              f"{quoted(value)}")
        if not value.isprintable():  # addresses, channels, library and file names
            raise ConfigError(f"{where} = {quoted(value)} holds a control character; "
                              "names and paths here are printable text")
        return value
    if isinstance(rule, tuple) and rule and isinstance(rule[0], str):
        if value not in rule:
            raise ConfigError(f"{where} = {quoted(value)} is not allowed; choose one of "
                              f"{', '.join(map(repr, rule))}")
        return value
    return check_number(value, rule, where=where, key=key, error=ConfigError)


def _section(path: str, sec: str, table: Any, default: Any) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: [{sec}] must be a table, got {type_name(table)} "
                          f"{quoted(table)}")
    rules = type(default).RULES
    changes = {}
    for key, value in table.items():
        old = RENAMED.get((sec, key, value if isinstance(value, str) else None)) or RENAMED.get(
            (sec, key, None))
        if old is not None:
            raise ConfigError(f"{path}: [{sec}].{key} = {quoted(value)}: {old}")
        if key not in rules:
            raise ConfigError(f"{path}: unknown key [{sec}].{key_text(key)}; known keys: "
                              f"{', '.join(rules)}")
        changes[key] = _check(path, sec, key, value, rules[key])
    return replace(default, **changes)


def load_bench(path: str | Path | None) -> BenchConfig:
    """Read and validate a bench file; ``None`` gives the all-simulation default."""
    base = BenchConfig()
    if path is None:
        return base
    p = str(path)
    try:
        doc = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{p}: bench configuration file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read the bench configuration: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    other = wrong_kind(p, doc, "bench")
    if other is not None:
        raise ConfigError(other)
    sections = {sec: getattr(base, sec) for sec in SECTIONS}
    out: dict[str, Any] = {}
    for sec, table in doc.items():
        if sec == "interlocks":
            out[sec] = parse_interlocks(p, table, ConfigError, allow_disable=True)
            continue
        if sec not in sections:
            raise ConfigError(f"{p}: unknown section [{key_text(sec)}]; known sections: "
                              f"{', '.join(sections)}, interlocks")
        out[sec] = _section(p, sec, table, sections[sec])
    cfg = replace(base, **out, source=p)
    cross_check(cfg)
    return cfg


def with_fidelity(cfg: BenchConfig, fidelity: str) -> BenchConfig:
    """``cfg`` at another plant fidelity (``hil run --fidelity``), checked again: the loop
    period must be whole plant steps at that fidelity's step too."""
    if fidelity not in SimulationConfig.RULES["fidelity"]:
        raise ConfigError(f"--fidelity {fidelity!r}: choose one of "
                          f"{', '.join(SimulationConfig.RULES['fidelity'])}")
    out = replace(cfg, simulation=replace(cfg.simulation, fidelity=fidelity))
    cross_check(out, f"{cfg.source} with --fidelity {fidelity}")
    return out


def cross_check(cfg: BenchConfig, p: str | None = None) -> None:
    """What single keys cannot say: relations between keys, addresses, files. ``p`` names
    the configuration in messages (default: its source)."""
    p = cfg.source if p is None else p
    s = cfg.supply
    if s.v_min >= s.v_max:
        raise ConfigError(f"{p}: [supply].v_min ({s.v_min:g} V) must be below v_max "
                          f"({s.v_max:g} V)")
    if s.simulated and s.ov_level <= s.v_max:
        raise ConfigError(f"{p}: [supply].ov_level ({s.ov_level:g} V) must exceed v_max "
                          f"({s.v_max:g} V), or the simulated unit trips on an allowed "
                          "setpoint")
    try:
        rname.parse_resource_name(s.address)
    except rname.InvalidResourceName as exc:
        raise ConfigError(f"{p}: [supply].address {s.address!r} is not a VISA resource "
                          f"name ({exc}); e.g. 'GPIB0::5::INSTR'") from None
    try:
        cfg.load_servo.io_config()
    except ValueError as exc:
        raise ConfigError(f"{p}: [load_servo]: {exc}") from None
    # The parameters give the force demand's kinematics on every bench, real or not.
    from sim_targets.ema import ParameterError, load

    if cfg.simulated:
        from sim_targets.sensors import PRESETS

        if cfg.simulation.noise not in PRESETS:
            raise ConfigError(f"{p}: [simulation].noise = {cfg.simulation.noise!r} is not "
                              f"allowed; choose one of {', '.join(map(repr, PRESETS))}")

    try:
        prm = load(cfg.simulation.params or None)
    except ParameterError as exc:
        raise ConfigError(f"{p}: [simulation].params: {exc}") from None
    if cfg.simulated:
        step = prm["simulation", f"{cfg.simulation.fidelity}_step"]
        n = 1.0 / cfg.loop.rate_hz / step
        # The same test, to the same tolerance, as the simulated world applies when the
        # bench opens (sim_targets/world.py SimWorld): a rate this check passes opens.
        if n < 1 or abs(n - round(n)) > 1e-9 * n:
            periods = [1.0 / (k * step) for k in sorted({math.floor(n), math.ceil(n)})
                       if k >= 1 and 10.0 <= 1.0 / (k * step) <= 10_000.0]
            near = " or ".join(f"{r:.9g} Hz" for r in periods)
            raise ConfigError(f"{p}: [loop].rate_hz = {cfg.loop.rate_hz:g} Hz: in simulation "
                              f"the loop period must be a whole number of "
                              f"{cfg.simulation.fidelity} plant steps ({step:g} s), and "
                              f"1 / {cfg.loop.rate_hz:g} Hz is {n:.9g} steps"
                              + (f"; the nearest rates that are whole steps: {near}"
                                 if near else ""))
    sims = {"supply": cfg.supply.simulated, "acu": cfg.acu.simulated,
            "load_servo": cfg.load_servo.simulated}
    if len(set(sims.values())) > 1:
        # The key that makes each device real or simulated, with its value.
        deciding = {"supply": f"[supply].visa_library = {cfg.supply.visa_library!r}",
                    "acu": f"[acu].interface = {cfg.acu.interface!r}",
                    "load_servo": f"[load_servo].interface = {cfg.load_servo.interface!r}"}
        real = [deciding[k] for k, v in sims.items() if not v]
        sim = [deciding[k] for k, v in sims.items() if v]
        raise ConfigError(f"{p}: mixed bench: {', '.join(real)} (real) but {', '.join(sim)} "
                          "(simulated); the simulated devices share one simulated world and "
                          "cannot be coupled to real hardware. Configure all devices real "
                          f"or all simulated (visa_library = {SIM_VISA!r} and interface = "
                          f"{SIM_CAN_INTERFACES[0]!r} or {SIM_CAN_INTERFACES[1]!r} "
                          "simulate).")
    if cfg.simulated and cfg.acu.channel == cfg.load_servo.channel:
        # Two sim peers on one virtual channel would each see the other's frames.
        raise ConfigError(f"{p}: [acu].channel and [load_servo].channel must differ in "
                          "simulation")
