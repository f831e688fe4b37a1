"""``expected_protocol``: drive a driver against a scripted GPIB conversation.

In the style of pymeasure's helper, but through the real pyvisa message-based stack (our
:class:`~sim_targets.supply.visa_backend.SimVisaLibrary`): terminations, reads and VISA
errors are pyvisa's own, only the far end is a script::

    with expected_protocol(HP6032A, [("VSET 28.000", None), ("ERR?", "ERR 0")]) as psu:
        psu.set_voltage(28)

Each write must be the next expected command (an ``AssertionError`` otherwise); its reply
(``None``: nothing, so a read times out as on a real bus) is what the driver then reads.
On leaving the block every pair must have been used.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import pyvisa

from sim_targets.supply.visa_backend import SimVisaLibrary

ADDRESS = "GPIB0::5::INSTR"


class ScriptedInstrument:
    """Answers a fixed sequence of (command, reply) pairs, asserting the commands."""

    def __init__(self, pairs: Sequence[tuple[str, str | None]]) -> None:
        self.pairs = list(pairs)
        self.used = 0

    def handle(self, line: str) -> str | None:
        assert self.used < len(self.pairs), (
            f"unexpected command {line!r} after the {len(self.pairs)} expected ones"
        )
        command, reply = self.pairs[self.used]
        assert line == command, f"command {self.used}: expected {command!r}, got {line!r}"
        self.used += 1
        return reply

    def unused(self) -> list[tuple[str, str | None]]:
        return self.pairs[self.used :]


@contextmanager
def expected_protocol(
    driver_cls: type,
    pairs: Sequence[tuple[str, str | None]],
    *,
    address: str = ADDRESS,
    timeout_ms: int = 200,
    **kwargs: Any,
) -> Iterator[Any]:
    """Yield ``driver_cls(resource, **kwargs)`` on a resource scripted by ``pairs``.

    The library is ``driver.resource.visalib``, e.g. for its ``transcript(address)``.
    """
    script = ScriptedInstrument(pairs)
    library = SimVisaLibrary()
    library.attach(address, script)
    rm = pyvisa.ResourceManager(library)
    try:
        resource = rm.open_resource(address, timeout=timeout_ms)
        yield driver_cls(resource, **kwargs)
        assert not script.unused(), f"expected commands never sent: {script.unused()}"
    finally:
        rm.close()
