"""The actuator's data-sheet tolerance: which physical parameters of one unit differ from
another of the same part number, and random draws of them.

``hil synth`` draws the truth of a synthetic actuator from it (its own stream, the
run's seed); the discrepancy workflow draws its tolerance floor from it (a fixed stream
of its own, never the data's), so both mean the same thing by "+-3 % parameter errors".
Why each parameter is here, and why the others are not: :mod:`hil.bench.synth`.
"""

from __future__ import annotations

import zlib

import numpy as np

# (section, key) -> why a real actuator's value differs from the nominal one.
TOLERANCED: dict[tuple[str, str], str] = {
    ("motor", "phase_resistance"): "winding tolerance (motor data sheets: +-5..10 %)",
    ("motor", "phase_inductance"): "winding and lamination tolerance",
    ("motor", "ke"): "magnet remanence and winding tolerance",
    ("motor", "rotor_inertia"): "rotor and magnet mass",
    ("transmission", "gearbox_inertia"): "gear train as built",
    ("transmission", "screw_inertia"): "roller screw as built",
    ("transmission", "nut_mass"): "nut and rod as built",
    ("friction", "coulomb_torque"): "seals, bearings and lubrication of this unit",
    ("friction", "viscous"): "lubricant and seals of this unit",
    ("efficiency", "eta_0"): "gear and screw efficiency of this unit at no load",
    ("efficiency", "eta_inf"): "its efficiency at high load",
    ("efficiency", "sigma_f"): "the load scale of its efficiency drop",
}


def draw(nominal, pct: float, seed: int, stream: bytes
         ) -> tuple[dict[tuple[str, str], float], bool]:
    """Values of :data:`TOLERANCED` (``{(section, key): value}``), each ``nominal * (1 +
    u)`` with ``u`` uniform in ``[-pct, +pct] %``, from the random stream named ``stream``
    of ``seed``; and whether ``eta_inf`` had to be capped at ``eta_0`` (one physical
    constraint: the high-load efficiency never exceeds the no-load one)."""
    seq = np.random.SeedSequence(entropy=seed, spawn_key=(zlib.crc32(stream),))
    u = np.random.Generator(np.random.PCG64(seq)).uniform(-1.0, 1.0, len(TOLERANCED))
    out = {key: nominal[key] * (1.0 + pct / 100.0 * float(ui))
           for key, ui in zip(TOLERANCED, u, strict=True)}
    eta0, etainf = ("efficiency", "eta_0"), ("efficiency", "eta_inf")
    capped = out[etainf] > out[eta0]
    if capped:
        out[etainf] = out[eta0]
    return out, capped
