"""Electrical I/O of the hydraulic load servo: servo-valve command out, load cell and LVDT in.

One API, :class:`LoadServoIO`, over backends chosen by :class:`LoadIoConfig` (like
python-can's interface table, see :data:`BACKENDS`):

* ``io-dbc``: our own CAN analog I/O node (1 AO, 1 DO, 2 AI; frames of
  ``drivers/load_io.dbc``) through python-can: socketcan, pcan, kvaser... by
  ``LoadIoConfig.can`` alone. On a python-can ``virtual`` channel
  :class:`sim_targets.load_io_peer.SimLoadIo` answers for the module.
* ``canopen``: a standard CiA 401 CANopen I/O module (``drivers/cia401_io.eds``, node
  ``LoadIoConfig.node_id``) through the ``canopen`` library, on the bus ``LoadIoConfig.can``
  names: :class:`drivers.load_servo_canopen.Cia401Module`. This is what a bench buys off
  the shelf. On a ``virtual`` channel :class:`sim_targets.canopen_io_peer.SimCia401Io`
  answers for the module.

Calibration lives here, not in the module: a backend hands up mV/V and volts; the driver
turns them into newtons and metres with the config's gains and offsets. The valve
command is normalised (-1..1 of rated spool travel, + extends the load cylinder).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntFlag
from typing import Protocol

import can
from cantools.database import DecodeError
from cantools.database.can import Database

from .can_bus import CanConfig, LinkTimeout, cycle_s, load_dbc, open_bus
from .can_codec import FrameCodec


class IoStatus(IntFlag):
    """Bits of IO_STATUS; the member names are the DBC's signal names, upper-cased."""

    MODULE_OK = 0x01
    AO_SATURATED = 0x02
    AI0_OVERRANGE = 0x04
    AI1_OVERRANGE = 0x08
    BYPASS_OPEN = 0x10


@dataclass(frozen=True)
class LoadIoConfig:
    """Backend, bus and calibration of the load-servo I/O (the names of the bench file's
    ``[load_servo]`` keys). Defaults: a 10 kN, 2 mV/V load cell (5000 N per mV/V), an
    LVDT conditioner of 30 mm/V reading 0 V at the EMA's retracted position (the
    0..234 mm stroke is 0..7.8 V), and a valve amplifier taking +-10 V for rated travel.
    """

    backend: str = "io-dbc"
    can: CanConfig = field(default_factory=lambda: CanConfig(channel="hil-load-io"))
    load_cell_n_per_mv_v: float = 5000.0  # [N per mV/V of bridge output]
    load_cell_offset_n: float = 0.0  # force read at 0 mV/V [N]
    lvdt_m_per_v: float = 0.03  # [m per V of conditioner output]
    lvdt_offset_m: float = 0.0  # position read at 0 V [m]
    valve_full_scale_v: float = 10.0  # AO volts for a valve command of 1 [V]
    feedback_timeout: float = 0.05  # longest silence of IO_AI that is not a loss [s]
    node_id: int = 1  # CANopen node id of the module (backend "canopen"), 1..127

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"load-servo I/O backend {self.backend!r} unknown; "
                             f"choose one of {', '.join(sorted(BACKENDS))}")
        for name in ("load_cell_n_per_mv_v", "lvdt_m_per_v"):
            gain = getattr(self, name)
            if not math.isfinite(gain) or gain == 0.0:
                raise ValueError(f"{name} must be finite and non-zero, got {gain!r}")
        if not 0.0 < self.valve_full_scale_v <= 10.0:
            raise ValueError(f"valve_full_scale_v must be in (0, 10] V (the AO's full "
                             f"scale), got {self.valve_full_scale_v!r}")
        if not self.feedback_timeout > 0.0:
            raise ValueError(f"feedback_timeout must be > 0 s, got {self.feedback_timeout!r}")
        if not (isinstance(self.node_id, int) and 1 <= self.node_id <= 127):
            raise ValueError(f"node_id must be a CANopen node id in 1..127, "
                             f"got {self.node_id!r}")


