"""The CiA 401 CANopen backend of the load-servo I/O: the EDS, the driver frame by frame,
the simulated module end to end.

Same style as tests/test_load_servo_io.py: each driver call paired with the exact frames
on a virtual bus, each injected frame with what the driver makes of it; the peer with a
fake LoadServoPort, in simulated time.
"""

from __future__ import annotations

import can
import canopen
import pytest
from can_fakes import TICK, Clock, FakeServo, Wire
from canopen.objectdictionary import ODArray, datatypes, import_od

from drivers.can_bus import CanConfig
from drivers.load_servo import BACKENDS, IoStatus, LoadIoConfig, LoadIoTimeout, LoadServoIO
from drivers.load_servo_canopen import EDS_PATH, Cia401Module, load_eds
from sim_targets.canopen_io_peer import OPERATIONAL, PRE_OPERATIONAL, STOPPED, SimCia401Io

V_LSB = 10.0 / 32767  # AO1 and AI2: +-32767 = +-10 V


def config(channel, **kw):
    return LoadIoConfig(backend="canopen", can=CanConfig(channel=channel), **kw)


def open_io(cfg, clock):
    """LoadServoIO on the registered "canopen" opener, and the backend it opened (to see
    its counters)."""
    module = BACKENDS["canopen"](cfg)
    return LoadServoIO(cfg, clock=clock, backend=module), module


@pytest.fixture
def link(channel):
    clock, wire = Clock(), Wire(channel)
    io, module = open_io(config(channel), clock)
    wire.sent()  # the opening frames: see test_open_starts_the_node_with_safe_outputs...
    yield io, wire, clock, module
    io.close()
    wire.bus.shutdown()


# --- the EDS ----------------------------------------------------------------------------


def test_eds_objects_and_pdo_mappings():
    od = import_od(str(EDS_PATH), 5)
    assert od[0x1000].default == 0x000E0191  # CiA 401 with DO, AI and AO, no DI
    assert od[0x1017].default == 100  # heartbeat [ms]
    assert [od[0x1018][s].name for s in (1, 2, 3, 4)] == [
        "Vendor-ID", "Product code", "Revision number", "Serial number"]
    assert [od[0x1400][s].default for s in (1, 2)] == [0x205, 255]
    assert [od[0x1800][s].default for s in (1, 2, 5)] == [0x185, 255, 1]  # 1 ms event timer
    assert od[0x6423].default == 0  # no change-of-value TPDOs: the event timer alone
    channels = {(i, s): (od[i][s].data_type, od[i][s].access_type, od[i][s].pdo_mappable)
                for i in (0x6200, 0x6401, 0x6411) for s in od[i] if s}
    assert channels == {(0x6200, 1): (datatypes.UNSIGNED8, "rww", True),
                        (0x6401, 1): (datatypes.INTEGER16, "ro", True),
                        (0x6401, 2): (datatypes.INTEGER16, "ro", True),
                        (0x6411, 1): (datatypes.INTEGER16, "rww", True)}
    assert all(isinstance(od[i], ODArray) for i in (0x6200, 0x6401, 0x6411))
    # Fail-safe values: power-on and error value of DO1 = bypass open, AO1 error value 0 V.
    assert (od[0x6200][1].default, od[0x6206][1].default, od[0x6207][1].default) == (1, 0xFF, 1)
    assert (od[0x6443][1].default, od[0x6444][1].default) == (1, 0)

    # The mappings as the canopen library reads them.
    node = canopen.Network().add_node(5, od)
    node.rpdo.read(from_od=True)
    node.tpdo.read(from_od=True)
    layout = {m.cob_id: [(v.index, v.subindex, v.offset, v.length) for v in m.map]
              for m in (node.rpdo[1], node.tpdo[1])}
    assert layout == {0x205: [(0x6411, 1, 0, 16), (0x6200, 1, 16, 8)],
                      0x185: [(0x6401, 1, 0, 16), (0x6401, 2, 16, 16)]}
    assert len(node.rpdo.map) == len(node.tpdo.map) == 1


