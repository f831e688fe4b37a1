"""The safe state and the faults of a run, as its log shows them (not as the runner believes).

:func:`safety_report` reads a finished (or recovered) run log: its ``/safe_state`` steps,
``/interlock`` trips, ``/load/force`` and ``/supply``, and for each safe-state sequence
measures

* ``safe_s``: trip to the last of steps 1-3 (load off, EMA stopped, supply off) in run
  time [s], and ``host_s`` the same on the bench computer's clock;
* ``unload_s``: trip to the load under ``unloaded_n`` for good [s], on the load cell;
  but on the chamber pressures' force when the load cell is what failed (the trip was
  its plausibility check, or it reads full scale: an open bridge), since a stuck or
  dead load cell cannot show the unloading; ``unload_on`` says which;
* ``supply_off``: the last supply reading after the trip shows the output off (neither
  CV nor CC), or, with no reading after the trip (the supply not answering), the ACU's
  bus voltage at the end under ``bus_off_v``;
* ``within_bound``: steps 1-2 done and every step of 1-3 recorded, ``safe_s <=
  safe_bound_s``, ``unload_s <= unload_bound_s``, the supply off (a failed step 3, e.g.
  OUT 0 not acknowledged, is reported in ``steps_ok`` but the bench may still be safe).

Given the run's faults it says for each whether it was *survived*: a stopping trip at or
after its onset, by one of the interlocks meant to catch it (``right_reason``), and a
safe state within the bound with the supply off, in a complete, readable log. The bounds
are the runtime's (``hil.bench.safe_state``), passed in by the caller.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from typing import Any

from hil.logs.reader import iter_messages, read_log

STOPPING = ("stop_case", "abort_run")
# The io-dbc module's bridge input at full scale (3.2767 mV/V x 5000 N/(mV/V)), less a
# margin: a load cell reading this is clipped, not measuring (drivers/load_io.dbc).
LOAD_CELL_FULL_SCALE_N = 16_000.0


def safety_report(path: str | os.PathLike[str], faults: Iterable[tuple] = (), *,
                  safe_bound_s: float = 0.05, unload_bound_s: float = 0.2,
                  unloaded_n: float = 200.0, bus_off_v: float = 5.0) -> dict[str, Any]:
    """``faults``: (text, at_s [s], interlocks that are the right reason) per fault."""
    info = read_log(path)
    steps, trips, force, supply, bus = [], [], [], [], []
    since_ns = None  # the first trip's log time: the signals are read from there on
    for topic, t_ns, m in iter_messages(path, ("/safe_state", "/interlock")):
        if topic == "/safe_state":
            steps.append(m)
            if m["step"] == 1 and since_ns is None:
                since_ns = t_ns - round((m["t_s"] - m["trip_t_s"]) * 1e9) - 1_000_000
        else:
            trips.append(m)
    # Only the chunks from the first trip on are read (a six-case log's whole record of
    # force and bus voltage took ~4 s to decode, for the tail end that the windows use).
    for topic, _, m in (iter_messages(path, ("/load/force", "/supply", "/ema/state"),
                                      since_ns=since_ns) if since_ns is not None else ()):
        if topic == "/ema/state":
            bus.append((m["t_s"], m["vdc_v"]))
        elif topic == "/load/force":
            force.append((m["t_s"], m["actual_n"], m.get("pressure_force_n")))
        else:
            supply.append((m["t_s"], m["flags"]))
    sequences: list[dict[str, Any]] = []
    for m in steps:
        if m["step"] == 1:
            sequences.append({"reason": m["reason"], "trip_t_s": m["trip_t_s"], "steps": {}})
        if sequences:
            sequences[-1]["steps"][m["step"]] = {"t_s": m["t_s"], "ok": m["ok"],
                                                 "detail": m["detail"],
                                                 "host_s": m.get("host_s", math.nan)}
    for i, seq in enumerate(sequences):
        t0 = seq["trip_t_s"]
        st = seq["steps"]
        # The sequence's own record: to the bench quiet (step 4), or to the next one.
        t_next = (st[4]["t_s"] + 1e-9 if 4 in st else
                  sequences[i + 1]["trip_t_s"] if i + 1 < len(sequences) else math.inf)
        first3 = [st[n] for n in (1, 2, 3) if n in st]
        seq["safe_s"] = (max(s["t_s"] for s in first3) - t0) if len(first3) == 3 else math.inf
        seq["host_s"] = max((s["host_s"] for s in first3), default=math.nan)
        window = [x for x in force if t0 - 1e-9 <= x[0] <= t_next]
        cell_failed = ("load-plausibility" in seq["reason"] or any(
            abs(f) >= LOAD_CELL_FULL_SCALE_N for t, f, _ in window if t <= t0 + 1e-9))
        use_p = cell_failed and window and all(p is not None for _, _, p in window)
        seq["unload_on"] = "chamber pressures" if use_p else "load cell"
        after = [(t, p if use_p else f) for t, f, p in window]
        over = [t for t, f in after if not abs(f) < unloaded_n]
        if after and (not over or over[-1] < after[-1][0]):
            t_under = next(t for t, _ in after if t > over[-1]) if over else after[0][0]
            seq["unload_s"] = t_under - t0
        else:
            seq["unload_s"] = math.inf
        flags = [f for t, f in supply if t0 - 1e-9 < t <= t_next]
        vdc = [v for t, v in bus if t0 - 1e-9 < t <= t_next]
        seq["bus_v"] = vdc[-1] if vdc else math.nan
        seq["supply_off"] = (not ({"CV", "CC"} & set(flags[-1])) if flags
                             else seq["bus_v"] < bus_off_v)
        seq["steps_ok"] = all(s["ok"] for s in first3) and len(first3) == 3
        seq["within_bound"] = (len(first3) == 3 and all(st[n]["ok"] for n in (1, 2))
                               and seq["safe_s"] <= safe_bound_s + 1e-9
                               and seq["unload_s"] <= unload_bound_s + 1e-9
                               and seq["supply_off"])
    finished = any(5 in s["steps"] for s in sequences)  # the log's last record
    rows = []
    for text, at_s, right in faults:
        trip = next((t for t in trips if t["action"] in STOPPING
                     and t["t_s"] >= at_s - 1e-9), None)
        seq = next((s for s in sequences if trip is not None
                    and s["trip_t_s"] >= trip["t_s"] - 1e-9), None)
        row = {"fault": text, "at_s": at_s,
               "detected_by": trip["interlock"] if trip else "",
               "message": trip["message"] if trip else "",
               "detect_s": trip["t_s"] - at_s if trip else math.inf,
               "right_reason": bool(trip) and trip["interlock"] in right,
               "safe_s": seq["safe_s"] if seq else math.inf,
               "host_s": seq["host_s"] if seq else math.inf,
               "unload_s": seq["unload_s"] if seq else math.inf,
               "supply_off": bool(seq and seq["supply_off"])}
        row["survived"] = bool(info.complete and finished and trip and seq
                               and seq["within_bound"])
        rows.append(row)
    return {"complete": info.complete, "log_finished": finished, "sequences": sequences,
            "trips": trips,
            "faults": rows, "faults_survived": sum(r["survived"] for r in rows),
            "faults_injected": len(rows),
            "bounds": {"safe_s": safe_bound_s, "unload_s": unload_bound_s,
                       "unloaded_n": unloaded_n}}


def faults_survived_text(report: dict[str, Any]) -> str:
    """``faults survived N/N`` of a report (empty when the run had no faults)."""
    n = report.get("faults_injected", 0)
    return f"faults survived {report['faults_survived']}/{n}" if n else ""
