"""The bench API for scripted plans: the one import path a script needs.

A scripted plan (``plans/*.py``) defines ``run(bench)``; the runner calls it with a
:class:`BenchSession`, the same object the TOML plans are run through::

    from hil.api import Limit

    def run(bench):
        bench.supply(28.0, current_limit_a=30.0)
        ext = bench.stroke("extend", nz=1.0, timeout_s=20.0,
                           limits=(Limit("completed", 1, 1),))
        bench.check("plateau", ext.measurements["plateau_speed_rpm"], low=4750, unit="rpm")

``bench.supply(vdc, current_limit_a)``, ``bench.stroke(direction, nz, timeout_s=...,
limits=..., case=...)`` returning a :class:`StrokeResult` (its ``measurements`` are the
names of :data:`MEASUREMENTS`, with units), ``bench.wait(seconds)``,
``bench.ambient(ambient_c)`` (the ambient temperature [degC] of what follows: a
simulated EMA is soaked at it, a real bench's chamber must hold it),
``bench.readings()``
and ``bench.check(name, value, low, high, unit)``. Values outside the plan file's ranges
are refused before they reach a device.
"""

from hil.bench.session import BenchSession, StrokeResult
from hil.plans.criteria import MEASUREMENTS, Limit

__all__ = ["MEASUREMENTS", "BenchSession", "Limit", "StrokeResult"]
