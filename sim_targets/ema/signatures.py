"""Signatures of the effect library on the six-case plan: which signals each effect moves,
in which strokes and phases, by how much, which effects look alike there and which extra
run separates them (docs/effects.md).

``python -m sim_targets.ema.signatures [--write docs/effects.md] [--json] [--jobs N]``

Every figure comes from plant runs of this package: the six cases of seed 000 section 3.2
(``plans/six_case.toml``: one extension and one retraction each) under the ideal load
``Nz F_1g(x_a)`` and an ideal supply, in the **averaged** fidelity (the switching
kernel gives the same shifts within the tolerance ``tests/test_effects.py`` checks,
and is 40x slower). The bench adds the load servo and the supply model; the signals used
here all exist on the bench too: the ACU's Hall position and speed, its rms phase current,
DC current, bus voltage and V_dem, the drive mode, the supply's own voltage readback and
the rod's position (the LVDT).

The **noise floor** of a cell (stroke x phase x signal) is what +-3 % errors on the
nominal parameters move it by (the workflow must see through them, issue 13): the root
sum square, over :data:`PERTURBED`, of the larger of the +3 % and -3 % shifts, combined
with a resolution floor per signal (:data:`RESOLUTION`). A cell *moves* when the
effect's shift exceeds :data:`MOVES` times its floor.

**Alike**: effect A looks like effect B on a plan when A's shifts, in floor units, are
reproduced by a non-negative combination of the shifts of B's parameters (each at its
default magnitude: a linearisation) to within :data:`ALIKE_RESIDUAL` floor units (root
sum square over all cells). For such a pair the candidate extra runs
(:data:`CANDIDATES`) are simulated with A at its default and B at its fitted values; the
run whose cells differ most (in floor units) is the separating run.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import effects as E
from . import layout as L
from .effect_shifts import write_between
from .params import load
from .simulate import simulate_stroke

SIX_CASES = ((1.0, 28.0), (1.5, 22.0), (1.5, 30.3), (3.5, 20.5), (3.5, 32.2), (3.5, 14.0))
DIRECTIONS = ("extend", "retract")
PHASES = ("start", "ramp", "plateau", "approach", "creep", "stroke")
START_S = 0.3  # the first 0.3 s of a move: the start (breakaway, the lock's travel)
FIDELITY = "averaged"
T_MAX = 60.0  # [s] the limit case's timeout in plans/six_case.toml

# Nominal parameters drawn +-3 % (the physical ones: motor, friction, efficiency,
# transmission, the leg).
PERTURBED = (("motor", "phase_resistance"), ("motor", "ke"), ("motor", "phase_inductance"),
             ("motor", "rotor_inertia"), ("friction", "coulomb_torque"),
             ("friction", "viscous"), ("efficiency", "eta_0"), ("efficiency", "eta_inf"),
             ("efficiency", "sigma_f"), ("transmission", "screw_lead"),
             ("kinematics", "leg_mass"))
PERTURB = 0.03

# signal -> (unit, resolution floor, description)
SIGNALS = {
    "i_rms": ("A", 0.02, "rms phase current (ACU)"),
    "i_dc": ("A", 0.02, "DC current into the bridge (ACU)"),
    "speed": ("rpm", 2.0, "ACU speed in the direction of motion"),
    "v_dem": ("V", 0.02, "V_dem, the PI's demand"),
    "grounded": ("%", 0.5, "share of time in Grounded Mode"),
    "v_drop": ("V", 0.01, "supply readback minus ACU bus voltage"),
    "x_gap": ("mm", 0.01, "rod (LVDT) minus ACU position"),
    "x_lag": ("mm", 0.02, "ACU position behind the nominal run's, at the same time"),
    "time": ("s", 0.01, "stroke time"),
    "energy": ("J", 1.0, "energy drawn from the bus over the stroke"),
    "pulse_end": ("mm", 1.0, "rod position where Grounded/CDM pulsing ends (extension)"),
}
RESOLUTION = {k: v[1] for k, v in SIGNALS.items()}
PER_PHASE = ("i_rms", "i_dc", "speed", "v_dem", "grounded", "v_drop", "x_gap", "x_lag")
PER_STROKE = ("time", "energy", "pulse_end")
MOVES = 3.0  # a cell moves when |shift| > 3 floors
ALIKE_RESIDUAL = 10.0  # floor units (root sum square over all cells)

# Parameter columns of the identification: each parameter at its default magnitude, the
# effect's others off. Not fitted: the lock's travel (a shape parameter, kept at its
# default) and the friction's temperature, which is a condition of the run (the
# ambient a plan would set), not a property to fit: at one temperature it only rescales
# the Coulomb and viscous terms the fit already has.
PROBE: dict[tuple[str, str], float] = {}
SKIP_PARAMS = {("lock", "travel_mm"), ("friction", "temperature_c")}
VISIBLE = 3  # an effect is visible on the plan when it moves at least this many cells

# Extra runs the bench can run, as plan cases: (label, nz, vdc, direction, ambient_c);
# at another ambient than the lab's both models are soaked there (a plan's ambient_c:
# effects.at_ambient moves the copper, magnet and bearing temperatures alike).
CANDIDATES = (
    ("retraction at Nz 1, 14 V", 1.0, 14.0, "retract", E.AMBIENT_C),
    ("retraction at Nz 1, 32.2 V", 1.0, 32.2, "retract", E.AMBIENT_C),
    ("extension at Nz 1, 14 V", 1.0, 14.0, "extend", E.AMBIENT_C),
    ("retraction at Nz 0.5, 28 V", 0.5, 28.0, "retract", E.AMBIENT_C),
    ("extension at Nz 0.5, 28 V", 0.5, 28.0, "extend", E.AMBIENT_C),
    ("extension at Nz 2.5, 28 V", 2.5, 28.0, "extend", E.AMBIENT_C),
    ("retraction at Nz 1, 28 V, ambient -20 C", 1.0, 28.0, "retract", -20.0),
)


def soaked(values: dict[tuple[str, str], float], ambient_c: float
           ) -> dict[tuple[str, str], float]:
    """Parameter ``values`` (changes over the nominal file) at ``ambient_c``, as
    effects.at_ambient moves them: each part's temperature by ``ambient_c - 20``."""
    if ambient_c == E.AMBIENT_C:
        return dict(values)
    out = dict(values)
    for name, key in E.AMBIENT_PARTS:
        k = (E.EFFECTS[name].section, key)
        out[k] = values.get(k, E.EFFECTS[name].param(key).off) + ambient_c - E.AMBIENT_C
    return out


