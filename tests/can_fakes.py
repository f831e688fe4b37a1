"""Stand-ins shared by the CAN driver and peer tests: a settable clock, the far end of a
virtual bus, and a load-servo port with settable sensors."""

from __future__ import annotations

import can

TICK = 1e-3


class Clock:
    """A clock the test moves: ``clock.t = ...``."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class Wire:
    """The far end of a driver's virtual bus: what was sent, and frames to inject. With a
    DBC, frames are named by message; without one (CANopen), by COB-ID."""

    def __init__(self, channel, db=None):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.db = db

    def sent(self):
        out = []
        while (f := self.bus.recv(timeout=0)) is not None:
            key = (self.db.get_message_by_frame_id(f.arbitration_id).name if self.db
                   else f.arbitration_id)
            out.append((key, f.data.hex(" ")))
        return out

    def inject(self, name, data_hex, *, extended=False):
        frame_id = self.db.get_message_by_name(name).frame_id if isinstance(name, str) else name
        self.bus.send(can.Message(arbitration_id=frame_id, data=bytes.fromhex(data_hex),
                                  is_extended_id=extended))


class FakeServo:
    """A LoadServoPort with settable sensor readings; remembers every valve command."""

    def __init__(self):
        self.t = 0.0
        self._hooks = []
        self.valve = []
        self.force_n = 0.0
        self.position_m = 0.1
        self.bypass = None

    def add_tick_hook(self, hook):
        self._hooks.append(hook)

    def set_valve(self, cmd):
        self.valve.append(cmd)

    def set_bypass(self, open_):
        self.bypass = open_

    def load_cell(self):
        return self.force_n

    def lvdt(self):
        return self.position_m

    def tick(self):
        self.t += TICK
        for hook in self._hooks:
            hook(self.t)
