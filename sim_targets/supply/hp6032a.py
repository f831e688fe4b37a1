"""The HP 6032A behind the GPIB strings: its command language, registers and latches.

Attach a model to an address of :class:`~sim_targets.supply.visa_backend.SimVisaLibrary`
and the runtime's driver talks to it through pyvisa::

    port = ResistiveLoadPort(10.0)            # or the simulated world's supply port
    lib = SimVisaLibrary()
    lib.attach("GPIB0::5::INSTR", Hp6032aModel(port, ov_level=40.0))

What is modelled (603xA language, not SCPI): VSET/ISET/VMAX/IMAX/OUT/FOLD/DLY/UNMASK with
their queries, VOUT?, IOUT?, STS?, ASTS?, FAULT?, ERR?, TEST?, ID?, RST, CLR; several
commands per line separated by ``;``; after a programming error the rest of the line is
discarded and ERR? reports the code (1-8, as the unit would). Replies carry a header
(``VOUT 27.998``) except ID? and TEST?. Not modelled: unit suffixes (``12V``, ``MV``),
HOLD/TRG, STO/RCL, SRQ, OT/AC/RI conditions (their status bits stay 0).

The output stage's physics is the port's (:class:`sim_targets.ports.SupplyPort`): the
model only programs it and reads it back. It registers :meth:`Hp6032aModel.service` as a
tick hook; that is where the over-voltage crowbar, foldback and the status latches act.

Locking contract: one lock guards the registers, and the port's ``program``/``readback``
are called with it held (a monitor thread may query while the world ticks). The port must
therefore call its tick hooks without holding a lock that ``program``/``readback`` take.
"""

from __future__ import annotations

import re
import threading

from sim_targets.ports import REG_CC, REG_CV, REG_PL, REG_UNREG, SupplyPort, SupplyReadback

# Programming full scale of the 6032A (a little above the 60 V / 50 A rating).
FULL_SCALE_V = 61.425
FULL_SCALE_I = 51.1875
MAX_DELAY_S = 32.0  # DLY range; approximate (0-32 s documented for 603xA-compatibles)

# Status, ASTS, UNMASK and FAULT register bits.
CV, CC, OR, OV, OT, AC, FOLD, ERR, RI = (1 << n for n in range(9))
ALL_BITS = (1 << 9) - 1

# ERR? codes.
E_NONE = 0
E_CHARACTER = 1  # unrecognized character
E_NUMBER = 2  # improper number
E_STRING = 3  # unrecognized string
E_SYNTAX = 4
E_RANGE = 5  # number out of range
E_SOFT_LIMIT = 6  # attempt to exceed soft limits
E_IMPROPER_LIMIT = 7  # improper soft limit (below the present setting)
E_NO_QUERY = 8  # data requested without a query being sent

# Serial-poll status byte.
STB_FAU, STB_PON, STB_RDY, STB_ERR = 0x01, 0x02, 0x10, 0x20

# Autoranging: at the power boundary neither the CV nor the CC loop regulates, so the unit
# reports OR (overrange/unregulated); the same for a load pushing the output above VSET.
_REGULATION_BITS = {REG_CV: CV, REG_CC: CC, REG_PL: OR, REG_UNREG: OR}
_FOLD_STATE = {1: REG_CV, 2: REG_CC}  # FOLD 1 / 2: the regulation state that trips foldback

_ALLOWED = re.compile(r"[A-Z0-9 .+\-?,\t]*")
_COMMAND = re.compile(r"([A-Z]+)(\?)?\s*(.*)")
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)(E[+-]?\d+)?")

_SETTINGS = ("VSET", "ISET", "VMAX", "IMAX", "OUT", "FOLD", "DLY", "UNMASK")
_ACTIONS = ("RST", "CLR")
_QUERIES = ("VOUT", "IOUT", "STS", "ASTS", "FAULT", "ERR", "TEST", "ID")
_KEYWORDS = {"OUT": {"OFF": 0, "ON": 1}, "FOLD": {"OFF": 0, "CV": 1, "CC": 2}}


