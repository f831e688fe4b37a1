"""The run log's format: its version, topics and their JSON Schemas.

docs/log-format.md is the format as a product interface; this module is its one
definition, used by the writer (:mod:`hil.logs.writer`), the readers and the tests.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

# metadata "run"/format_version; a new major changes it. "2" (issue 10): motor speeds
# follow seed 000 eq. 13, positive while extending (format 1 had them negative);
# hil.logs.reader converts a format-1 log on read, with a warning.
FORMAT_VERSION = "2"

# Plain JSON Schema within what Foxglove's schema reader (parseJsonSchema in Foxglove's
# mcap-support) accepts: every property has one "type" name (no ["number", "null"], no
# "null"), or is a oneOf of numeric consts; an object property has "properties"; array
# items have a type. Anything else makes Foxglove reject the whole channel. Fields are
# only ever added (docs/log-format.md, compatibility), so objects stay open.

def _number(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _integer(description: str, minimum: int | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "integer", "description": description}
    if minimum is not None:
        out["minimum"] = minimum
    return out


def _string(description: str, enum: Sequence[str] | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "string", "description": description}
    if enum is not None:
        out["enum"] = list(enum)
    return out


def _boolean(description: str) -> dict[str, Any]:
    return {"type": "boolean", "description": description}


def _object(title: str, description: str, properties: dict[str, Any],
            optional: Iterable[str] = ()) -> dict[str, Any]:
    opt = set(optional)
    return {"title": title, "description": description, "type": "object",
            "properties": properties, "required": [k for k in properties if k not in opt]}


T_S = _number("run time [s] (simulated time in a virtual-time run); log time = run "
              "start epoch + t_s")
# UNKNOWN: not measured (an imported log whose source had no such channel, see
# docs/import.md); a bench run never writes it.
DRIVE_MODES = ("OFF", "GROUNDED", "CDM", "UNKNOWN")
ACU_MODES = ("UP", "DOWN", "MOVE_UP", "MOVE_DOWN", "HALTED", "UNKNOWN")
SUPPLY_FLAGS = ("CV", "CC", "OR", "OV", "OT", "AC", "FOLD", "ERR", "RI")
STROKES = ("extend", "retract")
# ended: an imported stroke's window closes without a judgement (docs/import.md).
CASE_PHASES = ("setup", "moving", "judged", "unloaded", "ended")
LOG_LEVELS = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}

EMA_STATE = _object("EmaState", "The EMA as its ACU reports it, once per bench-loop tick.", {
    "t_s": T_S,
    "position_mm": _number("rod position x_a [mm] as the ACU counts it (Hall edges): 0 = "
                           "retracted, + extending"),
    "speed_rpm": _number("motor speed [rpm] as the ACU measures it (Hall edge timing); "
                         "seed 000 eq. 13's sign: + extending, - retracting"),
    "phase_current_a": {
        "type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3,
        "description": "instantaneous phase currents i_a, i_b, i_c [A], + into the motor "
                       "terminals"},
    "phase_current_arms": _number("true-rms phase current [A rms] (the ACU's meter: mean "
                                  "square of the three phases, 20 ms exponential window)"),
    "drive_mode": _string("power-stage mode: OFF, GROUNDED (Grounded Mode) or CDM; "
                          "UNKNOWN: not measured (imported data)", DRIVE_MODES),
    "acu_mode": _string("ACU mode: UP/DOWN (braked at an end), MOVE_UP (retracting), "
                        "MOVE_DOWN (extending), HALTED (braked mid-stroke); UNKNOWN: not "
                        "measured (imported data)", ACU_MODES),
    "v_dem_v": _number("electrical demand V_dem [V]: the ACU speed PI's output"),
    "speed_demand_rpm": _number("ACU speed demand [rpm], signed like speed_rpm (+ "
                                "extending)"),
    "vdc_v": _number("DC bus voltage at the ACU's terminals [V], averaged over the ACU's "
                     "10 ms ACU_POWER frame period"),
    "idc_a": _number("DC bus current into the bridge [A], averaged over the ACU's 10 ms "
                     "ACU_POWER frame period; negative = regenerating"),
})
LOAD_FORCE = _object("LoadForce", "The hydraulic load servo's force loop, once per tick.", {
    "t_s": T_S,
    "demand_n": _number("force demand Nz * F_1g(x_a) [N], + tensile on the EMA rod "
                        "(aids an extension, opposes a retraction)"),
    "actual_n": _number("load-cell force [N], + tensile on the EMA rod"),
    "error_n": _number("demand_n - actual_n [N]"),
    "valve_cmd": _number("servo-valve command sent, normalised spool travel [-1, 1]; + "
                         "drives the cylinder in the extension direction"),
    "valve_ff": _number("feed-forward part of valve_cmd (rod-velocity flow model), same "
                        "units and sign"),
    "bypass_open": _boolean("cross-port bypass valve open: the cylinder cannot push (the "
                            "servo's unloaded, safe state)"),
    "rod_position_mm": _number("cylinder rod position from the LVDT [mm] on the EMA's "
                               "axis: 0 = EMA retracted, + extending"),
    "pressure_force_n": _number("the force the two chamber pressure transducers give, "
                                "(p_A - p_B) x piston area [N], + tensile: the load cell's "
                                "independent witness (absent: no transducers)"),
}, optional=("pressure_force_n",))
SUPPLY = _object("Supply", "The HP 6032A bus supply's readback.", {
    "t_s": T_S,
    "voltage_v": _number("output (= DC bus) voltage readback VOUT? [V]"),
    "current_a": _number("output current readback IOUT? [A], + sourced"),
    "status": _integer("status register STS? as an integer (bits CV=1, CC=2, OR=4, OV=8, "
                       "OT=16, AC=32, FOLD=64, ERR=128, RI=256)", minimum=0),
    "flags": {"type": "array", "items": {"type": "string", "enum": list(SUPPLY_FLAGS)},
              "description": "names of the status bits that are set: CV constant voltage, "
                             "CC constant current, OR overrange (unregulated), OV "
                             "over-voltage crowbar, OT over-temperature, AC line dropout, "
                             "FOLD foldback tripped, ERR programming error pending, RI "
                             "remote inhibit"},
    "vset_v": _number("programmed voltage setpoint VSET [V]"),
    "iset_a": _number("programmed current limit ISET [A]"),
}, optional=("vset_v", "iset_a"))
SUPPLY_PROGRAM = _object("SupplyProgram", "The supply's program, written when it changes.", {
    "t_s": T_S,
    "output": _boolean("output relay as programmed: OUT 1 (true) or OUT 0 (false)"),
    "vset_v": _number("programmed voltage setpoint VSET [V] (with output true)"),
    "iset_a": _number("programmed current limit ISET [A] (with output true)"),
}, optional=("vset_v", "iset_a"))
LOOP_TIMING = _object("LoopTiming", "The bench loop's own timing, once per tick.", {
    "t_s": T_S,
    "compute_us": _number("duration of the previous tick's work [us]"),
    "lateness_us": _number("this tick's start minus its deadline [us] (0 in virtual time)"),
    "overruns": _integer("ticks so far that were still running when the next was due",
                         minimum=0),
    "tick": _integer("tick index since the run started (0-based)", minimum=0),
    "missed": _integer("deadlines missed so far (grid slots whose tick never ran; the "
                       "simulated world advanced over them)", minimum=0),
}, optional=("tick", "missed"))
CASE = _object("Case", "A case/stroke changing phase: cut the log into strokes with it.", {
    "t_s": T_S,
    "case": _string("the plan's case name"),
    "stroke": _string("stroke direction", STROKES),
    "phase": _string("phase entered: setup (supply and load set, EMA at rest), moving "
                     "(move commanded), judged (verdict written), unloaded (load "
                     "bypassed, ready for the next), ended (an imported stroke's window "
                     "closes: no criteria were judged)", CASE_PHASES),
    "nz": _number("load factor Nz of the case [g]"),
    "vdc_v": _number("bus voltage programmed for the case [V]"),
    "ambient_c": _number("ambient temperature the plan declared for the case [degC] "
                         "(absent: none declared, the lab's 20 C)"),
}, optional=("ambient_c",))
# Foxglove reads only "properties", so the per-measurement schema under
# additionalProperties is free to say what is true: value and limits may be null.
MEASURED = {
    "type": "object", "description": "one judged measurement",
    "properties": {
        "value": {"type": ["number", "null"],
                  "description": "measured value, in unit (null: not measured)"},
        "unit": _string("engineering unit as printed (s, mm, A, ...); \"\" if none"),
        "low": {"type": ["number", "null"], "description": "inclusive lower limit (null: none)"},
        "high": {"type": ["number", "null"],
                 "description": "inclusive upper limit (null: none)"},
        "passed": _boolean("value within [low, high] (a value not measured never passes)"),
    },
    "required": ["value", "unit", "low", "high", "passed"],
}
VERDICT = _object("Verdict", "The judgement of one stroke, written once per judged stroke.", {
    "t_s": T_S,
    "case": _string("the plan's case name"),
    "stroke": _string("stroke direction, or 'check' for a scripted plan's own check",
                      (*STROKES, "check")),
    "passed": _boolean("every measurement passed"),
    "measurements": {"type": "object", "properties": {}, "additionalProperties": MEASURED,
                     "description": "judged measurement name (hil.plans.criteria.MEASUREMENTS, or "
                                    "a check's name) -> {value, unit, low, high, passed}"},
    "values": {"type": "object", "properties": {}, "additionalProperties": {"type": "number"},
               "description": "every measurement of the stroke, judged or not: name -> "
                              "value in the unit of hil.plans.criteria.MEASUREMENTS (null: not "
                              "measured)"},
}, optional=("values",))
INTERLOCK = _object("Interlock", "An interlock trip, warning or unavailability, one per "
                    "occurrence (hil/plans/safety.py INTERLOCKS).", {
    "t_s": T_S,
    "interlock": _string("the interlock's declared name, or 'loop-overrun' (the loop's own)"),
    "action": _string("what it did", ("warn", "stop_case", "abort_run", "unavailable")),
    "priority": _integer("1 = most urgent .. 9", 1),
    "message": _string("the trip message"),
})
SAFE_STATE = _object("SafeState", "One step of the safe-state sequence (hil/bench/safe_state.py"
                     "), written as it is done.", {
    "t_s": T_S,
    "step": _integer("1 load to zero, 2 EMA stop and brake, 3 supply output off, 4 bench "
                     "quiet, 5 log finished", 1),
    "name": _string("the step"),
    "ok": _boolean("the step was done (false: its device failed; detail says how)"),
    "detail": _string("what was done or what failed"),
    "trip_t_s": _number("run time of the trip, abort or signal the sequence answers [s]"),
    "host_s": _number("the bench computer's clock since the sequence began [s] (in "
                      "simulation run time stands still within the trip's tick)"),
    "reason": _string("why the bench is being made safe"),
})
# foxglove.Log, as published in foxglove/schemas (schemas/jsonschema/Log.json).
FOXGLOVE_LOG = {
    "title": "foxglove.Log", "description": "A log message", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "title": "time", "description":
                      "Timestamp of log message",
                      "properties": {"sec": {"type": "integer", "minimum": 0},
                                     "nsec": {"type": "integer", "minimum": 0,
                                              "maximum": 999_999_999}}},
        "level": {"title": "foxglove.LogLevel", "description": "Log level",
                  "oneOf": [{"title": t, "const": v} for t, v in
                            (("UNKNOWN", 0), *LOG_LEVELS.items())]},
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
}


@dataclass(frozen=True)
class Topic:
    name: str
    schema_name: str
    schema: dict[str, Any]


def schema_data(topic: Topic) -> bytes:
    """The channel's schema as the log stores it (and ``hil run --live`` declares it)."""
    return json.dumps(topic.schema).encode()


