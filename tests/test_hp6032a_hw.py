"""Twin of the protocol tests against a real HP 6032A: ``pytest --hw-gpib GPIB0::5::INSTR``.

Harmless on a bench: the output is switched off first and stays off; only 1 V / 0.1 A is
programmed, and the unit is left with its output off.
"""

from __future__ import annotations

import pytest

from drivers.hp6032a import Status, open_hp6032a


@pytest.fixture
def psu(request):
    address = request.config.getoption("--hw-gpib")
    if not address:
        pytest.skip("needs a real HP 6032A: pass --hw-gpib <VISA address>")
    driver = open_hp6032a(address, visa_library=request.config.getoption("--hw-visa-library"))
    try:
        driver.error()  # drain a code left by an earlier session, so it is not blamed on us
        driver.output(False)
        yield driver
    finally:
        off = driver.safe_off()
        driver.close()
        assert off, "could not switch the output off at the end"


def test_identity(psu):
    assert psu.identify().startswith("HP603")
    assert psu.error() == 0


def test_setpoints_read_back_with_output_off(psu):
    psu.set_current(0.1)
    psu.set_voltage(1.0)
    assert psu.voltage_setpoint() == pytest.approx(1.0, abs=0.02)  # 15 mV resolution
    assert psu.current_setpoint() == pytest.approx(0.1, abs=0.015)  # 12.5 mA resolution
    status = psu.status()
    assert not status & (Status.OV | Status.OT | Status.FOLD | Status.ERR)
    assert psu.error() == 0