def test_node_id_and_object_dictionary_are_checked(channel):
    assert "canopen" in BACKENDS
    for bad in (0, 128):
        with pytest.raises(ValueError, match="node id must be in 1..127"):
            load_eds(bad)
        with pytest.raises(ValueError, match="node_id must be a CANopen node id in 1..127"):
            LoadIoConfig(backend="canopen", node_id=bad)
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        with pytest.raises(ValueError, match="no usable RPDO1/TPDO1"):
            Cia401Module(bus, 1, od=import_od(str(EDS_PATH)))  # COB-IDs left as $NODEID+
        od = load_eds(1)
        od[0x1A00][0].default = 1  # TPDO1 maps AI1 alone
        with pytest.raises(ValueError, match="TxPDO1_node1 does not map 0x6401:02 "
                                             r"\(it maps 0x6401:01\)"):
            Cia401Module(bus, 1, od=od)
    finally:
        bus.shutdown()


# --- the driver, frame by frame ---------------------------------------------------------


def test_open_starts_the_node_with_safe_outputs_and_close_stops_it(channel):
    wire = Wire(channel)
    io = LoadServoIO(config(channel, node_id=5), clock=Clock())
    try:
        # NMT pre-operational, NMT start (both to node 5), then RPDO1: 0 V, DO1 = bypass open
        assert wire.sent() == [(0x000, "80 05"), (0x000, "01 05"), (0x205, "00 00 01")]
        io.service()
        assert wire.sent() == [(0x205, "00 00 01")]  # a bench starts unloaded
    finally:
        io.close()
    # close(): the safe outputs at once, then back to pre-operational (error values, no TPDO)
    assert wire.sent() == [(0x205, "00 00 01"), (0x000, "80 05")]
    wire.bus.shutdown()


def test_valve_and_bypass_frame_by_frame(link):
    io, wire, clock, _ = link
    io.set_bypass(False)
    # RPDO1: bytes 0-1 AO1 code (+-32767 = +-10 V) little endian, byte 2 DO1..8 (bit 0 bypass)
    protocol = [
        (lambda: io.set_valve(0.25), []),  # sent by service(), not at once
        (io.service, [(0x201, "00 20 00")]),  # 2.5 V = code 8192
        (io.service, [(0x201, "00 20 00")]),  # every tick
        (lambda: io.set_valve(1.5), []),
        (io.service, [(0x201, "ff 7f 00")]),  # clamped: +32767 = +10 V
        (lambda: io.set_valve(-float("inf")), []),
        (io.service, [(0x201, "01 80 00")]),  # -32767 = -10 V
        (lambda: io.set_valve(-0.1), []),
        (lambda: io.set_bypass(True), []),
        (io.service, [(0x201, "33 f3 01")]),  # -1 V = code -3277, bypass open
        (io.safe, [(0x201, "00 00 01")]),  # unload at once
    ]
    for k, (call, frames) in enumerate(protocol):
        clock.t = k * TICK
        call()
        assert wire.sent() == frames, f"step {k}"


def test_tpdo1_is_calibrated(channel):
    clock, wire = Clock(), Wire(channel)
    io, module = open_io(config(channel, load_cell_offset_n=-12.0, lvdt_offset_m=0.01), clock)
    try:
        with pytest.raises(LoadIoTimeout, match="IO_AI never received"):
            io.read()
        clock.t = 0.010
        wire.inject(0x182, "ff 7f ff 7f")  # TPDO1 of node 2: not our module
        wire.inject(0x181, "a0 0f 00 20")  # AI1 4000 = 0.4000 mV/V, AI2 8192 (2.50008 V)
        io.service()
        clock.t = 0.013
        s = io.read()
        assert s.force_n == pytest.approx(5000.0 * 0.4 - 12.0)
        assert s.position_m == pytest.approx(0.03 * 8192 * V_LSB + 0.01)
        assert (s.t, s.age_s, s.status) == (0.010, pytest.approx(0.003), IoStatus(0))
        assert io.received("IO_AI") == 1
        wire.inject(0x181, "60 f0 00")  # short (3 of 4 bytes): dropped, counted
        wire.inject(0x181, "60 f0 00 e0")  # -4000 = -0.4 mV/V (compression), -8192
        io.service()
        s = io.read()
        assert s.force_n == pytest.approx(-5000.0 * 0.4 - 12.0)
        assert s.position_m == pytest.approx(-0.03 * 8192 * V_LSB + 0.01)
        assert (io.received("IO_AI"), module.rx_errors) == (2, 1)
    finally:
        io.close()
        wire.bus.shutdown()