TOPICS: dict[str, Topic] = {t.name: t for t in (
    Topic("/ema/state", "ema_hil.EmaState", EMA_STATE),
    Topic("/load/force", "ema_hil.LoadForce", LOAD_FORCE),
    Topic("/supply", "ema_hil.Supply", SUPPLY),
    Topic("/supply/program", "ema_hil.SupplyProgram", SUPPLY_PROGRAM),
    Topic("/loop/timing", "ema_hil.LoopTiming", LOOP_TIMING),
    Topic("/case", "ema_hil.Case", CASE),
    Topic("/verdict", "ema_hil.Verdict", VERDICT),
    Topic("/events", "foxglove.Log", FOXGLOVE_LOG),
    Topic("/interlock", "ema_hil.Interlock", INTERLOCK),
    Topic("/safe_state", "ema_hil.SafeState", SAFE_STATE),
)}

# A replay's comparison log: the recorded channels as they were, plus the model's.
MODEL_ERROR = _object("ModelError", "Model minus record, once per tick of a replayed stroke.", {
    "t_s": T_S,
    "position_mm": _number("model - recorded rod position [mm]"),
    "speed_rpm": _number("model - recorded motor speed [rpm] (speeds + extending)"),
    "phase_current_arms": _number("model - recorded rms phase current [A rms]"),
    "idc_a": _number("model - recorded DC bus current [A]"),
})
REPLAY_STROKE = _object("ReplayStroke", "A replayed stroke's comparison, one per stroke.", {
    "t_s": T_S,
    "case": _string("the plan's case name"),
    "stroke": _string("stroke direction", STROKES),
    "signals": {"type": "object", "properties": {}, "additionalProperties": {
        "type": "object", "properties": {}, "description": "rmse, max_error, correlation, "
        "where (phase, t_s, drive_mode of the largest error)"},
        "description": "signal name -> comparison figures"},
})
REPLAY_TOPICS: dict[str, Topic] = {**TOPICS, **{t.name: t for t in (
    Topic("/model/ema/state", "ema_hil.EmaState", EMA_STATE),
    Topic("/model/error", "ema_hil.ModelError", MODEL_ERROR),
    Topic("/replay/stroke", "ema_hil.ReplayStroke", REPLAY_STROKE),
)}}
