"""The recorded strokes of a run log, as arrays: what replay and the discrepancy workflow
read from a bench run, a synthetic run or imported data (docs/log-format.md).

One pass over the two 1 kHz topics gives, per stroke (from its move command to the next
``/case`` message), the ticks of ``/ema/state`` and ``/load/force`` that both recorded,
and the supply's readbacks (``/supply``, ~10 Hz) inside the stroke.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil.logs.integrity import LogError
from hil.logs.reader import iter_messages, read_log, stroke_windows
from hil.logs.recover import RECOVERY_RECORD

# /ema/state fields every stroke carries (numbers per tick)
STATE_FIELDS = ("position_mm", "speed_rpm", "phase_current_arms", "idc_a", "vdc_v",
                "speed_demand_rpm", "v_dem_v")
# /load/force fields, renamed as the record keeps them
FORCE_FIELDS = {"actual_n": "force_n", "rod_position_mm": "rod_position_mm",
                "demand_n": "demand_n"}
NEEDED_TOPICS = ("/ema/state", "/load/force", "/case")


class RecordError(ValueError):
    """The file cannot be read as recorded strokes (not a run log, no strokes, channels
    missing)."""


@dataclass
class RecordedStroke:
    """One stroke's recorded ticks, from its move command to its judgement.

    ``rec``: field -> per-tick values: the numbers of :data:`STATE_FIELDS`, ``force_n``
    (load cell), ``rod_position_mm`` (LVDT) and ``demand_n`` (NaN where not recorded),
    ``phase_current_a`` (ticks x 3), and ``force_start_n`` / ``vdc_start_v`` (the values
    just before the move). ``supply``: the supply readbacks inside the stroke, as arrays
    ``t_s``, ``voltage_v``, ``current_a`` (empty when the log has none)."""

    case: str
    direction: str
    nz: float
    t_cmd: float  # run time of the move command [s]
    complete: bool  # a verdict follows (False: the log ends inside the stroke)
    t: np.ndarray  # run time of each tick [s]
    rec: dict[str, np.ndarray]  # field -> per-tick values (/ema/state and /load/force)
    drive: np.ndarray  # recorded drive mode names per tick
    x_start_mm: float  # rod position when the move was commanded
    vdc_case_v: float = float("nan")  # the case's programmed supply voltage [V]
    supply: dict[str, np.ndarray] = field(default_factory=dict)
    ambient_c: float = 20.0  # the case's ambient temperature [degC] (the log's /case)


def _number(value) -> float:
    return float("nan") if value is None else float(value)


def recorded_strokes(path: str | Path) -> tuple[list[RecordedStroke], object, list[str]]:
    """The strokes of a run log, each with its ticks (one pass over the two 1 kHz
    topics). Returns (strokes, LogInfo, warnings). A file that is not a run log, is
    damaged, or holds messages without what docs/log-format.md promises raises
    :class:`RecordError` naming what is wrong."""
    path = Path(path)
    info = intact_log(path)
    topics = {c.topic for c in info.channels}
    missing = set(NEEDED_TOPICS) - topics
    if missing:
        raise RecordError(f"{path}: not a bench run log: channel(s) "
                          f"{', '.join(sorted(missing))} missing (see docs/log-format.md)")
    warnings = log_warnings(info)
    state, force, supply = {}, {}, []
    try:
        for topic, _, m in iter_messages(path, ("/ema/state", "/load/force", "/supply"),
                                         ordered=False):
            if topic == "/supply":
                supply.append((float(m["t_s"]), _number(m.get("voltage_v")),
                               _number(m.get("current_a"))))
            else:
                (state if topic == "/ema/state" else force)[round(m["t_s"] * 1e6)] = m
    except LogError as exc:
        raise RecordError(str(exc)) from None
    except (KeyError, TypeError, ValueError, ArithmeticError) as exc:
        raise RecordError(f"{path}: a message without a usable t_s ({type(exc).__name__}: "
                          f"{exc}); see docs/log-format.md") from None
    keys = sorted(set(state) & set(force))
    if not keys:
        raise RecordError(f"{path}: no ticks recorded")
    supply.sort()
    sup = np.array(supply, dtype=float).reshape(-1, 3)
    t_all = np.array(keys) * 1e-6
    try:
        windows = stroke_windows(info.cases)
    except (KeyError, TypeError, ValueError, ArithmeticError) as exc:
        raise RecordError(f"{path}: a /case message without a usable t_s, nz or vdc_v "
                          f"({type(exc).__name__}: {exc})") from None
    if not windows:
        raise RecordError(f"{path}: no stroke in the log (no /case 'moving' message)")
    try:
        strokes = [s for w in windows
                   if (s := _stroke(w, keys, t_all, state, force, sup, warnings)) is not None]
    except (KeyError, TypeError, ValueError, ArithmeticError) as exc:
        raise RecordError(f"{path}: a /ema/state or /load/force message lacks a field the "
                          f"analysis needs or holds a non-number ({type(exc).__name__}: "
                          f"{exc}); see docs/log-format.md") from None
    return strokes, info, warnings


def _stroke(w, keys, t_all, state, force, sup, warnings) -> RecordedStroke | None:
    """One stroke window's ticks as columns (KeyError/TypeError/ValueError for a message
    that does not have what docs/log-format.md says it has)."""
    t0 = w.t_move_s
    t1 = w.t_end_s if w.t_end_s is not None else float(t_all[-1])
    sel = [k for k, t in zip(keys, t_all, strict=True) if t0 < t <= t1 + 1e-9]
    if len(sel) < 2:
        return None
    rec = {f: np.array([_number(state[k][f]) for k in sel]) for f in STATE_FIELDS}
    for src, dst in FORCE_FIELDS.items():
        rec[dst] = np.array([_number(force[k].get(src)) for k in sel])
    rec["phase_current_a"] = np.array(
        [[_number(v) for v in state[k]["phase_current_a"]] for k in sel]).reshape(-1, 3)
    before = [k for k in keys if k * 1e-6 <= t0 + 1e-9]
    f0 = force[before[-1]]["actual_n"] if before else rec["force_n"][0]
    x0 = state[before[-1]]["position_mm"] if before else rec["position_mm"][0]
    v0 = state[before[-1]]["vdc_v"] if before else rec["vdc_v"][0]
    rec["force_start_n"] = np.array([_number(f0)])
    rec["vdc_start_v"] = np.array([_number(v0)])
    inside = (sup[:, 0] > t0) & (sup[:, 0] <= t1 + 1e-9)
    if not w.closed:
        warnings.append(f"{w.case} {w.stroke}: the log ends {t1 - t0:.2f} s into the "
                        "stroke (no verdict); analysed up to there")
    return RecordedStroke(
        w.case, w.stroke, w.nz, t0, w.closed, np.array(sel) * 1e-6, rec,
        np.array([state[k]["drive_mode"] for k in sel]), float(_number(x0)), float(w.vdc_v),
        {"t_s": sup[inside, 0], "voltage_v": sup[inside, 1], "current_a": sup[inside, 2]},
        w.ambient_c)


def intact_log(path: Path):
    """read_log, refusing what is not a run log or is damaged (RecordError)."""
    try:
        info = read_log(path)
        info.require_intact()
    except LogError as exc:
        raise RecordError(str(exc)) from None
    except IsADirectoryError:
        raise RecordError(f"{path}: is a directory, not a run log") from None
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise RecordError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    return info


def log_warnings(info) -> list[str]:
    """What a reader of ``info``'s log must be told: an older format converted on read, a
    crashed run's missing end, a damaged index, the run time a recovery could not keep."""
    out = list(info.warnings)
    flush = info.metadata.get("run", {}).get("flush_period_s", "0.5")
    if not info.complete and not info.damage:
        out.append(f"{info.path} has no summary (the run did not finish: a crash or a "
                   f"kill); recovered {info.duration_s:.2f} s of run; at most {flush} s of "
                   "run time after that is lost")
    out += [f"{info.path}: {text}" for text in info.damage_text()]  # index damage only here
    rec = info.metadata.get(RECOVERY_RECORD)
    if rec is not None and rec.get("lost_s", "0") not in ("0", "0.000000"):
        out.append(f"{info.path} was recovered from the damaged {rec.get('source', '?')}: "
                   f"{rec.get('lost_s')} s of run time is missing inside it (its "
                   f"'{RECOVERY_RECORD}' metadata lists where)")
    return out