def test_heartbeat_and_emcy_make_the_status(link):
    io, wire, clock, module = link
    wire.inject(0x181, "00 00 00 00")
    io.service()
    assert io.read().status == IoStatus(0)  # no heartbeat yet
    steps = [
        ((0x701, "7f"), IoStatus(0)),  # pre-operational: not running
        ((0x701, "05"), IoStatus.MODULE_OK),  # operational
        ((0x081, "00 50 01 00 00 00 00 00"), IoStatus(0)),  # EMCY 0x5000 device hardware
        ((0x701, "05"), IoStatus(0)),  # still active
        ((0x081, "00 00 00 00 00 00 00 00"), IoStatus.MODULE_OK),  # error reset
        ((0x181, "ff 7f 01 80"), IoStatus.MODULE_OK | IoStatus.AI0_OVERRANGE
         | IoStatus.AI1_OVERRANGE),  # both inputs at full scale
        ((0x701, ""), IoStatus.MODULE_OK | IoStatus.AI0_OVERRANGE
         | IoStatus.AI1_OVERRANGE),  # empty heartbeat: dropped
        ((0x181, "fe 7f 00 00"), IoStatus.MODULE_OK),
        ((0x701, "04"), IoStatus(0)),  # stopped
    ]
    for k, (frame, status) in enumerate(steps):
        clock.t = 0.01 * (k + 1)
        wire.inject(*frame)
        io.service()
        assert io.read().status == status, f"step {k}"
    assert module.last_emcy.code == 0x0000 and module.rx_errors == 1
    assert (io.received("IO_STATUS"), module.received["EMCY"]) == (4, 2)
    assert module.status()[0] == pytest.approx(0.09)  # the time of the last heartbeat


def test_silence_is_a_timeout_per_message(link):
    io, wire, clock, module = link
    assert module.timeouts_s == {"IO_AI": 0.05, "IO_STATUS": pytest.approx(0.3)}
    clock.t = 0.010
    wire.inject(0x701, "05")
    for k in range(400):  # TPDO1 every 1 ms, the heartbeat only once, at 10 ms
        clock.t = 0.010 + k * TICK
        wire.inject(0x181, "00 00 00 00")
        io.service()
        if clock.t < 0.3095:  # 3 heartbeat periods after the heartbeat, within a tick
            io.check_alive()
    with pytest.raises(LoadIoTimeout, match="IO_STATUS silent"):
        io.check_alive()
    clock.t += 0.051
    with pytest.raises(LoadIoTimeout, match=r"IO_AI silent for 51.0 ms \(limit 50.0 ms\)"):
        io.check_alive()


def test_a_module_booting_after_open_is_started_but_not_rebooted(link):
    io, wire, clock, module = link
    wire.inject(0x701, "00")  # boot-up: powered after the bench opened
    io.service()
    # started (NMT start + safe RPDO1), then this tick's RPDO1
    assert wire.sent() == [(0x000, "01 01"), (0x201, "00 00 01"), (0x201, "00 00 01")]
    wire.inject(0x701, "05")
    wire.inject(0x181, "00 00 00 00")
    io.service()
    assert io.read().status == IoStatus.MODULE_OK
    wire.sent()
    wire.inject(0x701, "00")  # a reboot in service: a fault, reported, not papered over
    io.service()
    assert wire.sent() == [(0x201, "00 00 01")]
    assert module.reboots == 2 and io.read().status == IoStatus(0)


