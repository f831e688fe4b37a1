"""The run that tells two look-alike effects apart, written as a plan file.

When two effects explain a record equally well, each has been fitted to it: the two
candidate models agree on the strokes that were run. Runs that were not are simulated
with both (averaged kernel, ideal load ``Nz F_1g``) over a grid of load factors, supply
voltages and ambient temperatures the bench can run, and compared on what the bench
records: mean rms phase current, mean DC current, mean speed and mean V_dem per stroke
phase, and the stroke time, each in units of what the record resolves of it
(:data:`RESOLUTION`). The run where the models differ most, and the one where they
differ most at another load factor and voltage, span the plan: its cases are those two
load factors at those two voltages (:func:`choose`), so that the workflow, which fits on
every other case and judges on the rest, fits at both currents and judges at another
voltage (an inverter's threshold drop and a hotter winding agree at one current, not at
two). When the best run is at another ambient than the lab's, the plan's cases at its
voltage are soaked there and those at the other voltage are at the lab's: the workflow
fits at one temperature and judges at the other, and only friction follows the
temperature, which is what tells two effects of one form apart (friction and an iron
loss, docs/effects.md; measured against four other layouts of the same soaked run,
docs/discrepancy.md). The plan is an ordinary TOML plan: ``hil plan check`` accepts it,
``hil run`` and ``hil synth`` run it (a simulated bench soaks the EMA at each case's
``ambient_c``; a real one needs a climatic chamber).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.analysis.records import RecordedStroke
from sim_targets.ema.effects import AMBIENT_C as LAB_C
from sim_targets.ema.effects import FOLLOWS_AMBIENT

# Runs tried: supply voltages [V] and load factors the six-case bench can hold (the
# supply envelope, and Nz x F_1g under the 10 kN force limit).
VDC_GRID = (14.0, 20.5, 28.0, 32.2)
NZ_GRID = (0.5, 1.0, 2.0, 3.5)
# Ambients [degC]: the lab's, and a cold soak in a climatic chamber (friction x2.7),
# tried for a pair of which one effect's size follows the ambient (FOLLOWS_AMBIENT).
AMBIENT_GRID = (LAB_C, -20.0)
# ... and a soaked run leads the plan only if it separates the two models this many times
# more than the best run at the lab's (friction against an iron loss, six-case seeds 0-4:
# 201-241x cold, 10-35x at the lab's): a soak that does no better is not what separates.
AMBIENT_GAIN = 2.0
# What one record resolves of a stroke-phase mean (noise averaged over ~1 s of 1 kHz
# samples plus the sensors' offsets), per feature: the unit a difference is counted in.
RESOLUTION = {"i_rms_a": 0.1, "idc_a": 0.1, "speed_rpm": 20.0, "v_dem_v": 0.05,
              "stroke_time_s": 0.02}


@dataclass(frozen=True)
class Run:
    nz: float
    vdc: float
    separation: float  # largest difference between the two models, in RESOLUTION units
    feature: str  # where it is largest (direction, phase, feature)
    ambient_c: float = LAB_C  # [degC]

    @property
    def where(self) -> str:
        amb = "" if self.ambient_c == LAB_C else f", ambient {self.ambient_c:g} C"
        return f"Nz {self.nz:g}, {self.vdc:g} V{amb}"


def _features(res) -> dict[str, float]:
    tr = res.trace
    t_end = res.metrics.get("stroke_time_s", np.nan)
    moving = tr["t_s"] <= (t_end if np.isfinite(t_end) else tr["t_s"][-1])
    out = {"stroke_time_s": float(t_end)}
    dem = np.abs(tr["speed_demand_rpm"])
    peak = dem.max() if dem.size else 0.0
    phases = {"ramp": moving & (dem < 0.995 * peak) & (np.cumsum(dem >= 0.995 * peak) == 0),
              "plateau": moving & (dem >= 0.995 * peak),
              "approach": moving & (dem < 0.995 * peak) & (np.cumsum(dem >= 0.995 * peak) > 0)}
    for ph, sel in phases.items():
        if sel.sum() < 20:
            continue
        out[f"{ph} i_rms_a"] = float(np.mean(tr["phase_current_arms"][sel]))
        out[f"{ph} idc_a"] = float(np.mean(tr["dc_current_a"][sel]))
        out[f"{ph} speed_rpm"] = float(np.mean(tr["speed_measured_rpm"][sel]))
        out[f"{ph} v_dem_v"] = float(np.mean(tr["v_dem_v"][sel]))
    return out


def _unit(feature: str) -> float:
    return RESOLUTION[feature.split(" ")[-1]]


def rank_runs(prm_a, prm_b, ambients=AMBIENT_GRID) -> list[Run]:
    """Every (nz, vdc, ambient) of the grid, by how far the two models' records differ
    there (each model soaked at the ambient as the EMA would be: effects.at_ambient)."""
    from sim_targets.ema import simulate_stroke
    from sim_targets.ema.effects import at_ambient

    runs = []
    for amb in ambients:
        pa, pb = at_ambient(prm_a, amb), at_ambient(prm_b, amb)
        for vdc in VDC_GRID:
            for nz in NZ_GRID:
                best, where = 0.0, ""
                for d in ("extend", "retract"):
                    fa = _features(simulate_stroke(pa, nz=nz, vdc=vdc, direction=d,
                                                   fidelity="averaged", t_max=40.0))
                    fb = _features(simulate_stroke(pb, nz=nz, vdc=vdc, direction=d,
                                                   fidelity="averaged", t_max=40.0))
                    for k in fa.keys() & fb.keys():
                        sep = abs(fa[k] - fb[k]) / _unit(k)
                        if np.isfinite(sep) and sep > best:
                            best, where = sep, f"{d} {k}"
                runs.append(Run(nz, vdc, best, where, amb))
    return sorted(runs, key=lambda r: -r.separation)


def choose(runs: list[Run], seen: set[tuple[float, float, float]]) -> list[Run]:
    """The cases of the plan, from ``runs`` (the whole grid, most separating first).

    A: the best run not already in the record (``seen``: its (nz, vdc, ambient), within
    0.5 V); a soaked one only if it separates :data:`AMBIENT_GAIN` times more than the
    best at the lab's (else that one is A). B: the best one at the lab's ambient, another
    load factor and another voltage. The plan is the two load factors at the two
    voltages, in the order A, B, (nz_B, V_A), (nz_A, V_B), A's voltage at A's ambient:
    the workflow fits on every other case (A and nz_B at V_A: both currents, soaked if A
    is) and judges on the others (both currents at V_B, at the lab's), so that an
    effect's parameters that only show at one current (an inverter's threshold drop at
    light load, its on-resistance at heavy load) are fitted and then carried to another
    voltage, and a soaked friction to the lab's temperature."""
    def ran(r: Run) -> bool:  # the case's voltage as the record has it (the supply's)
        return any(abs(r.nz - nz) < 0.01 and abs(r.vdc - v) < 0.5 and r.ambient_c == amb
                   for nz, v, amb in seen)

    new = [r for r in runs if not ran(r)] or runs
    a = new[0]
    lab = [r for r in new if r.ambient_c == LAB_C]
    if a.ambient_c != LAB_C and lab and a.separation < AMBIENT_GAIN * lab[0].separation:
        a = lab[0]  # a soak that separates no better than the lab: not the temperature's
    at = {(r.nz, r.vdc, r.ambient_c): r for r in runs}
    b = next((r for r in new if r.nz != a.nz and r.vdc != a.vdc and r.ambient_c == LAB_C),
             None)
    if b is None:
        return new[:2]
    return [a, b, at[(b.nz, a.vdc, a.ambient_c)], at[(a.nz, b.vdc, LAB_C)]]


