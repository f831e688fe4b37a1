"""The recovery sweep: hide an effect in synthetic six-case data, run the workflow, and
score what it found against the truth (issue 13's proof). It lives in ``hil.cli``, the
one layer that may drive both the simulated bench and the analysis.

``python -m hil.cli.recovery [--effects all|a,b] [--seeds N] [--first K]
[--plan PLAN] [--out DIR] [--jobs J] [--markdown]``

Per (effect, seed): ``hil synth`` (default noise, +-3 % errors on the other parameters,
averaged plant: dozens of runs), then :func:`hil.analysis.discrepancy.run.run` with the
nominal model, then three figures:

* ``named``: the verdict is ``effect`` with the truth's name (or ``none`` when nothing
  was hidden; for an effect outside the library, ``unexplained`` with its first region
  where the effect acts, :func:`located`; ``--effects all`` is the library's).
  ``ambiguous`` with the truth among the rivals counts only once the separating plan
  the workflow wrote, synthesised with the same truth (effect, magnitude, seed), gives
  ``effect`` with its name (:func:`resolve`); the figures below are then the separating
  run's.
* ``param_error``: relative error of the effect's **magnitude** (:func:`magnitude`): one
  physical number per effect, because an effect with several parameters (friction's
  Coulomb, viscous and breakaway torques) can trade them against each other on a plan and
  still be right about what the plan sees.
* ``shrink``: the held-out RMSE of the signal the effect moves
  (:data:`~hil.analysis.discrepancy.run.EFFECT_SIGNAL`) removed by the new model; where
  that is a current or a speed by travel, the same signal by time is shown beside it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

W_REF_RPM = 5000.0
PARAM_TOLERANCE = 0.25  # the refit magnitude within 25 % of the truth
SHRINK_MIN = 0.5  # held-out RMSE of the effect's signal at least halved


def magnitude(effect: str, p: dict[str, float]) -> float:
    """The one number an effect's strength is judged by, in its physical unit."""
    w = W_REF_RPM * math.pi / 30.0
    return {
        "lock": lambda: p["unlock_force_n"] * p.get("travel_mm", 4.0),  # work [N mm]
        "winding_temperature": lambda: p["t_winding_c"] - 20.0,  # rise [K]
        "magnet_temperature": lambda: p["t_magnet_c"] - 20.0,  # rise [K]
        # extra torque at 5000 rpm [N m]
        "friction": lambda: p["coulomb_nm"] + p["viscous_nms"] * w,
        "backdrive_efficiency": lambda: 1.0 - p["ratio"],
        "iron_loss": lambda: p["hysteresis_w"] + p["eddy_w"],  # [W] at 5000 rpm
        # drop of a conducting pair at 10 A [V]
        "inverter_drop": lambda: 2.0 * (p["u_th_v"] + 10.0 * p["r_on_ohm"]),
        "source_resistance": lambda: p["r_source_ohm"],
        "backlash": lambda: p["backlash_mm"],
        "hall_offset": lambda: p["offset_deg"],
    }[effect]()


@dataclass
class Outcome:
    effect: str  # "none": nothing hidden
    seed: int
    verdict: str
    named: str | None
    rivals: list[str]
    named_right: bool
    param_error: float  # relative, nan when not named
    shrink: float  # fraction, nan when not named
    recovered: bool
    wall_s: float
    # ambiguous: the separating run's verdict and named effect (None when not run)
    resolved: str | None = None
    resolved_named: str | None = None
    # the same signal compared by time, where the effect's is by travel (nan otherwise):
    # shown beside it, not judged (hil.analysis.discrepancy.run.EFFECT_SIGNAL says why)
    shrink_by_time: float = math.nan

    def row(self) -> str:
        got = self.named or (" / ".join(self.rivals) if self.rivals else "-")
        if self.resolved is not None:
            got += f"; separating plan: {self.resolved} {self.resolved_named or ''}".rstrip()
        pe = "-" if math.isnan(self.param_error) else f"{100 * self.param_error:+.0f} %"
        sh = "-" if math.isnan(self.shrink) else f"{100 * self.shrink:.0f} %"
        if not math.isnan(self.shrink_by_time):
            sh += f" (by time {100 * self.shrink_by_time:.0f} %)"
        return (f"| {self.effect} | {self.seed} | {self.verdict} | {got} | {pe} | {sh} | "
                f"{'yes' if self.recovered else 'NO'} |")


def synth_log(effect: str, seed: int, plan: str, d: Path) -> Path:
    """``hil synth`` of ``plan`` with ``effect`` hidden (averaged plant, default noise,
    +-3 %, ``seed``) into ``d``/synth.mcap (kept: a second call reuses it)."""
    from dataclasses import replace

    from hil.bench.config import load_bench
    from hil.bench.synth import parse_effects, synthesize
    from hil.plans.plan_file import load_plan

    d.mkdir(parents=True, exist_ok=True)
    log = d / "synth.mcap"
    if not log.exists():
        cfg = load_bench(None)
        cfg = replace(cfg, simulation=replace(cfg.simulation, fidelity="averaged"))
        effects = parse_effects([] if effect == "none" else [effect])
        synthesize(load_plan(plan), cfg, log_path=log, effects=effects, seed=seed)
    return log