@dataclass(frozen=True)
class Run:
    """What one stroke is reduced to: ``cells[(phase, signal)]`` and the ACU position
    trace (for the lag against the nominal run)."""

    cells: dict[tuple[str, str], float]
    x_acu: np.ndarray
    direction: str


def phases_of(tr: dict[str, np.ndarray]) -> np.ndarray:
    """Phase of each sample: start (first 0.3 s of the move), ramp, plateau, approach,
    creep; '' outside the move."""
    moving = (tr["acu_mode"] == L.ACU_MOVE_DOWN) | (tr["acu_mode"] == L.ACU_MOVE_UP)
    d = np.abs(tr["speed_demand_rpm"])
    out = np.full(d.size, "", dtype=object)
    idx = np.flatnonzero(moving)
    if not idx.size:
        return out
    peak = d[idx].max()
    i_peak = int(idx[np.argmax(d[idx] >= 0.995 * peak)])
    creep = d[idx].min()
    n = np.arange(d.size)
    out[moving & (n < i_peak)] = "ramp"
    out[moving & (d >= 0.995 * peak)] = "plateau"
    after = moving & (n > i_peak) & (d < 0.995 * peak)
    out[after] = "approach"
    out[after & (d <= creep * 1.001 + 1.0)] = "creep"
    t0 = tr["t_s"][idx[0]]
    out[moving & (tr["t_s"] < t0 + START_S)] = "start"
    return out


