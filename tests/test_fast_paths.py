"""The bench tick's fast paths give exactly what the plain code they replace gives.

Each was written for the simulated bench's cost per tick (``hil bench world --profile``);
none may change a result. (The run log's MCAP fast path is held to mcap's own bytes in
tests/test_runlog.py.)"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.bench.force_control import ForceDemand
from sim_targets.ema import layout as L
from sim_targets.ema import load
from sim_targets.world import SimWorld


def test_force_demand_is_np_interp_bit_for_bit():
    d = ForceDemand.from_params(load())
    rng = np.random.default_rng(0)
    xs = np.concatenate([rng.uniform(-0.01, d.stroke + 0.01, 20000), d.x,
                         [-1.0, 0.0, 1.0, np.nextafter(d.x[-1], 0.0)]])
    for x in xs.tolist():
        assert d.f1g_at(x) == float(np.interp(x, d.x, d.f1g)), x
    assert math.isnan(d.f1g_at(math.nan))
    assert d(1.5, 0.1) == 1.5 * float(np.interp(0.1, d.x, d.f1g))


def test_force_demand_refuses_a_table_it_cannot_interpolate():
    with pytest.raises(ValueError, match="increasing"):
        ForceDemand(np.array([0.0, 0.2, 0.1]), np.array([1.0, 2.0, 3.0]))


def test_world_ports_read_the_tick_row():
    """The ports read the tick's record row as Python floats: the same values the row
    holds, of Python types (a port value must never be a numpy scalar in a CAN frame or
    a log message)."""
    w = SimWorld(load(), tick=1e-3)
    w.program(28.0, 30.0, True)
    w.tick(50)
    row = w._last
    fb, rb = w.feedback(), w.readback()
    assert fb.position_m == row[L.R_XACU_MM] * 1e-3 and type(fb.position_m) is float
    assert fb.vdc_v == row[L.R_VDC_AVG] and type(fb.vdc_v) is float
    assert fb.phase_current_a == (row[L.R_IA], row[L.R_IB], row[L.R_IC])
    assert type(fb.drive_mode) is int and type(fb.acu_mode) is int
    assert rb.v_out == row[L.R_VSUP] and type(rb.v_out) is float and rb.v_out > 27.0
    assert w.load_cell() == row[L.R_FAVG] and w.lvdt() == row[L.R_YCY_MM] * 1e-3
    assert w.chamber_pressures() == (row[L.R_P1], row[L.R_P2])
    assert w.t == float(w.plant.x[L.S_T]) == pytest.approx(0.05)
    assert w.last() == {n: float(row[i]) for i, n in enumerate(L.REC_NAMES)}


def test_plant_advance_last_is_advance_s_last_row():
    from sim_targets.ema import Plant

    a, b = Plant(load()), Plant(load())
    for plant in (a, b):
        plant.set_inputs(vdc=28.0, nz=1.0, cmd=L.CMD_DOWN)
    for _ in range(30):
        last = b.advance_last(1e-3)
        assert np.array_equal(a.advance(1e-3)[-1], last)
    assert np.array_equal(a.x, b.x) and a.t == b.t > 0.029
