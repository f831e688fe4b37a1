"""``hil synth``: measured-like data with a hidden truth, for the discrepancy workflow.

A synthetic run is a plan run on the simulated bench (:func:`hil.bench.execute.execute`)
that differs from ``hil run`` in three ways:

1. **The plant is the truth**: the nominal parameter file (the bench file's
   ``[simulation].params``, by default ``sim_targets/ema/params.toml``) with the chosen
   effects of the library switched on (:mod:`sim_targets.ema.effects`) and errors of
   +-PCT drawn on the physical EMA parameters of :data:`PERTURBED`, the way a real
   actuator differs from its data sheet.
2. **The sensors are imperfect**: the simulated peers measure through the noise,
   offsets and converters of a preset (:mod:`sim_targets.sensors`), so the drivers decode
   noisy frames exactly as they would on hardware.
3. **The log hides the truth.** It has the format of a bench run. Its ``synth`` metadata
   record says that it is synthetic (with the noise preset, the PCT and the seed) but
   never which effect it holds nor any truth value; its ``parameters`` record and its
   attached parameter file are the *nominal* ones, and the bench record names the
   nominal file only. The truth goes to a sidecar, ``<log stem>.truth.json``
   (:func:`truth_path`), which the workflow under test must not read.

Which parameters are perturbed, and why (:data:`PERTURBED`): those in which one actuator
differs from another of the same part number and from its data sheet -- the motor's
resistance, inductance, back-EMF constant and rotor inertia, the transmission's
inertias and nut mass, friction and efficiency. Not perturbed: the ACU firmware's
constants (speed profile, PI gains, thresholds, Hall time-out: software, known exactly),
the pole pairs, gear ratio and screw lead (counted teeth and a ground lead: exact), the
brake torque (it only holds a stopped shaft once the stroke is over), the landing-gear
geometry (on the bench it defines the load demand, which the test prescribes), the
numerics (steps, record interval, the friction regularisation speed, the rms window),
and the bench's own load servo and supply models (the rig, not the unit under test; the
workflow fits the actuator).

Errors are independent and uniform: ``truth = nominal * (1 + u)``, ``u`` in
``[-PCT, +PCT] %``. One physical constraint is kept: the high-load efficiency ``eta_inf``
never exceeds ``eta_0`` (possible above ~9 %; the truth file then says it was capped).

The seed drives everything random: the errors (their own stream) and every sensor
channel's noise (one stream each), so the same plan, options and seed give the same
samples -- the same log byte for byte, apart from the host's clocks (:class:`HostClock`:
the log's start time, on which every log time rests, and the loop's compute times).
"""

from __future__ import annotations

import hashlib
import json
import os
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from drivers.ranges import Range, check_number
from hil.bench.config import SEED_RANGE, BenchConfig
from hil.bench.execute import HostClock, RunOutcome, execute
from sim_targets.ema.tolerance import TOLERANCED, draw

# (section, key) -> why a real actuator's value differs from the nominal one.
PERTURBED = TOLERANCED
PCT_RANGE = Range(0.0, 20.0, unit="%")
TRUTH_FORMAT = 1
SYNTH_RECORD_NOTE = "the truth (effects, parameter values) is not in this log"


class SynthError(ValueError):
    """A bad request: unknown effect, bad value, bad PCT or seed, a real bench, a file in
    the way. Nothing has been written when it is raised."""


@dataclass
class SynthOutcome:
    run: RunOutcome  # the bench run (log path, stroke results)
    truth_path: Path  # the sidecar
    truth: dict[str, Any]  # what the sidecar holds
    truth_params: Any  # the EmaParams the plant ran (read_truth_model rebuilds them)


def truth_path(log_path: str | Path) -> Path:
    """The truth sidecar of a synthetic log: ``run.mcap`` -> ``run.truth.json``."""
    p = Path(log_path)
    return p.with_name(p.stem + ".truth.json") if p.suffix else p.with_name(p.name + ".truth.json")