def reduce(tr: dict[str, np.ndarray], direction: str, x_nominal: np.ndarray | None) -> Run:
    """A stroke's trace -> its cells."""
    sign = 1.0 if direction == "extend" else -1.0
    ph = phases_of(tr)
    x = tr["acu_position_mm"]
    lag = np.zeros_like(x)
    if x_nominal is not None:
        n = min(x.size, x_nominal.size)
        lag[:n] = sign * (x_nominal[:n] - x[:n])
        if x.size > n:
            lag[n:] = sign * (x_nominal[-1] - x[n:])
    series = {
        "i_rms": tr["phase_current_arms"], "i_dc": tr["dc_current_a"],
        "speed": sign * tr["speed_measured_rpm"], "v_dem": tr["v_dem_v"],
        "grounded": 100.0 * (tr["drive_mode"] == L.DRIVE_GROUNDED),
        "v_drop": tr["supply_voltage_v"] - tr["vdc_avg_v"],
        "x_gap": tr["rod_position_mm"] - x, "x_lag": lag,
    }
    cells: dict[tuple[str, str], float] = {}
    for p in PHASES[:-1]:
        m = ph == p
        for s in PER_PHASE:
            cells[(p, s)] = float(series[s][m].mean()) if m.any() else 0.0
    moving = ph != ""
    dt = float(np.median(np.diff(tr["t_s"]))) if tr["t_s"].size > 1 else 1e-3
    cells[("stroke", "time")] = float(moving.sum() * dt)
    power = tr["vdc_avg_v"] * tr["dc_current_a"]
    cells[("stroke", "energy")] = float(np.sum(power[moving]) * dt)
    plat_g = np.flatnonzero((ph == "plateau") & (tr["drive_mode"] == L.DRIVE_GROUNDED))
    cells[("stroke", "pulse_end")] = (float(tr["rod_position_mm"][plat_g[-1]])
                                      if direction == "extend" and plat_g.size else 0.0)
    return Run(cells, x, direction)


def _simulate(args) -> tuple[dict, np.ndarray]:
    values, nz, vdc, direction, x_nominal = args
    prm = load().with_values(values) if values else load()
    r = simulate_stroke(prm, nz=nz, vdc=vdc, direction=direction, fidelity=FIDELITY,
                        t_max=T_MAX)
    run = reduce(r.trace, direction, x_nominal)
    return run.cells, run.x_acu


class Runner:
    """Runs strokes (in ``jobs`` processes) for parameter changes ``values`` (a dict of
    ``{(section, key): value}``) and caches the nominal runs the lag is measured against."""

    def __init__(self, jobs: int = 1):
        self.jobs = jobs
        self.pool = ProcessPoolExecutor(jobs) if jobs > 1 else None
        self._nominal: dict[tuple, Run] = {}

    def close(self) -> None:
        if self.pool:
            self.pool.shutdown()

    def nominal(self, strokes, base: dict | None = None) -> list[Run]:
        key = tuple(strokes), tuple(sorted((base or {}).items()))
        if key not in self._nominal:
            self._nominal[key] = self.many([(base or {}, s) for s in strokes], None)
        return self._nominal[key]

    def many(self, jobs, nominal: list[Run] | None) -> list[Run]:
        """``jobs``: list of (values, (nz, vdc, direction))."""
        args = [(v, nz, vdc, d, nominal[i].x_acu if nominal else None)
                for i, (v, (nz, vdc, d)) in enumerate(jobs)]
        res = list(self.pool.map(_simulate, args)) if self.pool else [_simulate(a) for a in args]
        return [Run(c, x, a[3]) for (c, x), a in zip(res, args, strict=True)]


def six_case_strokes():
    return [(nz, vdc, d) for nz, vdc in SIX_CASES for d in DIRECTIONS]


def stroke_label(nz, vdc, direction) -> str:
    return f"{'E' if direction == 'extend' else 'R'} {nz:g}/{vdc:g}V"


def shifts(runs: list[Run], nominal: list[Run]) -> np.ndarray:
    """Cell shifts, stroke-major, as one vector (layout of :func:`cell_index`)."""
    return np.array([[r.cells[c] - n.cells[c] for c in CELLS] for r, n in
                     zip(runs, nominal, strict=True)]).ravel()


CELLS = tuple([(p, s) for p in PHASES[:-1] for s in PER_PHASE]
              + [("stroke", s) for s in PER_STROKE])


def floors(runner: Runner, strokes, base: dict | None = None) -> np.ndarray:
    """Noise floor of every cell: +-3 % on each perturbed parameter (root sum square of
    the larger shift), with the resolution floor."""
    base = base or {}
    nominal = runner.nominal(strokes, base)
    prm = load()
    jobs, keys = [], []
    for key in PERTURBED:
        for f in (1.0 + PERTURB, 1.0 - PERTURB):
            keys.append(key)
            jobs += [({**base, key: prm[key] * f}, s) for s in strokes]
    runs = runner.many(jobs, nominal * (2 * len(PERTURBED)))
    n = len(strokes)
    sq = np.zeros(n * len(CELLS))
    for k in range(len(PERTURBED)):
        up = shifts(runs[2 * k * n:(2 * k + 1) * n], nominal)
        dn = shifts(runs[(2 * k + 1) * n:(2 * k + 2) * n], nominal)
        sq += np.maximum(np.abs(up), np.abs(dn)) ** 2
    res = np.tile([RESOLUTION[s] for _, s in CELLS], n)
    return np.sqrt(sq + res**2)


