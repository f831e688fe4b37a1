"""``hil replay``: re-simulate a recorded run open loop and compare it with the record.

For each stroke of a run log (docs/log-format.md), the EMA plant is driven with what was
recorded, as seed 000 (Fig. 7-10) and seed 001 section 3.3 did with "the same inputs":

* the **supply voltage as measured** at the ACU (``/ema/state.vdc_v``);
* the **load force as measured** by the load cell (``/load/force.actual_n``), applied to
  the EMA rod with the bench's inertia (no landing-gear leg on the bench);
* the **ACU command**: the move request at the recorded time of the stroke's start.

The plant's outputs are then compared with the recorded ones, time-aligned tick by tick:
rod position, motor speed, rms phase current and DC bus current. For each signal the
comparison gives the RMSE, the largest error, the correlation, and *where* the error
sits: the phase of the stroke (ramp, plateau, approach, creep), the time window and the
drive mode at the largest error, and the RMSE per phase and per drive mode.

That is the replay for any log, real or simulated. Its inputs are measured, so a replay
of a simulated run is not bit-exact: the load cell
is read as its average over each tick (the rod's impulse is exact, its shape inside the
tick is not), quantised to 0.5 N; the ACU reports the bus voltage (and current) as means
over each 10 ms frame; and the CAN
frames quantise the outputs (0.01 mm, 1 rpm, 0.01 A). The ACU reports its Hall count and
its Hall-timed speed, and those are what the model's are compared with; a stroke that
starts where the last one braked is started from the recorded count, which places the
rotor only within one Hall edge (0.017 mm), so the first edges of the ramp and the
approach come at slightly different times. The self-consistency figures in the tests and
the issue notes measure what that costs: the retraction's plateau is reproduced to CAN
resolution, its ramp and approach to ~30 rpm; an extension, whose Grounded/CDM pulsing is
a limit cycle that amplifies any difference, only for its first ~1 s.
:func:`replay_commanded` is the complete-input replay of a simulated run: the whole
world re-run from the recorded commands, which reproduces every tick to the resolution
of the frames.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil.analysis.records import RecordedStroke, RecordError, intact_log, recorded_strokes
from hil.logs.reader import iter_messages, iter_raw
from hil.logs.schemas import REPLAY_TOPICS
from hil.logs.writer import RunLog, encode_message, finite
from sim_targets.ema.effects import AMBIENT_C

SIGNALS = {  # compared signal -> (recorded field, unit)
    "position_mm": ("position_mm", "mm"),
    "speed_rpm": ("speed_rpm", "rpm"),
    "phase_current_arms": ("phase_current_arms", "A rms"),
    "idc_a": ("idc_a", "A"),
}
PHASES = ("ramp", "plateau", "approach", "creep", "end")
COPIED_TOPICS = ("/ema/state", "/load/force", "/supply", "/case", "/verdict", "/events")


class ReplayError(RecordError):
    """The run cannot be re-run (a simulated run's commands are missing, or its model)."""


@dataclass
class StrokeReplay:
    stroke: RecordedStroke
    model: dict[str, np.ndarray]  # signal -> per-tick model values
    signals: dict[str, dict] = field(default_factory=dict)  # signal -> comparison

    def as_dict(self) -> dict:
        s = self.stroke
        return {"case": s.case, "stroke": s.direction, "nz": s.nz, "complete": s.complete,
                "ticks": int(s.t.size), "signals": self.signals}


@dataclass
class ReplayResult:
    log: Path
    params: str
    fidelity: str
    strokes: list[StrokeReplay]
    complete: bool  # the log had its summary (False: a crashed run, recovered part only)
    warnings: list[str] = field(default_factory=list)
    out: Path | None = None  # the comparison MCAP, if written
    wall_s: float = 0.0

    def as_dict(self) -> dict:
        return {"log": str(self.log), "params": self.params, "fidelity": self.fidelity,
                "complete": self.complete, "warnings": self.warnings,
                "out": str(self.out) if self.out else None, "wall_s": self.wall_s,
                "strokes": [s.as_dict() for s in self.strokes]}


# --- the model run ---------------------------------------------------------------------------

def replay_stroke(prm, fidelity: str, s: RecordedStroke, tick: float = 1e-3
                  ) -> dict[str, np.ndarray]:
    """Drive the plant open loop with the stroke's recorded inputs; one model sample per
    recorded tick."""
    from sim_targets.ema import Plant
    from sim_targets.ema import layout as L

    ext = s.direction == "extend"
    # The recorded bus voltage is the ACU's own, behind any harness resistance: it drives
    # the ACU's link directly. A model's [effect_source_resistance] sits before that
    # point, so it is switched off here (it would drop the recorded voltage a second
    # time); its drop is predicted where the supply's readback is compared
    # (hil.analysis.discrepancy.gap.supply_prediction).
    if prm["effect_source_resistance", "r_source_ohm"] != 0.0:
        prm = prm.with_values({("effect_source_resistance", "r_source_ohm"): 0.0})
    plant = Plant(prm, fidelity, start="retracted" if ext else "extended")
    if s.ambient_c != AMBIENT_C:  # a case at another ambient: soaked as the EMA was
        plant.set_ambient(s.ambient_c)
    kx = float(plant.p[L.P_KX])
    x0 = s.x_start_mm * 1e-3
    plant.x[L.S_TH] = x0 / kx  # seed eq. 13; the ACU re-reads its Halls there (S_HSEC < 0)
    if not (abs(x0) < 1e-3 or abs(x0 - plant.stroke) < 1e-3):
        plant.x[L.S_ACU] = L.ACU_HALTED  # a stroke that starts mid-travel (after a stop)
    plant.rec_every = max(1, round(tick / plant.h))
    # Same clock as the record: the simulated ACU samples its PI on a 10 ms grid of run
    # time, so the plant must see the command at the same phase of that grid. (A real
    # ACU's grid is its own; for a hardware log this alignment is an approximation that
    # shifts the model by up to one PI period.)
    plant.x[L.S_STEP] = round(s.t_cmd / plant.h)
    plant.x[L.S_T] = plant.x[L.S_STEP] * plant.h
    u = plant.u
    u[L.U_LOAD_MODE] = L.LOAD_BENCH_EXTERNAL
    u[L.U_SUPPLY_MODE] = L.SUPPLY_IDEAL
    plant.x[L.S_LC_KEY] = np.nan
    f = s.rec["force_n"]
    v = s.rec["vdc_v"]
    v_prev = np.concatenate([s.rec["vdc_start_v"], v[:-1]])
    # The tick ending at t[i]: the load cell's reading at t[i] is its average over that
    # tick (an integrating ADC), so it is exactly the impulse the rod took; the bus
    # voltage as the ACU last reported it. The move request reaches the ACU at the end of
    # the first tick after the command (the peer takes CAN frames in after each tick):
    # the first tick runs without it.
    u_ticks = np.repeat(plant.u[None, :], f.size, axis=0)
    u_ticks[:, L.U_FEXT] = f
    u_ticks[:, L.U_VDC] = v_prev
    u_ticks[:, L.U_CMD] = L.CMD_DOWN if ext else L.CMD_UP
    u_ticks[:1, L.U_CMD] = L.CMD_HOLD
    rows = plant.advance_each(tick, u_ticks)  # one row per tick (rec_every above)
    # Like with like: the record holds what the ACU reports (its Hall count and its
    # Hall-timed speed), so the model's ACU measurements are compared, not its truth.
    cols = {"position_mm": L.R_XACU_MM, "speed_rpm": L.R_WMEAS_RPM,
            "phase_current_arms": L.R_IRMS, "idc_a": L.R_IDC, "v_dem_v": L.R_VDEM,
            "speed_demand_rpm": L.R_WDEM_RPM}
    out = {k: rows[:, c].copy() for k, c in cols.items()}
    out["vdc_v"] = v_prev.astype(float)
    out["phase_current_a"] = rows[:, [L.R_IA, L.R_IB, L.R_IC]]
    play = rows[:, L.R_XROD_MM] - rows[:, L.R_X_MM]  # rod beyond the nut [mm]: backlash's
    codes = rows[:, L.R_DRIVE]
    drive = np.full(f.size, "OFF", dtype=object)
    drive[codes == L.DRIVE_GROUNDED] = "GROUNDED"
    drive[codes == L.DRIVE_CDM] = "CDM"
    out["drive_mode"] = drive
    # The LVDT, as the bench reads it (the load cylinder's piston): the ACU's position, the
    # rod beyond the model's backlash, and the load cell's compliance under the force.
    out["rod_position_mm"] = out["position_mm"] + play + f / float(plant.p[L.P_KLC]) * 1e3
    return out


# --- comparison ------------------------------------------------------------------------------

def stroke_phases(speed_demand_rpm: np.ndarray) -> np.ndarray:
    """Phase of each tick from the recorded speed demand: ramp, plateau, approach, creep,
    end (after the brake)."""
    d = np.abs(speed_demand_rpm)
    peak = d.max() if d.size else 0.0
    phase = np.full(d.size, "ramp", dtype=object)
    if peak <= 0:
        return phase
    i_peak = int(np.argmax(d >= 0.995 * peak))
    creep = d.min() if d.size else 0.0
    after = np.arange(d.size) > i_peak
    phase[(d >= 0.995 * peak)] = "plateau"
    falling = after & (d < 0.995 * peak)
    phase[falling] = "approach"
    phase[falling & (d <= creep * 1.001 + 1.0)] = "creep"
    phase[d == 0.0] = "end"
    return phase


def power_frame_ticks(s: RecordedStroke, period: int = 10) -> np.ndarray:
    """Ticks at which the ACU's 10 ms ACU_POWER frame (bus V and I, V_dem, speed demand)
    refreshed the record: the grid phase most of the changes fall on."""
    fields = ("idc_a", "vdc_v", "v_dem_v", "speed_demand_rpm")
    changed = np.zeros(s.t.size, dtype=bool)
    for f in fields:
        changed[1:] |= np.diff(s.rec[f]) != 0.0
    idx = np.flatnonzero(changed)
    phase = int(np.bincount(idx % period, minlength=period).argmax()) if idx.size else 0
    return np.arange(phase, s.t.size, period)


def held(values: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    """``values`` sampled at ``ticks`` and held until the next one (as the record is)."""
    out = values.copy()
    if ticks.size:
        last = np.searchsorted(ticks, np.arange(values.size), side="right") - 1
        ok = last >= 0
        out[ok] = values[ticks[last[ok]]]
    return out


def frame_mean(values: np.ndarray, ticks: np.ndarray, period: int = 10) -> np.ndarray:
    """``values`` (one per tick) averaged over the ``period`` ticks ending at each of
    ``ticks`` (fewer at the start), where they stand: what the ACU's ACU_POWER frame
    reports (docs/log-format.md); the other ticks keep their own value."""
    out = values.astype(float).copy()
    c = np.concatenate([[0.0], np.cumsum(values, dtype=float)])
    lo = np.maximum(ticks + 1 - period, 0)
    out[ticks] = (c[ticks + 1] - c[lo]) / (ticks + 1 - lo)
    return out


def compare(s: RecordedStroke, model: dict[str, np.ndarray]) -> dict[str, dict]:
    phases = stroke_phases(s.rec["speed_demand_rpm"])
    # The DC current reaches the record only with the 10 ms ACU_POWER frame, as its mean
    # over the frame period: compare it with the model's averaged, sampled and held the
    # same way, not with a fresh 1 ms value every tick.
    ticks = power_frame_ticks(s)
    model = dict(model, idc_a=held(frame_mean(model["idc_a"], ticks), ticks))
    out = {}
    for name, (field_, unit) in SIGNALS.items():
        rec, mod = s.rec[field_], model[name]
        err = mod - rec
        i = int(np.argmax(np.abs(err)))
        corr = (float(np.corrcoef(rec, mod)[0, 1])
                if rec.std() > 0 and mod.std() > 0 else float("nan"))
        out[name] = {
            "unit": unit,
            "rmse": float(np.sqrt(np.mean(err**2))),
            "max_error": float(err[i]),
            "correlation": corr,
            "where": {"t_s": float(s.t[i] - s.t_cmd), "phase": str(phases[i]),
                      "drive_mode": str(s.drive[i]),
                      "window_s": [float(max(0.0, s.t[i] - s.t_cmd - 0.05)),
                                   float(s.t[i] - s.t_cmd + 0.05)]},
            "rmse_by_phase": {p: float(np.sqrt(np.mean(err[phases == p] ** 2)))
                              for p in PHASES if np.any(phases == p)},
            "rmse_by_drive_mode": {d: float(np.sqrt(np.mean(err[s.drive == d] ** 2)))
                                   for d in ("CDM", "GROUNDED", "OFF")
                                   if np.any(s.drive == d)},
        }
    return out


# --- the whole replay ------------------------------------------------------------------------

def replay(log_path: str | Path, *, params: str | None = None, fidelity: str = "averaged",
           out_dir: str | Path | None = None) -> ReplayResult:
    """Replay every stroke of ``log_path``; write the comparison MCAP to ``out_dir``."""
    from sim_targets.ema import load

    t_wall = time.perf_counter()
    strokes, info, warnings = recorded_strokes(log_path)
    prm = load(params)
    result = ReplayResult(Path(log_path), prm.source, fidelity, [], info.complete, warnings)
    for s in strokes:
        model = replay_stroke(prm, fidelity, s)
        result.strokes.append(StrokeReplay(s, model, compare(s, model)))
    if out_dir is not None:
        result.out = write_comparison(result, info, Path(out_dir))
    result.wall_s = time.perf_counter() - t_wall
    return result


def write_comparison(result: ReplayResult, info, out_dir: Path) -> Path:
    """The recorded channels (those a viewer overlays) next to ``/model/ema/state`` and
    ``/model/error``, and a ``/replay/stroke`` summary per stroke."""
    out = out_dir / f"{Path(result.log).stem}_replay.mcap"
    if out.exists():
        out.unlink()
    start_ns = int(info.metadata.get("run", {}).get("start_epoch_ns", info.start_ns or 0))
    meta = {"replay": {"log": str(result.log), "params": result.params,
                       "fidelity": result.fidelity, "complete": str(result.complete),
                       "recorded_format_version": str(info.format_version)}}
    for name in ("plan", "bench", "software"):
        if name in info.metadata:
            meta[f"recorded_{name}"] = info.metadata[name]
    with RunLog(out, start_epoch_ns=start_ns, metadata=meta, topics=REPLAY_TOPICS) as log:
        # The recorded channels as stored (file order is the run's own tick order).
        for topic, t_ns, data in iter_raw(result.log, COPIED_TOPICS, ordered=False):
            log.write_raw(topic, t_ns, data if isinstance(data, bytes)
                          else encode_message(data))
        for sr in result.strokes:
            s, m = sr.stroke, sr.model
            for i, t in enumerate(s.t):
                log.write("/model/ema/state", t, _model_state(s, m, i, t))
                log.write("/model/error", t, {"t_s": t, **{
                    k: float(m[k][i] - s.rec[SIGNALS[k][0]][i]) for k in SIGNALS}})
            log.write("/replay/stroke", float(s.t[-1]), {
                "t_s": float(s.t[-1]), "case": s.case, "stroke": s.direction,
                "signals": finite(sr.signals)})
    return out


def _model_state(s: RecordedStroke, m: dict, i: int, t: float) -> dict:
    return {"t_s": float(t), "position_mm": float(m["position_mm"][i]),
            "speed_rpm": float(m["speed_rpm"][i]), "phase_current_a": [0.0, 0.0, 0.0],
            "phase_current_arms": float(m["phase_current_arms"][i]),
            "drive_mode": str(m["drive_mode"][i]),
            "acu_mode": "MOVE_DOWN" if s.direction == "extend"
            else "MOVE_UP", "v_dem_v": 0.0, "speed_demand_rpm": float(
                s.rec["speed_demand_rpm"][i]), "vdc_v": float(s.rec["vdc_v"][i]),
            "idc_a": float(m["idc_a"][i])}



# --- the commanded replay: a simulated run re-run from its recorded commands --------------

def replay_commanded(log_path: str | Path) -> dict:
    """Re-run a *simulated* run's whole world (EMA, servo, supply) from the commands the
    log recorded: the supply program (``/supply/program``), the valve and
    bypass commands (``/load/force``) and the ACU move requests (``/case`` "moving"),
    each applied with the latency of its path (the CAN peers take frames in after each
    tick), with the model parameters and fidelity from the log's metadata. If the log is
    complete, the world's outputs match the record to the resolution of the frames that
    carried them. Returns per signal the largest error in units of that resolution."""
    import json as _json

    from drivers.can_bus import load_dbc
    from sim_targets.ema.params import validate
    from sim_targets.world import SimWorld

    path = Path(log_path)
    info = intact_log(path)
    meta = info.metadata
    if meta.get("bench", {}).get("simulated") != "True":
        raise ReplayError(f"{path}: not a simulated run; a commanded replay needs the "
                          "simulated world (use the measured-input replay)")
    if info.converted_from is not None:
        raise ReplayError(f"{path}: format_version {info.converted_from} was simulated by the "
                          "model before issue 10 (speed sign, Hall-sensor ACU, creep); a "
                          "commanded re-run needs the model that made it (use the "
                          "measured-input replay)")
    where = "parameters/values"
    try:
        values = {tuple(k.split(".", 1)): v
                  for k, v in _json.loads(meta["parameters"]["values"]).items()}
        where = "parameters/source"
        prm = validate(values, meta["parameters"]["source"])
        where = "bench/config"
        bench = _json.loads(meta["bench"]["config"])
        fidelity, tick = bench["simulation"]["fidelity"], 1.0 / bench["loop"]["rate_hz"]
        full_scale = float(bench["load_servo"]["valve_full_scale_v"])
        where = "run/start_epoch_ns"
        start = int(meta["run"]["start_epoch_ns"])
        where = "bench/config (the plant)"
        world = SimWorld(prm, fidelity=fidelity, tick=tick)
    except (KeyError, TypeError, ValueError, AttributeError, ZeroDivisionError) as exc:
        # Metadata records have no CRC of their own: a damaged one may still parse.
        raise ReplayError(f"{path}: metadata {where} is missing or unusable "
                          f"({type(exc).__name__}: {exc}); the commanded replay needs the "
                          "recorded parameters and bench configuration") from None
    world.set_bypass(True)  # the I/O module's fail-safe state at power-up
    ao = load_dbc("load_io.dbc").get_message_by_name("BENCH_IO_AO")

    def valve_as_sent(cmd: float, bypass: bool) -> tuple[float, bool]:
        frame = ao.encode({"ao0_valve": min(max(cmd * full_scale, -10.0), 10.0),
                           "counter": 0, "do0_bypass": int(bypass),
                           "do1_supply_inhibit": 0}, strict=False)
        code = ao.decode(frame, scaling=False)["ao0_valve"]
        return min(max(code * ao.get_signal_by_name("ao0_valve").scale / 10.0, -1.0),
                   1.0), bypass

    tick_ns = round(world.tick_s * 1e9)
    # What happens between the ticks: k -> actions applied before integrating tick k+1.
    before: dict[int, list] = {}
    ambient = AMBIENT_C
    for topic, t_ns, m in iter_messages(path, ("/supply/program", "/case", "/load/force"),
                                        ordered=False):
        k = round((t_ns - start) / tick_ns)
        if topic == "/case" and m.get("ambient_c", ambient) != ambient:
            # The soak came with the case's supply, before this (its setup) message; the
            # EMA was at rest in between, so here is as good as there.
            ambient = m["ambient_c"]
            before.setdefault(k, []).append(("ambient", ambient))
        if topic == "/supply/program":  # programmed over GPIB: in force for the next tick
            before.setdefault(k, []).append(("program", m))
            if not m["output"]:  # the safe state: the unload and the stop go out at once
                before.setdefault(k + 1, []).extend([("valve", valve_as_sent(0.0, True)),
                                                     ("move", "stop")])
        elif topic == "/case" and m["phase"] == "moving":  # CAN: the tick after next
            before.setdefault(k + 1, []).append(("move", m["stroke"]))
        elif topic == "/load/force":  # sent at tick k, taken in by the peer after k+1
            before.setdefault(k + 1, []).append(("valve", valve_as_sent(
                m["valve_cmd"], m["bypass_open"])))
    rec = {round((t - start) / tick_ns): m
           for _, t, m in iter_messages(path, ("/ema/state",), ordered=False)}
    force = {round((t - start) / tick_ns): m["actual_n"]
             for _, t, m in iter_messages(path, ("/load/force",), ordered=False)}
    lsb = {"position_mm": 0.01, "speed_rpm": 1.0, "phase_current_arms": 0.01,
           "load_cell_n": 0.5}
    worst = dict.fromkeys(lsb, 0.0)
    prog = {"vset": 0.0, "iset": 0.0}
    from sim_targets import ports

    for k in range(max(rec) + 1):
        for kind, arg in before.get(k, ()):
            if kind == "program":
                if arg["output"]:
                    prog.update(vset=arg["vset_v"], iset=arg["iset_a"])
                world.program(prog["vset"], prog["iset"], arg["output"])
            elif kind == "ambient":
                world.set_ambient(arg)
            elif kind == "move":
                world.command({"extend": ports.ACU_CMD_MOVE_DOWN, "retract":
                               ports.ACU_CMD_MOVE_UP, "stop": ports.ACU_CMD_STOP}[arg])
            else:
                world.set_valve(arg[0])
                world.set_bypass(arg[1])
        world.tick()
        r = rec.get(k + 1)
        if r is None:
            continue
        fb = world.feedback()
        got = {"position_mm": fb.position_m * 1e3, "speed_rpm": fb.speed_rpm,
               "phase_current_arms": fb.phase_current_arms, "load_cell_n": world.load_cell()}
        want = {**{n: r[n] for n in ("position_mm", "speed_rpm", "phase_current_arms")},
                "load_cell_n": force[k + 1]}
        for n in lsb:
            worst[n] = max(worst[n], abs(got[n] - want[n]) / lsb[n])
    return {"log": str(path), "ticks": len(rec), "max_error_lsb": worst}