class _Refused(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


class Hp6032aModel:
    """A simulated HP 6032A (60 V, 50 A, 1000 W autoranging) behind GPIB.

    ``ov_level`` [V] is the front-panel over-voltage trip (not programmable on this unit);
    ``soft_vmax`` [V], ``soft_imax`` [A] and ``delay_s`` [s] are the power-on values of
    VMAX, IMAX and DLY; ``CLR`` returns to them.
    """

    def __init__(
        self,
        port: SupplyPort,
        *,
        ov_level: float = 64.0,
        soft_vmax: float = FULL_SCALE_V,
        soft_imax: float = FULL_SCALE_I,
        delay_s: float = 0.5,
        ident: str = "HP6032A",
        self_test_result: int = 0,
    ) -> None:
        self._port = port
        self._lock = threading.RLock()
        self._ri = False  # the remote-inhibit input held (not reset by RST: hardware)
        self.ov_level = ov_level
        self.ident = ident
        self.self_test_result = self_test_result
        self._power_on = (soft_vmax, soft_imax, delay_s)
        self._programmed: tuple[float, float, bool] | None = None
        with self._lock:
            self._reset_to_power_on()
        port.add_tick_hook(self.service)

    # --- registers ------------------------------------------------------------------------

    def _reset_to_power_on(self) -> None:
        # Power-on settings: 0 V, 0 A, output enabled, no foldback, nothing unmasked.
        # (ISET = 0 at power-on is an assumption.)
        self._vset, self._iset = 0.0, 0.0
        self._vmax, self._imax, self._dly = self._power_on
        self._out, self._fold, self._unmask = True, 0, 0
        self._err = E_NONE
        self._ov_tripped = self._fold_tripped = False
        self._asts = self._fault = 0
        self._pon = True
        self._t_changed = self._port.t  # start of the DLY window
        self._sync_port()

    @property
    def ov_tripped(self) -> bool:
        with self._lock:
            return self._ov_tripped

    @property
    def fold_tripped(self) -> bool:
        with self._lock:
            return self._fold_tripped

    def trip_protection(self, which: str) -> None:
        """Trip the unit's protection as its own circuits would: ``"OV"`` (the crowbar)
        or ``"FOLD"`` (foldback); latched, output off, until the bench resets it (RST)."""
        if which not in ("OV", "FOLD"):
            raise ValueError(f"protection {which!r}: 'OV' or 'FOLD'")
        with self._lock:
            if which == "OV":
                self._ov_tripped = True
            else:
                self._fold_tripped = True
            self._sync_port()

    def remote_inhibit(self, on: bool) -> None:
        """The rear-panel RI input (live mode): held, the output is off by hardware and
        STS shows RI, whatever was programmed; released, the program applies again."""
        with self._lock:
            self._ri = bool(on)
            self._sync_port()

    def _output_live(self) -> bool:
        return self._out and not (self._ov_tripped or self._fold_tripped or self._ri)

    def _sync_port(self) -> None:
        targets = (self._vset, self._iset, self._output_live())
        if targets != self._programmed:
            self._port.program(*targets)
            self._programmed = targets

    def _output_changed(self) -> None:
        """A programmed output change opens the DLY window (masks CV/CC/OR faults)."""
        self._t_changed = self._port.t

    def _present(self, rb: SupplyReadback) -> int:
        bits = _REGULATION_BITS.get(rb.regulation, 0) if self._output_live() else 0
        if self._ov_tripped:
            bits |= OV
        if self._fold_tripped:
            bits |= FOLD
        if self._ri:
            bits |= RI
        if self._err:
            bits |= ERR
        return bits

    def _set_error(self, code: int) -> None:
        self._err = code
        self._asts |= ERR
        self._fault |= ERR & self._unmask

    # --- the simulated world's side -------------------------------------------------------

    def service(self, t: float) -> None:
        """Once per simulated tick: OV crowbar, foldback, ASTS and FAULT latches."""
        with self._lock:
            rb = self._port.readback()
            if rb.v_out > self.ov_level:
                self._ov_tripped = True
            in_delay = t - self._t_changed < self._dly
            if (self._fold and not in_delay and rb.regulation == _FOLD_STATE.get(self._fold)
                    and self._output_live()):
                self._fold_tripped = True
            present = self._present(rb)
            self._asts |= present
            fault = present & self._unmask
            if in_delay:
                fault &= ~(CV | CC | OR)
            self._fault |= fault
            if self._ov_tripped or self._fold_tripped:  # the only changes made here
                self._sync_port()

    # --- the GPIB side (see sim_targets.supply.visa_backend) ------------------------------

    def handle(self, line: str) -> str | None:
        """Execute one program message; return the reply of its last query, if any."""
        reply = None
        with self._lock:
            for command in line.upper().split(";"):
                command = command.strip()
                if not command:
                    continue
                try:
                    answer = self._execute(command)
                except _Refused as refused:
                    # The unit discards the rest of the line after an error.
                    self._set_error(refused.code)
                    break
                if answer is not None:
                    reply = answer
            self._sync_port()
        return reply

    def talk_without_query(self) -> None:
        """Addressed to talk with no query pending: error 8 (and nothing is sent)."""
        with self._lock:
            self._set_error(E_NO_QUERY)

    def serial_poll(self) -> int:
        """Serial-poll status byte: FAU, PON (cleared by the poll), RDY, ERR."""
        with self._lock:
            stb = STB_RDY
            if self._fault:
                stb |= STB_FAU
            if self._pon:
                stb |= STB_PON
                self._pon = False
            if self._err:
                stb |= STB_ERR
            return stb

    def _execute(self, command: str) -> str | None:
        if not _ALLOWED.fullmatch(command):
            raise _Refused(E_CHARACTER)
        match = _COMMAND.fullmatch(command)
        if match is None:
            raise _Refused(E_SYNTAX)  # e.g. starts with a digit
        mnemonic, query, argument = match.group(1), match.group(2), match.group(3).strip()
        if mnemonic not in _SETTINGS + _ACTIONS + _QUERIES:
            raise _Refused(E_STRING)
        if query:
            if argument or mnemonic in _ACTIONS:
                raise _Refused(E_SYNTAX)
            return self._query(mnemonic)
        if mnemonic in _QUERIES:
            raise _Refused(E_SYNTAX)  # a query mnemonic without its '?'
        if mnemonic in _ACTIONS:
            if argument:
                raise _Refused(E_SYNTAX)
            self._act(mnemonic)
            return None
        if not argument:
            raise _Refused(E_SYNTAX)
        self._set(mnemonic, self._number(mnemonic, argument))
        return None

    @staticmethod
    def _number(mnemonic: str, argument: str) -> float:
        keyword = _KEYWORDS.get(mnemonic, {}).get(argument)
        if keyword is not None:
            return float(keyword)
        if not _NUMBER.fullmatch(argument):
            raise _Refused(E_NUMBER)
        return float(argument)

    def _set(self, mnemonic: str, value: float) -> None:
        if mnemonic in ("VSET", "ISET"):
            full_scale, soft = (
                (FULL_SCALE_V, self._vmax) if mnemonic == "VSET" else (FULL_SCALE_I, self._imax)
            )
            if not 0.0 <= value <= full_scale:
                raise _Refused(E_RANGE)
            if value > soft:
                raise _Refused(E_SOFT_LIMIT)
            if mnemonic == "VSET":
                self._vset = value
            else:
                self._iset = value
            self._output_changed()
        elif mnemonic in ("VMAX", "IMAX"):
            full_scale, setting = (
                (FULL_SCALE_V, self._vset) if mnemonic == "VMAX" else (FULL_SCALE_I, self._iset)
            )
            if not 0.0 <= value <= full_scale:
                raise _Refused(E_RANGE)
            if value < setting:
                raise _Refused(E_IMPROPER_LIMIT)
            if mnemonic == "VMAX":
                self._vmax = value
            else:
                self._imax = value
        elif mnemonic == "DLY":
            if not 0.0 <= value <= MAX_DELAY_S:
                raise _Refused(E_RANGE)
            self._dly = value
        else:  # OUT, FOLD, UNMASK take integers
            top = {"OUT": 1, "FOLD": 2, "UNMASK": ALL_BITS}[mnemonic]
            if value != int(value):
                raise _Refused(E_NUMBER)
            if not 0 <= value <= top:
                raise _Refused(E_RANGE)
            if mnemonic == "OUT":
                if value and not self._out:
                    self._output_changed()
                self._out = bool(value)
            elif mnemonic == "FOLD":
                self._fold = int(value)
            else:
                self._unmask = int(value)

    def _act(self, mnemonic: str) -> None:
        if mnemonic == "RST":
            # Re-arms the output after an OV or foldback trip (OUT 1 does not).
            self._ov_tripped = self._fold_tripped = False
            self._output_changed()
        else:  # CLR
            self._reset_to_power_on()

    def _query(self, mnemonic: str) -> str:
        if mnemonic == "ID":
            return self.ident
        if mnemonic == "TEST":
            return str(self.self_test_result)
        if mnemonic == "ERR":
            code, self._err = self._err, E_NONE
            self._asts &= ~ERR  # reading the error clears its accumulated bit
            return f"ERR {code}"
        simple = {
            "VSET": f"{self._vset:.3f}",
            "ISET": f"{self._iset:.4f}",
            "VMAX": f"{self._vmax:.3f}",
            "IMAX": f"{self._imax:.4f}",
            "OUT": f"{int(self._out)}",
            "FOLD": f"{self._fold}",
            "DLY": f"{self._dly:.3f}",
            "UNMASK": f"{self._unmask}",
        }
        if mnemonic in simple:
            return f"{mnemonic} {simple[mnemonic]}"
        if mnemonic == "FAULT":
            fault, self._fault = self._fault, 0
            return f"FAULT {fault}"
        rb = self._port.readback()
        if mnemonic == "VOUT":
            return f"VOUT {rb.v_out:.3f}"
        if mnemonic == "IOUT":
            return f"IOUT {rb.i_out:.4f}"
        present = self._present(rb)
        if mnemonic == "STS":
            return f"STS {present}"
        # ASTS: everything seen since the last ASTS?, which restarts from the present state.
        accumulated, self._asts = self._asts | present, present
        return f"ASTS {accumulated}"