# --- the module peer end to end ---------------------------------------------------------


def test_peer_frames_byte_by_byte(channel):
    port, wire = FakeServo(), Wire(channel)
    peer = SimCia401Io(can.Bus(interface="virtual", channel=channel), port)
    try:
        # power-on: outputs at their EDS values (0 V, bypass open), boot-up, pre-operational
        assert (port.valve, port.bypass, peer.state) == ([0.0], True, PRE_OPERATIONAL)
        assert wire.sent() == [(0x701, "00")]
        port.force_n, port.position_m = 2000.0, 0.075  # 0.4 mV/V, 2.5 V
        wire.inject(0x201, "ff 7f 00")  # RPDO1 before the start: ignored
        port.tick()
        assert wire.sent() == [(0x701, "7f")]  # heartbeat only: no TPDO before the start
        assert port.valve == [0.0] and port.bypass is True
        wire.inject(0x000, "01 01")
        wire.inject(0x201, "ff 7f 00")  # full scale, bypass closed
        port.tick()
        assert wire.sent() == [(0x181, "a0 0f 00 20")]
        assert port.valve == [0.0, 1.0] and port.bypass is False
        for _ in range(99):
            port.tick()
        frames = wire.sent()  # ticks at 2..100 ms: a TPDO1 each, the heartbeat at 100 ms
        assert len(frames) == 100 and frames[-2:] == [(0x181, "a0 0f 00 20"), (0x701, "05")]
        wire.inject(0x000, "02 00")  # stop, to all nodes: outputs to their error values
        wire.inject(0x201, "00 40 00")
        for _ in range(100):
            port.tick()
        assert (port.valve[-1], port.bypass, peer.state) == (0.0, True, STOPPED)
        assert wire.sent() == [(0x701, "04")]
        wire.inject(0x000, "81 02")  # reset of another node
        wire.inject(0x000, "81 01")  # reset node: boot-up, pre-operational
        port.tick()
        assert wire.sent() == [(0x701, "00")] and peer.state == PRE_OPERATIONAL
    finally:
        peer.close()
        wire.bus.shutdown()


def test_peer_drops_a_short_rpdo_with_an_emcy(channel):
    port, wire = FakeServo(), Wire(channel)
    peer = SimCia401Io(can.Bus(interface="virtual", channel=channel), port, node_id=3)
    try:
        wire.inject(0x000, "01 03")
        port.tick()
        wire.sent()
        wire.inject(0x203, "ff 7f")  # 2 of 3 bytes
        port.tick()
        # EMCY 0x8210 (PDO length error), error register generic + communication
        assert wire.sent() == [(0x083, "10 82 11 00 00 00 00 00"), (0x183, "00 00 aa 2a")]
        assert port.valve == [0.0] and peer.rx_errors == 1
        wire.inject(0x203, "00 20 01")
        port.tick()
        assert wire.sent() == [(0x083, "00 00 00 00 00 00 00 00"), (0x183, "00 00 aa 2a")]
        assert port.valve[-1] == pytest.approx(8192 * V_LSB / 10.0) and port.bypass is True
    finally:
        peer.close()
        wire.bus.shutdown()


class Sim:
    def __init__(self, channel, *, driver_first=False):
        self.port = FakeServo()
        self.channel = channel
        if driver_first:  # the bench opened before the module was powered
            self.io = self._open_driver()
            self.peer = self._open_peer()
        else:
            self.peer = self._open_peer()
            self.io = self._open_driver()
        self.io.set_bypass(False)  # loaded

    def _open_peer(self):
        return SimCia401Io(can.Bus(interface="virtual", channel=self.channel), self.port)

    def _open_driver(self):
        io, self.module = open_io(config(self.channel), lambda: self.port.t)
        return io

    def run(self, ticks):
        for _ in range(ticks):
            self.port.tick()
            self.io.service()


@pytest.fixture
def sim(channel):
    s = Sim(channel)
    yield s
    s.io.close()
    s.peer.close()