def separating_plan(rivals: list[str], fitted: dict[str, object],
                    strokes: list[RecordedStroke], out_dir: Path) -> tuple[Path, list[Run]]:
    """Write ``separating_plan.toml`` in ``out_dir`` for the two best ``rivals``;
    ``fitted``: rival -> its model (the nominal one with that effect at its fitted
    values). Returns the path and the ranked runs."""
    a, b = rivals[:2]
    # A soak only where it can separate: one rival's size follows the ambient, the other's
    # does not (else it moves the operating point only, and what separates there is a
    # regime the soak flips: an inverter's drop against a hotter winding, six-case seeds 0
    # and 2, was 119x apart at -20 C on the extensions' V_dem, and the soaked plan named
    # the winding on seed 0 and nothing on seed 2, where the lab's plan names the drop).
    soak = len(FOLLOWS_AMBIENT & {a, b}) == 1
    runs = rank_runs(fitted[a], fitted[b], AMBIENT_GRID if soak else (LAB_C,))
    seen = {(s.nz, s.vdc_case_v, s.ambient_c) for s in strokes}
    chosen = choose(runs, seen)  # (the grid's runs: every (nz, vdc) pair is in it)
    lines = [
        "# Separating plan written by hil discrepancy: the record was explained equally well",
        f"# by {a} and by {b}. Simulated with each at its fitted values, the two models",
        "# differ on these runs by (in units of what a record resolves):",
        *(f"#   {r.where}: {r.separation:.0f}x, on {r.feature}" for r in chosen),
        "# Run it (hil run, or hil synth with the same truth) and give the new log to",
        "# hil discrepancy.",
        "",
        "[plan]",
        f'name = "separate-{a}-{b}"',
        f'description = "Tells {a} from {b}"',
        "settle_s = 0.5",
        "",
        "[defaults]",
        "current_limit_a = 30.0",
        "stroke_timeout_s = 40.0",
        "",
    ]
    cold = any(r.ambient_c != LAB_C for r in chosen)
    if cold:
        lines[-1:-1] = ["# ambient_c: a climatic chamber's soak on a real bench (hil does not",
                        "# drive one); the simulated bench soaks the EMA itself."]
    for r in chosen:
        amb = ("" if r.ambient_c == LAB_C else  # a name has no sign: "minus20C"
               f"-{'minus' if r.ambient_c < 0 else ''}{abs(r.ambient_c):g}C")
        lines += ["[[case]]", f'name = "nz{r.nz:g}-{r.vdc:g}V{amb}"', f"nz = {r.nz!r}",
                  f"vdc = {r.vdc!r}", *([f"ambient_c = {r.ambient_c!r}"] if cold else []),
                  ""]
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "separating_plan.toml"
    path.write_text("\n".join(lines))
    return path, runs