def columns(name: str) -> list[tuple[tuple[str, str], float, float]]:
    """The identification columns of an effect: (key, probe value, off value)."""
    eff = E.EFFECTS[name]
    out = []
    for par in eff.params:
        if (name, par.key) in SKIP_PARAMS:
            continue
        probe = PROBE.get((name, par.key), par.default)
        if probe != par.off:
            out.append(((eff.section, par.key), probe, par.off))
    return out


def column_values(name: str, key: tuple[str, str]) -> dict:
    """Effect ``name`` with only the column ``key`` on, at its probe value (shape
    parameters such as the lock's travel at their defaults)."""
    vals = E.switched_on(name)
    for k, probe, off in columns(name):
        vals[k] = probe if k == key else off
    return vals


def effect_values(name: str, scale: dict | None = None) -> dict:
    """Parameter values of effect ``name``: its defaults, or each column's off value plus
    ``scale[key]`` times (probe - off) when ``scale`` is given."""
    vals = E.switched_on(name)
    if scale is not None:
        for key, probe, off in columns(name):
            vals[key] = off + scale.get(key, 0.0) * (probe - off)
            if vals[key] != off:
                lo, hi = E.EFFECTS[name].param(key[1]).bounds.lo, \
                    E.EFFECTS[name].param(key[1]).bounds.hi
                vals[key] = min(max(vals[key], lo), hi)
    return vals