def test_valve_and_bypass_reach_the_port_quantised(sim):
    sim.io.set_valve(0.3)
    sim.run(2)
    code = round(3.0 / V_LSB)
    assert sim.port.valve[-1] == pytest.approx(code * V_LSB / 10.0, rel=1e-12)
    assert sim.port.valve[-1] != 0.3 and abs(sim.port.valve[-1] - 0.3) <= 0.5 * V_LSB / 10
    assert sim.port.bypass is False
    sim.io.set_bypass(True)
    sim.run(2)  # sent by this tick's service(), applied on the next tick
    assert sim.port.bypass is True


def test_inputs_are_quantised_and_arrive_every_millisecond(sim):
    sim.port.force_n, sim.port.position_m = 1234.56, 0.2
    sim.run(1)
    s = sim.io.read()
    assert s.force_n == pytest.approx(1234.5)  # 0.1 uV/V codes: 0.5 N steps
    lsb_m = 0.03 * V_LSB
    assert s.position_m == pytest.approx(round(0.2 / lsb_m) * lsb_m, rel=1e-12)
    assert 0.0 < abs(s.position_m - 0.2) <= 0.5 * lsb_m
    assert (s.t, s.age_s, s.status) == (sim.port.t, 0.0, IoStatus.MODULE_OK)
    sim.run(999)
    assert (sim.io.received("IO_AI"), sim.io.received("IO_STATUS")) == (1000, 10)
    sim.io.check_alive()


def test_overrange_reads_full_scale_and_is_flagged(sim):
    sim.port.force_n, sim.port.position_m = 20e3, 0.35  # 4 mV/V and 11.7 V: beyond both
    sim.run(1)
    s = sim.io.read()
    assert s.force_n == pytest.approx(3.2767 * 5000.0) and s.position_m == pytest.approx(0.3)
    assert s.status == IoStatus.MODULE_OK | IoStatus.AI0_OVERRANGE | IoStatus.AI1_OVERRANGE


def test_silent_peer_and_module_fault_are_detected(sim):
    sim.run(101)
    sim.peer.report_error(0x5000)  # device hardware
    sim.run(1)
    assert sim.io.read().status == IoStatus(0) and sim.module.last_emcy.code == 0x5000
    sim.peer.report_error(0)
    sim.run(1)
    assert sim.io.read().status == IoStatus.MODULE_OK
    sim.peer.silent = True
    sim.run(49)
    sim.io.check_alive()
    sim.run(2)
    with pytest.raises(LoadIoTimeout, match="IO_AI silent") as exc:
        sim.io.check_alive()
    assert 0.050 < exc.value.silent_s <= 0.051 + 1e-9
    sim.io.set_valve(-0.5)
    sim.run(2)  # a silent module still obeys
    assert sim.port.valve[-1] == pytest.approx(-0.5, abs=V_LSB)


def test_close_unloads_and_stops_the_module(sim):
    sim.io.set_valve(0.8)
    sim.run(5)
    assert sim.port.valve[-1] == pytest.approx(0.8, abs=V_LSB) and sim.port.bypass is False
    sim.io.close()
    sim.port.tick()
    assert (sim.port.valve[-1], sim.port.bypass, sim.peer.state) == (0.0, True, PRE_OPERATIONAL)


def test_a_module_powered_after_the_bench_comes_up(channel):
    s = Sim(channel, driver_first=True)
    try:
        assert s.peer.state == PRE_OPERATIONAL
        s.run(2)  # tick 1: the driver hears the boot-up and starts the node; tick 2: data
        assert s.peer.state == OPERATIONAL and s.module.reboots == 1
        assert s.io.received("IO_AI") == 1 and s.port.bypass is False  # the bench's command
        assert s.io.read().status == IoStatus(0)  # the last heartbeat said pre-operational
        s.run(100)  # the next one, at 101 ms, says operational
        assert s.io.read().status == IoStatus.MODULE_OK
    finally:
        s.io.close()
        s.peer.close()
