"""The physical faces of the simulated world, as seen by the simulation targets.

A simulation target (the HP 6032A model behind our pyvisa backend, the ACU peer on the
virtual CAN bus, the load-servo I/O peer) turns protocol traffic into calls on one of
these ports, and reads the plant back through them. :class:`sim_targets.world.SimWorld`
implements all of them on the coupled EMA + hydraulic servo + supply integration; tests of
a single target may implement a port with a few lines of their own.

Nothing here is the runtime's API: ``hil`` and ``drivers`` never import this module.
Everything a port returns is the *physical* quantity (what a meter would read), in SI
units unless the name says otherwise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

# Regulation state of the supply's output stage, reported by SupplyPort.readback().
REG_OFF = "OFF"  # output disabled
REG_CV = "CV"  # constant voltage: the output sits at the programmed voltage
REG_CC = "CC"  # constant current: the load wants more than ISET, the voltage sags
REG_PL = "PL"  # power limited: V*I at the 1 kW autoranging envelope, the voltage sags
REG_UNREG = "UNREG"  # neither: e.g. a regenerating load pushes the output above VSET


class SimClock(Protocol):
    """Simulated time, advanced only by the bench loop (lockstep)."""

    @property
    def t(self) -> float:
        """Simulated time [s]."""

    def add_tick_hook(self, hook: Callable[[float], None]) -> None:
        """Call ``hook(t)`` after every tick of the world has been integrated."""


@dataclass(slots=True)
class SupplyReadback:
    """The supply's output as its terminals show it. Not frozen: made every
    tick, and a frozen dataclass costs ~3 us to make; never changed once made."""

    v_out: float  # output voltage at the supply's own terminals at the end of the last
    # tick [V] (the ACU's bus, less any source resistance drop)
    i_out: float  # output current averaged over the last tick [A], + sourced
    regulation: str  # one of the REG_* constants above


class SupplyPort(SimClock, Protocol):
    """The output terminals of a programmable DC supply feeding the EMA's DC bus."""

    def program(self, vset: float, iset: float, output_on: bool) -> None:
        """Set the regulator's targets: voltage [V], current limit [A], output relay.
        Output slew, CV/CC crossover and the power envelope are the world's physics."""

    def readback(self) -> SupplyReadback: ...


# ACU commands accepted by AcuPort.command (the firmware's move requests).
ACU_CMD_HOLD = 0  # no new request: keep doing what you do
ACU_CMD_MOVE_DOWN = 1  # extend (landing gear down)
ACU_CMD_MOVE_UP = 2  # retract (landing gear up)
ACU_CMD_STOP = 3  # bridge off and brake on where the rod is (an abort)

# ACU modes reported in AcuFeedback.acu_mode (seed 000 4.2.1 plus the halted state).
ACU_MODE_UP = 0  # retracted and braked
ACU_MODE_DOWN = 1  # extended and braked
ACU_MODE_MOVE_UP = 2
ACU_MODE_MOVE_DOWN = 3
ACU_MODE_HALTED = 4  # braked mid-stroke after a stop command

# Drive mode of the power electronics in AcuFeedback.drive_mode (seed 000 4.2.3).
DRIVE_OFF = 0
DRIVE_GROUNDED = 1
DRIVE_CDM = 2


@dataclass(slots=True)
class AcuFeedback:
    """What the ACU measures and can report, sampled at the end of the last tick.
    Not frozen: made every tick, and a frozen dataclass costs ~3 us to make; never
    changed once made."""

    t_s: float
    position_m: float  # rod position x_a, 0 = retracted
    speed_rpm: float  # the ACU's measured motor speed (Hall timing), seed eq. 13: + extending
    phase_current_a: tuple[float, float, float]  # instantaneous i_a, i_b, i_c
    phase_current_arms: float  # true-rms meter of the phase currents
    vdc_v: float  # DC bus voltage at the ACU's own terminals, averaged over the tick
    idc_a: float  # DC bus current into the bridge, averaged over the tick
    v_dem_v: float  # PI output V_dem
    speed_demand_rpm: float
    drive_mode: int  # DRIVE_*
    acu_mode: int  # ACU_MODE_*


class AcuPort(SimClock, Protocol):
    """The ACU's firmware and power stage: move requests in, measurements out."""

    def command(self, cmd: int, speed_limit_rpm: float = 0.0) -> None:
        """A move request (ACU_CMD_*). ``speed_limit_rpm`` > 0 caps the speed demand."""

    def feedback(self) -> AcuFeedback: ...


class LoadServoPort(SimClock, Protocol):
    """The hydraulic load servo's electrical I/O: valve command out, sensors in."""

    def set_valve(self, cmd: float) -> None:
        """Servo-valve command, normalised to [-1, 1] of rated spool travel; + drives
        the cylinder in the extension direction (pulls the EMA rod out)."""

    def set_bypass(self, open_: bool) -> None:
        """The cross-port bypass valve: open connects the two chambers, so the cylinder
        can neither hold nor push (the servo's unloaded, safe state)."""

    def load_cell(self) -> float:
        """Load-cell force [N], + tensile on the EMA rod (the paper's sign)."""

    def lvdt(self) -> float:
        """Cylinder rod position [m] on the EMA's axis (0 = EMA retracted)."""

    def chamber_pressures(self) -> tuple[float, float]:
        """Chamber A and B pressures [Pa] (optional: an I/O peer sends them if present)."""