def parse_effects(specs: list[str] | tuple[str, ...]) -> dict[str, dict[str, float]]:
    """``--effect`` arguments -> {name: {key: value}} with every parameter of each effect
    (its default magnitude unless given). An effect named twice is refused."""
    from sim_targets.ema.effects import EffectError, parse_spec, switched_on

    out: dict[str, dict[str, float]] = {}
    for spec in specs:
        try:
            name, overrides = parse_spec(spec)
        except EffectError as exc:
            raise SynthError(str(exc)) from None
        if name in out:
            raise SynthError(f"--effect {name} is given twice; give it once with all its "
                             "parameters (NAME=key=value,key=value)")
        out[name] = {key: v for (_, key), v in switched_on(name, overrides).items()}
    return out


def check_pct(value: Any) -> float:
    """``--perturb`` as a number in :data:`PCT_RANGE` (a string from the command line)."""
    return _number(value, PCT_RANGE, "--perturb", "pct")


def check_seed(value: Any) -> int:
    return int(_number(value, SEED_RANGE, "--seed", "seed"))


def _number(value: Any, rng: Range, option: str, key: str) -> float:
    if isinstance(value, str):
        try:
            value = int(value) if rng.integer else float(value)
        except ValueError:
            raise SynthError(f"{option} must be a number with {rng.text(key)}, got "
                             f"{value!r}") from None
    return check_number(value, rng, where=option, key=key, error=SynthError)


def draw_errors(nominal, pct: float, seed: int) -> tuple[dict[tuple[str, str], float], bool]:
    """The perturbed values of :data:`PERTURBED` (``{(section, key): value}``) for
    ``pct`` [%] and ``seed``, and whether ``eta_inf`` had to be capped at ``eta_0``."""
    return draw(nominal, pct, seed, b"perturbation")


def truth_model(nominal, effects: dict[str, dict[str, float]],
                errors: dict[tuple[str, str], float]):
    """The plant that makes the data: ``nominal`` with ``errors`` and ``effects`` on."""
    from sim_targets.ema.effects import ALL
    from sim_targets.ema.params import ParameterError

    changes = dict(errors)
    for name, values in effects.items():
        changes.update({(ALL[name].section, k): v for k, v in values.items()})
    try:
        return nominal.with_values(changes, source="hil synth truth (withheld)")
    except ParameterError as exc:  # e.g. a nominal file too close to a bound for the PCT
        raise SynthError(f"the truth model is not valid: {exc}") from None


def synthesize(plan, cfg: BenchConfig, *, log_path: str | Path,
               effects: dict[str, dict[str, float]] | None = None, noise: str = "default",
               perturb_pct: float = 3.0, seed: int = 0, host_clock: HostClock | None = None,
               progress=None) -> SynthOutcome:
    """Run ``plan`` on the simulated bench ``cfg`` with the truth model and sensor noise;
    write the log to ``log_path`` and the truth beside it (:func:`truth_path`).

    ``effects``: from :func:`parse_effects` ({} = none: noise and perturbation only).
    ``noise``: a preset of :data:`sim_targets.sensors.PRESETS`. ``perturb_pct`` [%] and
    ``seed``: see the module docstring. Raises :class:`SynthError` before anything is
    written; if the run itself raises, neither file is left behind.
    """
    from sim_targets.ema import ParameterError, load
    from sim_targets.sensors import PRESETS, SensorNoise

    effects = effects or {}
    if not cfg.simulated:
        raise SynthError(f"hil synth runs on the simulated bench; {cfg.source} has real "
                         "devices")
    if noise not in PRESETS:
        raise SynthError(f"--noise {noise!r} is not a preset; choose one of "
                         f"{', '.join(PRESETS)}")
    pct, seed = check_pct(perturb_pct), check_seed(seed)
    log_path = Path(log_path)
    side = truth_path(log_path)
    for p in (log_path, side):
        if p.exists():
            raise SynthError(f"{p} exists; hil synth never overwrites (choose another --out)")
    try:
        nominal = load(cfg.simulation.params or None)
    except ParameterError as exc:
        raise SynthError(str(exc)) from None
    errors, capped = draw_errors(nominal, pct, seed)
    truth = truth_model(nominal, effects, errors)
    cfg = replace(cfg, simulation=replace(cfg.simulation, noise=noise, seed=seed))
    record = {"synthetic": "True", "noise": noise, "perturb_pct": f"{pct:g}",
              "seed": str(seed), "truth": SYNTH_RECORD_NOTE}
    try:
        run = execute(plan, cfg, pacing="virtual", log_path=log_path, plant_params=truth,
                      extra_metadata={"synth": record}, host_clock=host_clock,
                      progress=progress)
        doc = _truth_doc(plan, cfg, log_path, nominal, effects, errors, capped, pct,
                         SensorNoise(noise, seed, pole_pairs=round(nominal["motor", "pole_pairs"])))
        _write_new(side, json.dumps(doc, indent=2) + "\n")
    except BaseException:
        if log_path.exists() and not side.exists():
            log_path.unlink()  # both files or neither: a log without its truth is no test
        raise
    return SynthOutcome(run, side, doc, truth)