class LoadIoTimeout(LinkTimeout):
    """A message of the I/O module has not arrived for longer than its timeout."""

    link = "load-servo I/O"


@dataclass(slots=True)
class LoadSample:
    """The load servo's inputs, calibrated. Not frozen: made every tick, and a frozen
    dataclass costs ~3 us to make; never changed once made."""

    t: float  # reception of the latest IO_AI on the driver's clock [s]
    force_n: float  # load-cell force [N], + tensile on the EMA rod
    position_m: float  # LVDT position [m] on the EMA's axis
    valve_cmd: float  # the valve command in force, after clamping (-1..1)
    age_s: float  # time since that IO_AI arrived [s]
    valve_saturated: bool  # the last set_valve() was clamped
    status: IoStatus  # latest IO_STATUS (0 before the first)
    # Chamber A and B pressures [Pa], None when the backend has no such inputs (or none
    # arrived yet); the e-stop chain is open (None: no such input).
    pressures_pa: tuple[float, float] | None = None
    estop_open: bool | None = None


@dataclass(slots=True)
class AiReading:
    """What a backend hands up: module units, reception time on the driver's clock."""

    t: float
    load_cell_mv_v: float
    lvdt_v: float
    pressures_bar: tuple[float, float] | None = None  # chambers A, B (IO_AI2) [bar]
    estop_open: bool | None = None  # DI0 (IO_AI2)


class LoadIoBackend(Protocol):
    """A way to reach the I/O module. ``poll`` must not block."""

    timeouts_s: dict[str, float]  # per input message
    received: dict[str, int]  # frames of each input message since opening

    def write_valve_volts(self, volts: float, bypass: bool = False,
                          inhibit: bool = False) -> None: ...
    def poll(self, now: float) -> None: ...
    def ai(self) -> AiReading | None: ...
    def status(self) -> tuple[float, IoStatus] | None: ...
    def close(self) -> None: ...


class CanIoModule:
    """The CAN analog I/O node of ``load_io.dbc`` on an open python-can bus."""

    def __init__(self, bus: can.BusABC, db: Database | None = None, *,
                 feedback_timeout: float = 0.05):
        self._bus = bus
        db = db if db is not None else load_dbc("load_io.dbc")
        self._ao = db.get_message_by_name("BENCH_IO_AO")
        self._ai_msg = db.get_message_by_name("IO_AI")
        self._st_msg = db.get_message_by_name("IO_STATUS")
        self._ai2_msg = db.get_message_by_name("IO_AI2")
        self._ai2_codec = FrameCodec(self._ai2_msg)
        self._ai2: tuple[tuple[float, float], bool] | None = None
        self._ao_codec = FrameCodec(self._ao)
        self._ai_codec, self._st_codec = FrameCodec(self._ai_msg), FrameCodec(self._st_msg)
        sig = self._ao.get_signal_by_name("ao0_valve")
        self.ao_range_v = (float(sig.minimum), float(sig.maximum))
        self.timeouts_s = {"IO_AI": feedback_timeout,
                           "IO_STATUS": max(feedback_timeout, 3.0 * cycle_s(self._st_msg))}
        self._counter = 0
        self._ai: AiReading | None = None
        self._status: tuple[float, IoStatus] | None = None
        self.received = {"IO_AI": 0, "IO_STATUS": 0}  # frames since opening
        self.rx_errors = 0

    def write_valve_volts(self, volts: float, bypass: bool = False,
                          inhibit: bool = False) -> None:
        lo, hi = self.ao_range_v
        data = self._ao_codec.encode({"ao0_valve": min(max(volts, lo), hi),  # in range
                                      "counter": self._counter, "do0_bypass": int(bypass),
                                      "do1_supply_inhibit": int(inhibit)})
        self._counter = (self._counter + 1) % 16
        self._bus.send(can.Message(arbitration_id=self._ao.frame_id, data=data,
                                   is_extended_id=False))

    def poll(self, now: float) -> None:
        while (frame := self._bus.recv(timeout=0)) is not None:
            if frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id:
                continue
            if frame.arbitration_id == self._ai2_msg.frame_id:
                try:
                    v = self._ai2_codec.decode(frame.data)
                except DecodeError:
                    self.rx_errors += 1
                    continue
                self._ai2 = ((v["ai2_p_a"], v["ai3_p_b"]), bool(v["di0_estop_open"]))
                continue
            if frame.arbitration_id not in (self._ai_msg.frame_id, self._st_msg.frame_id):
                continue  # another node's frame on a shared bus
            is_ai = frame.arbitration_id == self._ai_msg.frame_id
            try:
                v = (self._ai_codec if is_ai else self._st_codec).decode(frame.data)
            except DecodeError:
                self.rx_errors += 1
                continue
            self.received["IO_AI" if is_ai else "IO_STATUS"] += 1
            if is_ai:
                extra = self._ai2 or (None, None)
                self._ai = AiReading(now, v["ai0_load_cell"], v["ai1_lvdt"], *extra)
            else:
                flags = IoStatus(0)
                for flag in IoStatus:
                    if v[flag.name.lower()]:
                        flags |= flag
                self._status = (now, flags)

    def ai(self) -> AiReading | None:
        return self._ai

    def status(self) -> tuple[float, IoStatus] | None:
        return self._status

    def close(self) -> None:
        self._bus.shutdown()


