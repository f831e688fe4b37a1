"""The ACU's CAN interface in simulation: a peer on a python-can virtual bus.

Each simulated tick (a tick hook of the :class:`~sim_targets.ports.AcuPort`) it drains the
bench's frames, applies move requests to the port, runs the heartbeat watchdog and sends
the feedback frames whose ``GenMsgCycleTime`` is due in simulated time, encoded with the
same ``drivers/acu.dbc`` as the bench driver reads. Values beyond a signal's range are
sent clipped to it, as the ACU's firmware would.

ACU_POWER carries the DC bus current and voltage *averaged over the frame period* (the
ticks since the last ACU_POWER), as an integrating measurement of the ACU's DC-link shunt
and voltage ADC would: in extension the Grounded/CDM pulsing is phase-locked to the
100 Hz PI, so one 1 ms sample per 10 ms frame would be biased. The port's values are
already tick means, so the frame mean is exact.

Watchdog (the ACU's, not the bench's): with no BENCH_HEARTBEAT for longer than
``heartbeat_timeout`` the ACU refuses to move, stops a move in progress
(``ACU_CMD_STOP``) and latches ``fault_heartbeat_lost``. A cyclic repeat of the old request
must not restart the gear, so the fault clears only on a *changed* request (e.g. stop,
then move again) received while heartbeats are back. Before the first heartbeat the peer
counts from its own creation: the bench has one timeout to start its heartbeat.
"""

from __future__ import annotations

import can
from cantools.database import DecodeError
from cantools.database.can import Database, Message

from drivers.can_bus import Cyclic, cycle_s, load_dbc
from drivers.can_codec import FrameCodec

from .ports import (
    ACU_CMD_HOLD,
    ACU_CMD_MOVE_DOWN,
    ACU_CMD_MOVE_UP,
    ACU_CMD_STOP,
    ACU_MODE_DOWN,
    ACU_MODE_HALTED,
    ACU_MODE_MOVE_DOWN,
    ACU_MODE_MOVE_UP,
    ACU_MODE_UP,
    AcuFeedback,
    AcuPort,
)

_MOVING = (ACU_MODE_MOVE_UP, ACU_MODE_MOVE_DOWN)
_AT_END = (ACU_MODE_UP, ACU_MODE_DOWN)
_BRAKED = (ACU_MODE_UP, ACU_MODE_DOWN, ACU_MODE_HALTED)
_MOVES = (ACU_CMD_MOVE_DOWN, ACU_CMD_MOVE_UP)
_CMDS = (ACU_CMD_HOLD, ACU_CMD_MOVE_DOWN, ACU_CMD_MOVE_UP, ACU_CMD_STOP)


