"""Shared fixtures: the shipped parameters and a per-session cache of simulated strokes."""

from __future__ import annotations

import functools
import uuid

import pytest
from plan_text import averaged_run, plan_toml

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


@pytest.fixture
def channel(request):
    """A virtual CAN channel of this test's own: virtual channels are per process, and a
    fresh name keeps two tests of one worker from ever sharing a bus."""
    return f"{request.node.name}-{uuid.uuid4().hex[:8]}"


NOMINAL_PLAN = plan_toml("nominal-test", """\
[[case]]
name = "nominal"
nz = 1.0
vdc = 28.0
""", settle_s=0.2, description="one case for the replay and report tests")


@pytest.fixture(scope="session")
def nominal_log(tmp_path_factory):
    """One nominal case (extension + retraction) run on the simulated bench, averaged
    plant (~4 s), shared by every test that reads a real run log."""
    return averaged_run(tmp_path_factory.mktemp("nominal"), "nominal", NOMINAL_PLAN)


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


# --- fuzzing: the examples each hypothesis test ran, summed over the xdist workers -------

@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Attach the examples a fuzzing test ran to its report (a report, unlike a module
    global, travels from an xdist worker to the controller)."""
    outcome = yield
    if call.when == "call" and item.get_closest_marker("fuzz") is not None:
        from fuzzing import EXAMPLES

        outcome.get_result().user_properties.append(
            ("hypothesis_examples", EXAMPLES.pop(item.originalname, 0)))


_FUZZ_COUNTS: dict[str, int] = {}


def pytest_runtest_logreport(report):
    for key, value in report.user_properties:
        if key == "hypothesis_examples" and report.when == "call":
            _FUZZ_COUNTS[report.nodeid] = value


def pytest_terminal_summary(terminalreporter):
    if not _FUZZ_COUNTS:
        return
    from fuzzing import PROFILE
    from hypothesis import settings

    tr = terminalreporter
    tr.write_sep("-", f"hypothesis: {sum(_FUZZ_COUNTS.values())} examples in "
                      f"{len(_FUZZ_COUNTS)} fuzzing tests (profile {PROFILE}, max_examples "
                      f"{settings.default.max_examples})")
    for nodeid, n in sorted(_FUZZ_COUNTS.items()):
        tr.write_line(f"{n:6d}  {nodeid}")