def nnls(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """Non-negative least squares ``a c ~ b`` (a few columns: active-set by brute force
    over the column subsets). Returns (c, residual norm)."""
    m = a.shape[1]
    best = (np.zeros(m), float(np.linalg.norm(b)))
    for mask in range(1, 1 << m):
        cols = [j for j in range(m) if mask >> j & 1]
        c, *_ = np.linalg.lstsq(a[:, cols], b, rcond=None)
        if np.any(c < 0):
            continue
        full = np.zeros(m)
        full[cols] = c
        r = float(np.linalg.norm(a @ full - b))
        if r < best[1]:
            best = (full, r)
    return best


def compute(jobs: int = 1, progress=None) -> dict:
    """Every figure of the signature table (see the module docstring)."""
    say = progress or (lambda _msg: None)
    runner = Runner(jobs)
    try:
        strokes = six_case_strokes()
        nominal = runner.nominal(strokes)
        say("noise floor (+-3 % on the nominal parameters)")
        fl = floors(runner, strokes)
        say("effects at their default magnitude")
        names = list(E.EFFECTS)
        runs = runner.many([(E.switched_on(n), s) for n in names for s in strokes],
                           nominal * len(names))
        n = len(strokes)
        z = {nm: shifts(runs[i * n:(i + 1) * n], nominal) for i, nm in enumerate(names)}
        say("parameter columns")
        cols = {nm: columns(nm) for nm in names}
        col_jobs = [(nm, key) for nm in names for key, _, _ in cols[nm]]
        col_runs = runner.many([(column_values(nm, key), s) for nm, key in col_jobs
                                for s in strokes], nominal * len(col_jobs))
        zc = {job: shifts(col_runs[i * n:(i + 1) * n], nominal) / fl
              for i, job in enumerate(col_jobs)}
        result = {"strokes": [stroke_label(*s) for s in strokes], "cells": CELLS,
                  "floor": fl, "shift": z, "effects": {}}
        for nm in names:
            zn = z[nm] / fl
            result["effects"][nm] = {"z": zn, "moves": int(np.sum(np.abs(zn) > MOVES))}
        say("alike pairs")
        pairs = []
        for a in names:
            for b in names:
                if a == b:
                    continue
                mat = np.stack([zc[(b, key)] for key, _, _ in cols[b]], axis=1)
                c, res = nnls(mat, result["effects"][a]["z"])
                norm = float(np.linalg.norm(result["effects"][a]["z"]))
                pairs.append({"a": a, "b": b, "residual": res, "norm": norm,
                              "fit": {f"{k[0]}.{k[1]}": cols[b][j][2] + c[j]
                                      * (cols[b][j][1] - cols[b][j][2])
                                      for j, (k, _, _) in enumerate(cols[b])},
                              "scale": {cols[b][j][0]: float(c[j]) for j in range(len(c))}})
        alike = [p for p in pairs if p["residual"] < ALIKE_RESIDUAL
                 and result["effects"][p["a"]]["moves"] >= VISIBLE]
        result["pairs"] = pairs
        result["alike"] = alike
        say(f"separating runs for {len(alike)} alike pair(s)")
        result["separations"] = [separate(runner, p) for p in alike]
        return result
    finally:
        runner.close()


def separate(runner: Runner, pair: dict) -> dict:
    """Score each candidate run: A at its default against B at its fitted values, in the
    candidate's own floor units (root sum square over its cells)."""
    out = []
    for label, nz, vdc, d, ambient_c in CANDIDATES:
        s = [(nz, vdc, d)]
        base = soaked({}, ambient_c)  # the run's condition applies to every model
        nominal = runner.nominal(s, base)
        fl = floors(runner, s, base)
        va = soaked(E.switched_on(pair["a"]), ambient_c)
        vb = soaked(effect_values(pair["b"], pair["scale"]), ambient_c)
        ra, rb = runner.many([(va, s[0]), (vb, s[0])], nominal * 2)
        dz = (shifts([ra], nominal) - shifts([rb], nominal)) / fl
        k = int(np.argmax(np.abs(dz)))
        out.append({"run": label, "score": float(np.linalg.norm(dz)),
                    "cell": f"{CELLS[k][0]} {CELLS[k][1]}", "cell_z": float(dz[k])})
    out.sort(key=lambda r: -r["score"])
    return {"a": pair["a"], "b": pair["b"], "runs": out}


# --- the table ---------------------------------------------------------------------------

BEGIN = "<!-- signatures:begin (python -m sim_targets.ema.signatures --write docs/effects.md) -->"
END = "<!-- signatures:end -->"
TOP_GROUPS = 6  # rows per effect in the signature table


def _fmt(v: float, unit: str) -> str:
    a = abs(v)
    digits = 0 if a >= 100 else (1 if a >= 10 else (2 if a >= 0.1 else 3))
    return f"{v:+.{digits}f} {unit}".replace("+-", "-")


def groups(res: dict, name: str) -> list[dict]:
    """The moved cells of effect ``name`` grouped by (direction, phase, signal): the cases
    where the cell moves, the range of its shift, the largest |z|."""
    z, sh, strokes, cells = res["effects"][name]["z"], res["shift"][name], res["strokes"], \
        res["cells"]
    nc = len(cells)
    out: dict[tuple, dict] = {}
    for k in np.flatnonzero(np.abs(z) > MOVES):
        s, c = divmod(int(k), nc)
        label = strokes[s]
        key = (label[0], cells[c][0], cells[c][1])
        g = out.setdefault(key, {"dir": "extension" if label[0] == "E" else "retraction",
                                 "phase": cells[c][0], "signal": cells[c][1], "cases": [],
                                 "lo": math.inf, "hi": -math.inf, "z": 0.0})
        g["cases"].append(label[2:])
        g["lo"], g["hi"] = min(g["lo"], sh[k]), max(g["hi"], sh[k])
        g["z"] = max(g["z"], abs(float(z[k])))
    return sorted(out.values(), key=lambda g: -g["z"])


def markdown(res: dict) -> str:
    """The signature table, the alike pairs and their separating runs, as markdown."""
    lines = [
        "Shifts against the nominal model at each effect's default magnitude, on the six-case",
        "plan (`E`/`R` = extension/retraction, `Nz/V`), plant level, ideal load, averaged",
        f"fidelity. `x floor`: the shift over the cell's noise floor (+-{PERTURB:.0%} on the",
        f"nominal parameters); a cell is listed when it exceeds {MOVES:g} floors. Phases:",
        f"start (first {START_S:g} s of the move), ramp, plateau, approach, creep, and the whole",
        "stroke. Signals:",
        "",
    ]
    lines += [f"- `{k}` [{u}]: {d}" for k, (u, _, d) in SIGNALS.items()]
    lines += ["", "| effect (default) | moved cells | stroke | phase | signal | cases | shift |"
              " x floor |", "|---|---|---|---|---|---|---|---|"]
    for name, eff in E.EFFECTS.items():
        gs = groups(res, name)
        dflt = ", ".join(f"{p.key} = {p.default:g} {p.unit}".replace(" -", "")
                         for p in eff.params if p.default != p.off)
        head = f"**{name}** ({dflt})"
        moves = res["effects"][name]["moves"]
        if not gs:
            lines.append(f"| {head} | {moves} | - | - | - | - | below the floor | - |")
        for i, g in enumerate(gs[:TOP_GROUPS]):
            unit = SIGNALS[g["signal"]][0]
            shift = (_fmt(g["lo"], unit) if math.isclose(g["lo"], g["hi"], rel_tol=0.05)
                     else f"{_fmt(g['lo'], unit)} .. {_fmt(g['hi'], unit)}")
            cases = "all" if len(g["cases"]) == len(SIX_CASES) else ", ".join(g["cases"])
            lines.append(f"| {head if i == 0 else ''} | {moves if i == 0 else ''} | {g['dir']} |"
                         f" {g['phase']} | `{g['signal']}` | {cases} | {shift} | {g['z']:.0f} |")
    lines += ["", f"**Pairs that look alike** (A's shifts reproduced by B's parameters to within "
              f"{ALIKE_RESIDUAL:g} floor units, root sum square over all "
              f"{len(res['cells']) * len(res['strokes'])} cells), and the extra run that "
              "separates them (A at its default, B at its fitted values; score: root sum square"
              " of the difference in that run's floor units; the largest cell):", "",
              "| hidden A | mimicked by B | residual | B fitted | separating run | score |"
              " largest cell |", "|---|---|---|---|---|---|---|"]
    for sep in res["separations"]:
        pair = next(p for p in res["alike"] if p["a"] == sep["a"] and p["b"] == sep["b"])
        fit = ", ".join(f"{k.split('.', 1)[1]} = {v:.3g}" for k, v in pair["fit"].items()
                        if v != 0)
        best = sep["runs"][0]
        lines.append(f"| {sep['a']} | {sep['b']} | {pair['residual']:.1f} | {fit} |"
                     f" {best['run']} | {best['score']:.1f} | {best['cell']}"
                     f" ({best['cell_z']:+.1f}) |")
        for r in sep["runs"][1:]:
            lines.append(f"| | | | | {r['run']} | {r['score']:.1f} | {r['cell']}"
                         f" ({r['cell_z']:+.1f}) |")
    faint = [(n, e["moves"]) for n, e in res["effects"].items() if e["moves"] < VISIBLE]
    if faint:
        # Not tried as the hidden A of a pair: on this plan they hide inside the floor.
        lines += ["", f"Below the plan's sight (fewer than {VISIBLE} moved cells, so not tried "
                  "as a hidden effect above): "
                  + "; ".join(f"{n} ({m} cell{'s' if m != 1 else ''})" for n, m in faint)
                  + "."]
    near = sorted((p for p in res["pairs"] if ALIKE_RESIDUAL <= p["residual"]
                   < 2 * ALIKE_RESIDUAL and res["effects"][p["a"]]["moves"] >= VISIBLE),
                  key=lambda p: p["residual"])
    if near:
        lines += ["", "Closest of the pairs that do not look alike (residual between "
                  f"{ALIKE_RESIDUAL:g} and {2 * ALIKE_RESIDUAL:g}): "
                  + "; ".join(f"{p['a']} by {p['b']} {p['residual']:.1f} (of "
                              f"{p['norm']:.0f})" for p in near) + "."]
    return "\n".join(lines) + "\n"


def write_into(path: Path, table: str) -> None:
    """Replace the text between the signature markers of ``path`` with ``table``."""
    write_between(path, BEGIN, END, table)


def to_json(res: dict) -> dict:
    """The figures as plain JSON (cells by name)."""
    def cell_dict(vec):
        nc = len(res["cells"])
        return {f"{res['strokes'][k // nc]} {res['cells'][k % nc][0]} "
                f"{res['cells'][k % nc][1]}": float(vec[k]) for k in range(len(vec))}
    return {
        "fidelity": FIDELITY, "cases": SIX_CASES, "perturbation": PERTURB,
        "floor": cell_dict(res["floor"]),
        "effects": {n: {"moves": e["moves"], "shift": cell_dict(res["shift"][n]),
                        "groups": groups(res, n)} for n, e in res["effects"].items()},
        "pairs": [{k: v for k, v in p.items() if k != "scale"} for p in res["pairs"]],
        "separations": res["separations"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_targets.ema.signatures",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", type=Path, metavar="MD",
                    help="write the table between the signature markers of this file "
                         "(docs/effects.md)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--jobs", type=int, default=1, help="processes to run strokes in")
    args = ap.parse_args(argv)
    res = compute(args.jobs, progress=lambda m: print(m, file=sys.stderr, flush=True))
    if args.json:
        print(json.dumps(to_json(res), indent=1, default=float))
        return 0
    table = markdown(res)
    if args.write:
        write_into(args.write, table)
        print(f"wrote the signature table into {args.write}", file=sys.stderr)
    else:
        print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