class SimAcu:
    """ACU peer: ``port`` is the simulated firmware and power stage.

    ``heartbeat_timeout`` [s]: see the module docstring. ``overcurrent_a`` [A]: peak phase
    current above which ``fault_overcurrent`` is reported, ``undervoltage_v`` [V]: DC bus
    voltage below which ``fault_undervoltage`` is (both assumed trip levels, not from the
    paper: above the ~35 A peak the motor draws retracting at Nz 3.5, below the 14 V bus
    of the plan's low-voltage cases). The ACU only reports these two; acting on them is the
    plant's business.

    ``silent = True`` turns the transmitter off (frames are still received and acted on),
    so that a test can prove the bench notices a mute ACU.
    """

    def __init__(self, bus: can.BusABC, port: AcuPort, *, db: Database | None = None,
                 heartbeat_timeout: float = 0.5, overcurrent_a: float = 40.0,
                 undervoltage_v: float = 10.0):
        self._bus = bus
        self._port = port
        db = db if db is not None else load_dbc("acu.dbc")
        self.heartbeat_timeout = heartbeat_timeout
        self.overcurrent_a = overcurrent_a
        self.undervoltage_v = undervoltage_v
        self.silent = False
        self.closed = False

        self._cmd = db.get_message_by_name("BENCH_ACU_CMD")
        self._hb = db.get_message_by_name("BENCH_HEARTBEAT")
        self._rx_codecs = {m.frame_id: FrameCodec(m) for m in (self._cmd, self._hb)}
        # (codec, schedule, the frame's values from the feedback) per transmitted frame
        tx = (("ACU_MOTION", self._motion), ("ACU_CURRENTS", self._currents),
              ("ACU_POWER", self._power), ("ACU_STATUS", self._status_values))
        self._tx = [(FrameCodec(m), Cyclic(cycle_s(m)), values)
                    for m, values in ((db.get_message_by_name(n), v) for n, v in tx)]

        self._last_hb_t = port.t
        self.heartbeat_fault = False
        self._last_mode: int | None = None  # last received mode request
        self._rx_counter: dict[int, int] = {}  # last rolling counter per frame ID
        self._overcurrent = False  # seen on any tick since the last ACU_STATUS
        self._undervoltage = False
        self._status_counter = 0
        self.rx_errors = 0  # our IDs that did not decode, or a mode the 3-bit field can
        # carry but the firmware does not know (4..7)
        self.rx_sequence_errors = 0  # rolling counter not +1: a frame lost or repeated
        self._power_sum = [0.0, 0.0, 0]  # idc [A], vdc [V] summed over the ticks, ticks
        port.add_tick_hook(self.service)

    def service(self, t: float) -> None:
        """One tick at simulated time ``t`` [s]."""
        if self.closed:
            return
        fb = self._port.feedback()
        while (frame := self._bus.recv(timeout=0)) is not None:
            self._receive(frame, t)
        if (not self.heartbeat_fault and self._heartbeat_stale(t) and fb.acu_mode in _MOVING):
            self._trip()
        i_a, i_b, i_c = fb.phase_current_a
        self._overcurrent |= max(abs(i_a), abs(i_b), abs(i_c)) > self.overcurrent_a
        self._undervoltage |= fb.vdc_v < self.undervoltage_v
        acc = self._power_sum
        acc[0] += fb.idc_a
        acc[1] += fb.vdc_v
        acc[2] += 1
        for codec, cyc, values in self._tx:
            if cyc.due(t) and not self.silent:
                self._bus.send(can.Message(arbitration_id=codec.frame_id, is_extended_id=False,
                                           data=codec.encode_saturated(values(fb))))

    def close(self) -> None:
        """Leave the bus. Later ticks do nothing: a port cannot remove a tick hook."""
        self.closed = True
        self._bus.shutdown()

    def _heartbeat_stale(self, t: float) -> bool:
        return t - self._last_hb_t > self.heartbeat_timeout

    def _trip(self) -> None:
        self.heartbeat_fault = True
        self._port.command(ACU_CMD_STOP, 0.0)

    def _receive(self, frame: can.Message, t: float) -> None:
        if frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id:
            return
        if frame.arbitration_id not in (self._cmd.frame_id, self._hb.frame_id):
            return
        msg = self._cmd if frame.arbitration_id == self._cmd.frame_id else self._hb
        try:
            values = self._rx_codecs[msg.frame_id].decode(frame.data, decode_choices=False)
        except DecodeError:
            self.rx_errors += 1
            return
        self._check_counter(msg, values["counter"])
        if msg is self._hb:
            self._last_hb_t = t
            return
        mode, limit = int(values["mode"]), float(values["speed_limit"])
        if mode not in _CMDS:
            self.rx_errors += 1
            return
        changed, self._last_mode = mode != self._last_mode, mode
        stale = self._heartbeat_stale(t)
        if self.heartbeat_fault:
            if stale or not changed:
                return  # latched: the old request repeated is not an acknowledgement
            self.heartbeat_fault = False
        if stale and mode in _MOVES:
            self._trip()  # no move without a live bench
            return
        self._port.command(mode, limit)

    def _check_counter(self, msg: Message, counter: int) -> None:
        modulo = 1 << msg.get_signal_by_name("counter").length
        last = self._rx_counter.get(msg.frame_id)
        if last is not None and counter != (last + 1) % modulo:
            self.rx_sequence_errors += 1
        self._rx_counter[msg.frame_id] = counter

    # --- the transmitted frames' values ----------------------------------------------

    @staticmethod
    def _motion(fb: AcuFeedback) -> dict[str, float]:
        return {"rod_position": fb.position_m * 1e3, "motor_speed": fb.speed_rpm,
                "acu_mode": fb.acu_mode, "drive_mode": fb.drive_mode}

    @staticmethod
    def _currents(fb: AcuFeedback) -> dict[str, float]:
        i_a, i_b, i_c = fb.phase_current_a
        return {"i_a": i_a, "i_b": i_b, "i_c": i_c, "i_rms": fb.phase_current_arms}

    def _power(self, fb: AcuFeedback) -> dict[str, float]:
        idc, vdc, n = self._power_sum
        self._power_sum = [0.0, 0.0, 0]
        return {"vdc": vdc / n, "idc": idc / n, "v_dem": fb.v_dem_v,
                "speed_demand": fb.speed_demand_rpm}

    def _status_values(self, fb: AcuFeedback) -> dict[str, float]:
        """ACU_STATUS: the flags latched since the last one, which this frame clears."""
        values = {
            "brake_engaged": fb.acu_mode in _BRAKED,
            "end_of_stroke": fb.acu_mode in _AT_END,
            "moving": fb.acu_mode in _MOVING,
            "fault_heartbeat_lost": self.heartbeat_fault,
            "fault_overcurrent": self._overcurrent,
            "fault_undervoltage": self._undervoltage,
            "counter": self._status_counter,
        }
        self._status_counter = (self._status_counter + 1) % 16
        self._overcurrent = self._undervoltage = False
        return values