def _truth_doc(plan, cfg: BenchConfig, log_path: Path, nominal, effects, errors, capped,
               pct: float, sensors) -> dict[str, Any]:
    from sim_targets.ema.effects import ALL, OUTSIDE  # the library's, and any outside it

    units = _units(nominal.source)
    return {
        "format": "ema-hil synth truth", "format_version": TRUTH_FORMAT,
        "log": log_path.name, "log_sha256": _sha256(log_path.read_bytes()),
        "plan": {"name": plan.name, "source": str(plan.source),
                 "sha256": _sha256(plan.text.encode())},
        "seed": sensors.seed, "fidelity": cfg.simulation.fidelity,
        "nominal_params": nominal.source,
        "effects": [{"name": name, "section": ALL[name].section,
                     "in_library": name not in OUTSIDE,
                     "description": ALL[name].description,
                     "params": {k: {"value": v, "unit": ALL[name].param(k).unit,
                                    "default": ALL[name].param(k).default,
                                    "off": ALL[name].param(k).off}
                                for k, v in values.items()}}
                    for name, values in effects.items()],
        "perturbation": {
            "pct": pct, "distribution": "independent, uniform: truth = nominal * (1 + u), "
                                        "u in [-pct, +pct] %",
            "eta_inf_capped_at_eta_0": capped,
            "params": {f"{s}.{k}": {"nominal": nominal[s, k], "truth": v,
                                    "error_pct": (v / nominal[s, k] - 1.0) * 100.0
                                    if nominal[s, k] else 0.0,
                                    "unit": units.get((s, k), ""), "why": PERTURBED[s, k]}
                       for (s, k), v in errors.items()}},
        "noise": sensors.describe(),
        # Everything that differs from the nominal file, as EmaParams.with_values takes it
        # (read_truth_model rebuilds the plant from this).
        "truth_values": {**{f"{s}.{k}": v for (s, k), v in errors.items()},
                         **{f"{ALL[n].section}.{k}": v
                            for n, vals in effects.items() for k, v in vals.items()}},
    }


def read_truth(path: str | Path) -> dict[str, Any]:
    """A truth sidecar, checked to be one."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise SynthError(f"{path}: not a readable truth file: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != "ema-hil synth truth":
        raise SynthError(f"{path}: not a hil synth truth file")
    return doc


def read_truth_model(path: str | Path):
    """The plant that made a synthetic log, from its truth sidecar (``EmaParams``)."""
    from sim_targets.ema import load

    doc = read_truth(path)
    values = {tuple(k.split(".", 1)): v for k, v in doc["truth_values"].items()}
    return load(doc["nominal_params"]).with_values(values, source=f"truth of {path}")


def _units(source: str) -> dict[tuple[str, str], str]:
    try:
        doc = tomllib.loads(Path(source).read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return {}
    return {(s, k): e.get("unit", "") for s, t in doc.items() if isinstance(t, dict)
            for k, e in t.items() if isinstance(e, dict)}


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _write_new(path: Path, text: str) -> None:
    """Write ``text`` to a new file ``path`` whole: a temporary, then an atomic link."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    try:
        os.link(tmp, path)  # fails if the path appeared meanwhile: never overwrite
    finally:
        tmp.unlink()