def synth_and_run(effect: str, seed: int, plan: str, d: Path):
    """:func:`synth_log`, then the workflow on it into ``d``/disc. Returns the workflow's
    result and the truth."""
    from hil.analysis.discrepancy.run import run
    from hil.bench.synth import read_truth, truth_path

    log = synth_log(effect, seed, plan, d)
    return run([log], out=d / "disc", confirm=False), read_truth(truth_path(log))


def located(effect: str, truth: dict, verdict) -> bool:
    """An effect outside the library (:data:`~sim_targets.ema.effects.OUTSIDE`) is found
    when the verdict is ``unexplained`` and its first region is where the effect acts:
    for the friction band, the bin of rod travel that holds the whole band."""
    import re

    if verdict.verdict != "unexplained" or not verdict.remaining:
        return False
    (hidden,) = [e for e in truth["effects"] if e["name"] == effect]
    par = {k: float(x["value"]) for k, x in hidden["params"].items()}
    if effect == "friction_band":
        m = re.search(r"rod at (\d+)-(\d+) mm", verdict.remaining[0].name)
        return bool(m) and float(m[1]) <= par["from_mm"] and par["to_mm"] <= float(m[2])
    raise ValueError(f"no location rule for the outside effect {effect!r}")


def resolve(effect: str, seed: int, res, d: Path):
    """An ``ambiguous`` result: its separating plan synthesised with the same truth and
    seed, and the workflow's result on that log (or None without a plan)."""
    if not res.separating_plan:
        return None
    return synth_and_run(effect, seed, res.separating_plan, d / "separating")[0]


def one(effect: str, seed: int, plan: str, out: str) -> Outcome:
    import time

    from hil.analysis.discrepancy.run import EFFECT_SIGNAL
    from sim_targets.ema.effects import OUTSIDE

    t0 = time.perf_counter()
    d = Path(out) / f"{effect}-{seed}"
    res, truth = synth_and_run(effect, seed, plan, d)
    v = res.ident.verdict
    if effect == "none" or effect in OUTSIDE:  # nothing to name: none, or unexplained there
        right = v.verdict == "none" if effect == "none" else located(effect, truth, v)
        return Outcome(effect, seed, v.verdict, v.effect, v.rivals, right, math.nan,
                       math.nan, right, time.perf_counter() - t0)
    resolved = resolved_named = None
    if v.verdict == "ambiguous" and effect in v.rivals:
        again = resolve(effect, seed, res, d)
        if again is not None:
            resolved, resolved_named = again.ident.verdict.verdict, again.ident.verdict.effect
            if resolved == "effect":
                res = again  # the figures are the separating run's
    right = res.ident.verdict.verdict == "effect" and res.ident.verdict.effect == effect
    pe = sh = sh_t = math.nan
    if right:
        (hidden,) = [e for e in truth["effects"] if e["name"] == effect]
        m_true = magnitude(effect, {k: float(x["value"]) for k, x in hidden["params"].items()})
        pe = magnitude(effect, res.params) / m_true - 1.0 if m_true else math.nan
        sh = res.gap.shrink(EFFECT_SIGNAL[effect]) if res.gap else math.nan
        by_time = EFFECT_SIGNAL[effect].removesuffix(", by travel")
        if res.gap and by_time != EFFECT_SIGNAL[effect]:
            sh_t = res.gap.shrink(by_time)
    ok = right and abs(pe) <= PARAM_TOLERANCE and sh >= SHRINK_MIN
    return Outcome(effect, seed, v.verdict, v.effect, v.rivals, right, pe, sh, ok,
                   time.perf_counter() - t0, resolved, resolved_named, sh_t)


def main(argv: list[str] | None = None) -> int:
    from sim_targets.ema.effects import EFFECTS

    ap = argparse.ArgumentParser(prog="python -m hil.cli.recovery",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--effects", default="all", help="comma-separated, 'all', or 'none'")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first", type=int, default=0, help="first seed")
    ap.add_argument("--plan", default="plans/six_case.toml")
    ap.add_argument("--out", default="recovery")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    names = (["none", *EFFECTS] if args.effects == "all" else args.effects.split(","))
    jobs = [(e, s, args.plan, args.out) for e in names
            for s in range(args.first, args.first + args.seeds)]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as ex:
        results = list(ex.map(one, *zip(*jobs, strict=True)))
    if args.json:
        print(json.dumps([asdict(r) for r in results], default=str))
    else:
        print("| hidden | seed | verdict | named | magnitude error | shrink | recovered |")
        print("|---|---|---|---|---|---|---|")
        for r in results:
            print(r.row())
    return 0 if all(r.recovered for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
