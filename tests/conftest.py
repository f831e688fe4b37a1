"""Shared fixtures: the shipped parameters and a per-session cache of simulated strokes."""

from __future__ import annotations

import functools

import pytest

from sim_targets.ema import load, simulate_stroke


def pytest_addoption(parser):
    # Twin tests against real devices run only when their device is named here; without
    # the option they are skipped with a reason, so the default suite needs no hardware.
    parser.addoption("--hw-gpib", default=None, help="VISA address of a real HP 6032A")
    parser.addoption("--hw-visa-library", default="",
                     help="pyvisa library for --hw-gpib ('' = system VISA, '@py' = pyvisa-py)")
    parser.addoption("--hw-can", default=None, metavar="INTERFACE:CHANNEL",
                     help="CAN bus of a real ACU, e.g. socketcan:can0")
    parser.addoption("--hw-load-can", default=None, metavar="INTERFACE:CHANNEL",
                     help="CAN bus of the real load-servo I/O module, e.g. socketcan:can1")


@pytest.fixture(scope="session")
def prm():
    return load()


@functools.cache
def _stroke(nz: float, vdc: float, direction: str, fidelity: str):
    return simulate_stroke(load(), nz=nz, vdc=vdc, direction=direction, fidelity=fidelity)


@pytest.fixture(scope="session")
def stroke():
    """``stroke(nz, vdc, direction, fidelity="switching")`` -> cached StrokeResult."""
    def get(nz, vdc, direction, fidelity="switching"):
        return _stroke(float(nz), float(vdc), direction, fidelity)
    return get
