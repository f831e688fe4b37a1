"""The ACU over CAN: move requests out, measurements in (frames of ``drivers/acu.dbc``).

The driver never blocks and never sleeps. The bench loop calls :meth:`AcuDriver.service`
once per tick: it drains what arrived, keeps the latest value of each feedback message
and sends the cyclic frames (BENCH_ACU_CMD every 20 ms, BENCH_HEARTBEAT every 100 ms)
when they are due on the driver's ``clock``. On the bench ``clock`` is
``time.monotonic``; in simulation it is the simulated time, so a run is deterministic.

Units: SI at the API (m, V, A, s) except motor speeds, which stay in rpm like the ACU's
own frames. Sign conventions are the paper's: the motor turns negative while extending.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum, IntFlag

import can
from cantools.database import DecodeError
from cantools.database.can import Database

from .can_bus import Cyclic, LinkTimeout, cycle_s, load_dbc
from .can_codec import FrameCodec


class AcuCmd(IntEnum):
    """Mode request of BENCH_ACU_CMD (the DBC's value table)."""

    HOLD = 0  # no new request: keep doing what you do
    MOVE_DOWN = 1  # extend (landing gear down)
    MOVE_UP = 2  # retract (landing gear up)
    STOP = 3  # bridge off and brake on where the rod is


class AcuMode(IntEnum):
    """ACU mode reported in ACU_MOTION."""

    UP = 0  # retracted and braked
    DOWN = 1  # extended and braked
    MOVE_UP = 2
    MOVE_DOWN = 3
    HALTED = 4  # braked mid-stroke after a stop


class DriveMode(IntEnum):
    """Power-stage mode reported in ACU_MOTION."""

    OFF = 0
    GROUNDED = 1
    CDM = 2


class AcuStatus(IntFlag):
    """Bits of ACU_STATUS; the member names are the DBC's signal names, upper-cased."""

    BRAKE_ENGAGED = 0x01
    END_OF_STROKE = 0x02
    MOVING = 0x04
    FAULT_HEARTBEAT_LOST = 0x08
    FAULT_OVERCURRENT = 0x10
    FAULT_UNDERVOLTAGE = 0x20


FEEDBACK_MESSAGES = ("ACU_MOTION", "ACU_CURRENTS", "ACU_POWER", "ACU_STATUS")
_CMDS = frozenset(c.value for c in AcuCmd)
# Value -> member: a dict lookup instead of an enum call, in the per-tick feedback().
_MODES = {m.value: m for m in AcuMode}
_DRIVES = {d.value: d for d in DriveMode}
_STATUS_FLAGS = tuple((flag.name.lower(), flag) for flag in AcuStatus)


class AcuFeedbackTimeout(LinkTimeout):
    """A feedback message of the ACU has not arrived for longer than its timeout."""

    link = "ACU feedback"


@dataclass(slots=True)
class AcuState:
    """The latest feedback. Values of a message never received are NaN (status: 0).
    Not frozen: made every tick, and a frozen dataclass costs ~3 us to make; never
    changed once made."""

    t: float  # reception of the latest ACU_MOTION on the driver's clock [s]
    position_m: float  # rod position x_a [m], 0 = retracted
    speed_rpm: float  # the ACU's measured motor speed [rpm], seed eq. 13: + extending
    acu_mode: AcuMode
    drive_mode: DriveMode
    phase_current_a: tuple[float, float, float]  # instantaneous i_a, i_b, i_c [A]
    phase_current_arms: float  # true-rms meter [A]
    vdc_v: float  # DC bus voltage [V]
    idc_a: float  # DC bus current into the bridge [A], negative regenerating
    v_dem_v: float  # PI output V_dem [V]
    speed_demand_rpm: float  # [rpm]
    status: AcuStatus
    age_s: dict[str, float]  # per feedback message: time since its reception [s], inf never


class AcuDriver:
    """Bench side of the ACU's CAN link.

    ``bus``: an open python-can bus (see :func:`drivers.can_bus.open_bus`); the driver
    owns it from now on and shuts it down in :meth:`close`. ``db``: the ACU database,
    ``drivers/acu.dbc`` by default. ``clock``: seconds, monotonic. ``feedback_timeout``:
    the longest silence of ACU_MOTION and ACU_CURRENTS (1 ms frames) that is not a loss
    [s]; the slower frames get three of their own periods if that is longer.
    ``rate_window``: the sliding window of :meth:`feedback_rate_hz` [s].
    """

    def __init__(self, bus: can.BusABC, *, db: Database | None = None,
                 clock: Callable[[], float] = time.monotonic, feedback_timeout: float = 0.05,
                 rate_window: float = 1.0):
        if not feedback_timeout > 0.0 or not rate_window > 0.0:
            raise ValueError(f"feedback_timeout and rate_window must be > 0 s, "
                             f"got {feedback_timeout} and {rate_window}")
        self._bus = bus
        self._db = db if db is not None else load_dbc("acu.dbc")
        self._clock = clock
        self.feedback_timeout = feedback_timeout
        self.rate_window = rate_window

        self._cmd_msg = self._db.get_message_by_name("BENCH_ACU_CMD")
        self._hb_msg = self._db.get_message_by_name("BENCH_HEARTBEAT")
        self._cmd_codec, self._hb_codec = FrameCodec(self._cmd_msg), FrameCodec(self._hb_msg)
        self._cmd_cycle = Cyclic(cycle_s(self._cmd_msg))
        self._hb_cycle = Cyclic(cycle_s(self._hb_msg))
        limit = self._cmd_msg.get_signal_by_name("speed_limit")
        self.speed_limit_max_rpm = float(limit.maximum)
        self._request = (AcuCmd.HOLD, 0)  # (mode, speed limit in the frame's 1 rpm steps)
        self._cmd_counter = 0
        self._hb_counter = 0

        feedback = [self._db.get_message_by_name(n) for n in FEEDBACK_MESSAGES]
        self._rx_msgs = {m.frame_id: FrameCodec(m) for m in feedback}
        self.timeouts_s = {m.name: max(feedback_timeout, 3.0 * cycle_s(m)) for m in feedback}
        self._t0 = clock()
        self._latest: dict[str, dict[str, float]] = {}  # decoded signals per message
        self._rx_t: dict[str, float] = {}
        self._rx_count = dict.fromkeys(FEEDBACK_MESSAGES, 0)
        self._rx_times = {n: deque() for n in FEEDBACK_MESSAGES}
        self.rx_errors = 0  # frames with our IDs that did not decode (length, enum range)
        self._rx_seq = 0  # frames decoded so far: the key of the feedback() cache
        self._cached: tuple[float, int, AcuState] | None = None
        self._status = AcuStatus(0)  # of the latest ACU_STATUS

    # --- commands -------------------------------------------------------------------

    def command(self, mode: int, speed_limit_rpm: float = 0.0) -> None:
        """Request ``mode`` (:class:`AcuCmd`) with a speed cap [rpm], 0 = none.

        A changed request goes out at once, and is then repeated every 20 ms by
        :meth:`service`; the same request again sends nothing extra."""
        if isinstance(mode, bool) or not isinstance(mode, int) or mode not in _CMDS:
            allowed = ", ".join(f"{c.value} {c.name.lower()}" for c in AcuCmd)
            raise ValueError(f"ACU command mode must be one of {allowed}; got {mode!r}")
        if not 0.0 <= speed_limit_rpm <= self.speed_limit_max_rpm:  # NaN fails too
            raise ValueError(f"speed_limit_rpm must be in [0, {self.speed_limit_max_rpm:g}] "
                             f"rpm (0 = no limit); got {speed_limit_rpm!r}")
        request = (AcuCmd(mode), round(speed_limit_rpm))
        if request != self._request:
            self._request = request
            self._send_command(self._clock())

    def stop(self) -> None:
        """Abort: send ``STOP`` now (bridge off, brake on), whatever was requested."""
        self._request = (AcuCmd.STOP, 0)
        self._send_command(self._clock())

    @property
    def request(self) -> tuple[AcuCmd, int]:
        """The request in force: (mode, speed limit [rpm])."""
        return self._request

    # --- the tick ---------------------------------------------------------------------

    def service(self) -> None:
        """Drain received frames and send the cyclic frames that are due. Never blocks."""
        now = self._clock()
        while (frame := self._bus.recv(timeout=0)) is not None:
            self._receive(frame, now)
        if self._hb_cycle.due(now):
            self._send(self._hb_codec, {"counter": self._hb_counter})
            self._hb_counter = (self._hb_counter + 1) % 256
        if self._cmd_cycle.due(now):
            self._send_command(now)

    # --- feedback -------------------------------------------------------------------

    def feedback(self) -> AcuState:
        """The latest feedback; raises :class:`AcuFeedbackTimeout` if ACU_MOTION has never
        arrived (staleness is :meth:`check_feedback`'s business: see ``age_s``)."""
        now = self._clock()
        if "ACU_MOTION" not in self._latest:
            raise AcuFeedbackTimeout("ACU_MOTION", now - self._t0,
                                     self.timeouts_s["ACU_MOTION"], never=True)
        # Several readers per bench tick: build the state once per new frame or instant.
        c = self._cached
        if c is not None and c[0] == now and c[1] == self._rx_seq:
            return c[2]
        nan = math.nan
        mo = self._latest["ACU_MOTION"]
        cu = self._latest.get("ACU_CURRENTS", {})
        pw = self._latest.get("ACU_POWER", {})
        state = AcuState(
            t=self._rx_t["ACU_MOTION"],
            position_m=mo["rod_position"] * 1e-3,
            speed_rpm=float(mo["motor_speed"]),
            acu_mode=_MODES[mo["acu_mode"]],  # range-checked on reception
            drive_mode=_DRIVES[mo["drive_mode"]],
            phase_current_a=(cu.get("i_a", nan), cu.get("i_b", nan), cu.get("i_c", nan)),
            phase_current_arms=cu.get("i_rms", nan),
            vdc_v=pw.get("vdc", nan),
            idc_a=pw.get("idc", nan),
            v_dem_v=pw.get("v_dem", nan),
            speed_demand_rpm=float(pw.get("speed_demand", nan)),
            status=self._status,
            age_s=self.ages_s(now),
        )
        self._cached = (now, self._rx_seq, state)
        return state

    def ages_s(self, now: float | None = None) -> dict[str, float]:
        """Time since each feedback message was last received [s]; inf if never."""
        now = self._clock() if now is None else now
        return {n: now - self._rx_t[n] if n in self._rx_t else math.inf
                for n in FEEDBACK_MESSAGES}

    def check_feedback(self) -> None:
        """Raise :class:`AcuFeedbackTimeout` for the first feedback message that has been
        silent longer than its timeout (a message never received counts from the
        driver's start, so the ACU has one timeout to begin talking)."""
        now = self._clock()
        for name in FEEDBACK_MESSAGES:
            since = self._rx_t.get(name, self._t0)
            if now - since > self.timeouts_s[name]:
                raise AcuFeedbackTimeout(name, now - since, self.timeouts_s[name],
                                         never=name not in self._rx_t)

    def alive(self, message: str = "ACU_MOTION") -> bool:
        """Has ``message`` arrived within its timeout?"""
        t = self._rx_t.get(message)
        return t is not None and self._clock() - t <= self.timeouts_s[message]

    def received(self, message: str) -> int:
        """How many ``message`` frames have arrived since the driver started."""
        return self._rx_count[message]

    def feedback_rate_hz(self, message: str = "ACU_MOTION") -> float:
        """Reception rate of ``message`` over the last ``rate_window`` [Hz] (over the time
        since the driver started, while that is shorter)."""
        now = self._clock()
        times = self._rx_times[message]
        while times and times[0] <= now - self.rate_window:
            times.popleft()
        span = min(self.rate_window, now - self._t0)
        return len(times) / span if span > 0.0 else 0.0

    def wait_for(self, message: str, timeout_s: float, *, step: Callable[[], None]) -> float:
        """Service the link until a *new* ``message`` frame arrives; return how long that
        took on ``clock`` [s], or raise :class:`AcuFeedbackTimeout`.

        ``step`` lets time pass between two polls: ``lambda: time.sleep(1e-3)`` on the
        bench, one world tick in simulation (where sleeping would never advance
        ``clock``)."""
        start, seen = self._clock(), self._rx_count[message]
        while True:
            self.service()
            waited = self._clock() - start
            if self._rx_count[message] > seen:
                return waited
            if waited >= timeout_s:
                raise AcuFeedbackTimeout(message, waited, timeout_s,
                                         never=message not in self._rx_t)
            step()

    def close(self) -> None:
        """Shut the bus down. Sends nothing: call :meth:`stop` first to abort a move (the
        ACU also stops by itself once it misses the heartbeat)."""
        self._bus.shutdown()

    # --- frames ---------------------------------------------------------------------

    def _send_command(self, now: float) -> None:
        mode, limit = self._request
        self._send(self._cmd_codec, {"mode": int(mode), "counter": self._cmd_counter,
                                     "speed_limit": limit})
        self._cmd_counter = (self._cmd_counter + 1) % 16
        self._cmd_cycle.restart(now)

    def _send(self, codec: FrameCodec, values: dict[str, int]) -> None:
        # Not range-checked again: command() has done that.
        self._bus.send(can.Message(arbitration_id=codec.frame_id, data=codec.encode(values),
                                   is_extended_id=False))

    def _receive(self, frame: can.Message, now: float) -> None:
        if frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id:
            return
        msg = self._rx_msgs.get(frame.arbitration_id)
        if msg is None:
            return  # another node's frame on a shared bus
        try:
            values = msg.decode(frame.data, decode_choices=False)
        except DecodeError:
            self.rx_errors += 1
            return
        if msg.name == "ACU_MOTION" and (values["acu_mode"] not in _MODES
                                         or values["drive_mode"] not in _DRIVES):
            self.rx_errors += 1
            return
        self._latest[msg.name] = values
        if msg.name == "ACU_STATUS":  # the flags once per frame (100 ms), not per reader
            status = AcuStatus(0)
            for name, flag in _STATUS_FLAGS:
                if values[name]:
                    status |= flag
            self._status = status
        self._rx_t[msg.name] = now
        self._rx_count[msg.name] += 1
        self._rx_seq += 1
        times = self._rx_times[msg.name]
        times.append(now)
        while times[0] <= now - self.rate_window:
            times.popleft()