def _open_io_dbc(cfg: LoadIoConfig) -> CanIoModule:
    return CanIoModule(open_bus(cfg.can), feedback_timeout=cfg.feedback_timeout)


def _open_canopen(cfg: LoadIoConfig) -> LoadIoBackend:
    # Imported here: the DBC backends need neither canopen nor the EDS.
    from .load_servo_canopen import Cia401Module

    bus = open_bus(cfg.can)
    try:
        return Cia401Module(bus, cfg.node_id, feedback_timeout=cfg.feedback_timeout)
    except BaseException:
        bus.shutdown()
        raise


# backend name -> opener; the bench picks one by LoadIoConfig.backend. The transport
# (LoadIoConfig.can: socketcan, pcan, virtual...) is python-can's choice, not ours.
BACKENDS: dict[str, Callable[[LoadIoConfig], LoadIoBackend]] = {
    "io-dbc": _open_io_dbc,
    "canopen": _open_canopen,
}


class LoadServoIO:
    """The load servo's I/O as the bench loop sees it. Call :meth:`service` once per tick:
    it polls the inputs and sends the valve command and the bypass output (every tick:
    the module's AO frame is cyclic at 1 ms).

    The bypass valve starts open: a bench comes up unloaded, and a run closes the bypass
    only once its force loop is in control (:meth:`set_bypass`)."""

    def __init__(self, cfg: LoadIoConfig | None = None, *,
                 clock: Callable[[], float] = time.monotonic,
                 backend: LoadIoBackend | None = None):
        self.cfg = cfg if cfg is not None else LoadIoConfig()
        self._clock = clock
        # ``backend`` is for a module already opened elsewhere (e.g. on a shared bus).
        self._io = backend if backend is not None else BACKENDS[self.cfg.backend](self.cfg)
        self._t0 = clock()
        self._cmd = 0.0
        self.valve_saturated = False
        self.bypass_open = True
        self.supply_inhibit = False  # DO to the supply's remote inhibit (RI)
        self._closed = False

    def set_valve(self, cmd: float) -> float:
        """Set the valve command (normalised, + extends the cylinder); sent by the next
        :meth:`service`. Beyond -1..1 it is clamped and ``valve_saturated`` set; NaN is
        refused (it has no safe nearest value). Returns the command in force."""
        if math.isnan(cmd):
            raise ValueError("valve command is NaN; expected a number in [-1, 1]")
        self._cmd = min(max(float(cmd), -1.0), 1.0)
        self.valve_saturated = self._cmd != cmd
        return self._cmd

    def set_bypass(self, open_: bool) -> None:
        """Open (unloaded) or close (the cylinder can push) the bypass valve; sent by the
        next :meth:`service`."""
        self.bypass_open = bool(open_)

    def inhibit_supply(self, on: bool = True) -> None:
        """Drive the supply's remote-inhibit input (RI) through the module's DO, sent at
        once: the output goes off by hardware, whatever the supply's GPIB side does."""
        self.supply_inhibit = bool(on)
        self._io.write_valve_volts(self._cmd * self.cfg.valve_full_scale_v,
                                   bypass=self.bypass_open, inhibit=self.supply_inhibit)

    def safe(self) -> None:
        """Unload: valve command 0 and bypass open, sent at once. With a closed-centre
        valve at 0 alone the cylinder would *hold* the rod, not release it."""
        self._cmd = 0.0
        self.valve_saturated = False
        self.bypass_open = True
        self._io.write_valve_volts(0.0, bypass=True, inhibit=self.supply_inhibit)

    def service(self) -> None:
        """Poll the inputs and send the valve command. Never blocks."""
        self.poll()
        self.send()

    def poll(self) -> None:
        """Take in what the module has sent (the read half of :meth:`service`)."""
        self._io.poll(self._clock())

    def send(self) -> None:
        """Send the valve command and bypass output now (the write half of
        :meth:`service`): a loop that computes its command after reading calls this
        last, so the command is not a tick old when it leaves."""
        self._io.write_valve_volts(self._cmd * self.cfg.valve_full_scale_v,
                                   bypass=self.bypass_open, inhibit=self.supply_inhibit)

    def read(self) -> LoadSample:
        """The latest inputs, calibrated; raises :class:`LoadIoTimeout` if IO_AI has
        never arrived (staleness: see ``age_s`` and :meth:`check_alive`)."""
        now = self._clock()
        ai = self._io.ai()
        if ai is None:
            raise LoadIoTimeout("IO_AI", now - self._t0, self._io.timeouts_s["IO_AI"],
                                never=True)
        st = self._io.status()
        cfg = self.cfg
        return LoadSample(
            t=ai.t,
            force_n=cfg.load_cell_n_per_mv_v * ai.load_cell_mv_v + cfg.load_cell_offset_n,
            position_m=cfg.lvdt_m_per_v * ai.lvdt_v + cfg.lvdt_offset_m,
            valve_cmd=self._cmd,
            age_s=now - ai.t,
            valve_saturated=self.valve_saturated,
            status=st[1] if st is not None else IoStatus(0),
            pressures_pa=((ai.pressures_bar[0] * 1e5, ai.pressures_bar[1] * 1e5)
                          if ai.pressures_bar is not None else None),
            estop_open=ai.estop_open,
        )

    def received(self, message: str) -> int:
        """How many ``message`` frames (IO_AI, IO_STATUS) have arrived since opening."""
        return self._io.received[message]

    def check_alive(self) -> None:
        """Raise :class:`LoadIoTimeout` for an input message silent longer than its
        timeout (counted from the driver's start if never received)."""
        now = self._clock()
        ai, st = self._io.ai(), self._io.status()
        for name, t in (("IO_AI", ai.t if ai else None), ("IO_STATUS", st[0] if st else None)):
            since = self._t0 if t is None else t
            if now - since > self._io.timeouts_s[name]:
                raise LoadIoTimeout(name, now - since, self._io.timeouts_s[name],
                                    never=t is None)

    def close(self) -> None:
        """Unload the servo (valve to 0), then release the backend. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self.safe()
        finally:
            self._io.close()
