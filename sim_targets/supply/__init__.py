"""The simulated HP 6032A supply, from the GPIB strings down to its output terminals.

Modules:

* ``visa_backend`` -- :class:`SimVisaLibrary`, a pyvisa VISA library whose message-based
  resources talk to Python instrument objects (``handle(line) -> reply | None``), so the
  runtime's real pyvisa code path is exercised; records every byte written per address.
* ``hp6032a`` -- :class:`Hp6032aModel`, the instrument behind those strings: the 603xA
  command language, its registers and status latches (OV, foldback, ASTS, FAULT, ERR).
  Its physics (CV/CC crossover, 1 kW envelope, slew, bus sag) is behind a
  :class:`sim_targets.ports.SupplyPort`.
* ``resistive`` -- :class:`ResistiveLoadPort`, a small SupplyPort: a 6032A output stage
  into a resistor, for tests of the model on its own.
* ``hp6032a.yaml`` -- a pyvisa-sim description of the same command set, for pure protocol
  tests through ``pyvisa.ResourceManager(f"{HP6032A_YAML}@sim")``.

Nothing here is the runtime's API: ``hil`` and ``drivers`` never import this package.
"""

from __future__ import annotations

from importlib import resources

from .hp6032a import Hp6032aModel
from .resistive import ResistiveLoadPort
from .visa_backend import SimVisaLibrary

#: Path of the pyvisa-sim description of the 6032A (package data, see pyproject.toml).
HP6032A_YAML = str(resources.files(__package__).joinpath("hp6032a.yaml"))

__all__ = ["HP6032A_YAML", "Hp6032aModel", "ResistiveLoadPort", "SimVisaLibrary"]
