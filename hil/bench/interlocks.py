"""Interlocks: the declared conditions (:data:`hil.plans.safety.INTERLOCKS`) checked every tick.

The set a run checks is built by :func:`armed_set` from the declarations, the bench file's
``[interlocks.<name>]`` settings and the plan's refinements (which may only tighten a
threshold or strengthen an action: :func:`refine`). Each armed interlock is checked once
per loop tick on what the loop has just read (:class:`Reading`), in the manner of
Bluesky's suspenders and VeriStand's alarms, with a trip message, a priority and an
action:

* ``warn``: an event and a row in the run summary, once per excursion; the run goes on;
* ``stop_case``: :class:`Trip` with that action: the bench is made safe, the case fails,
  a TOML plan goes on with its next case;
* ``abort_run``: :class:`Trip`: the bench is made safe and the run ends.

When several trip in one tick, every one is recorded and the most urgent (lowest
priority number, then the strongest action) is the reason. A check that this bench cannot
make (e.g. chamber pressures on an I/O backend without those inputs) is reported
*unavailable* once, as an event and in the summary: never skipped in silence.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.acu import AcuFeedbackTimeout, AcuStatus
from drivers.hp6032a import Status
from drivers.load_servo import IoStatus, LoadIoTimeout
from hil.plans.safety import ACTIONS, INTERLOCKS, InterlockDecl, InterlockSetting


class Trip(RuntimeError):
    """An interlock tripped: ``str(trip)`` is the operator's message; ``action`` says
    what the runner does (``stop_case`` or ``abort_run``)."""

    def __init__(self, interlock: str, message: str, action: str = "abort_run",
                 priority: int = 5):
        super().__init__(f"{interlock}: {message}")
        self.interlock = interlock
        self.action = action
        self.priority = priority


class InterlockConfigError(ValueError):
    """A plan's interlock refinement would loosen the bench's (names file and key)."""


@dataclass(slots=True)
class Reading:
    """What one tick read, as the interlocks see it (SI units unless named).
    Not frozen: made every tick, and a frozen dataclass costs ~3 us to make; never
    changed once made."""

    t_s: float  # run time [s]
    force_n: float  # load cell [N]
    demand_n: float | None  # force demand [N], None while unloaded
    lvdt_m: float  # the bench's LVDT [m]
    acu_position_m: float  # the ACU's counted rod position [m]
    speed_rpm: float
    phase_current_arms: float
    idc_a: float
    acu_status: AcuStatus
    supply: object | None  # the latest SupplySample (None before the first)
    supply_age_s: float  # since the latest supply reading (inf before the first) [s]
    io_status: IoStatus
    pressures_pa: tuple[float, float] | None  # chamber A, B [Pa]; None: no transducers
    estop_open: bool | None  # the e-stop chain is open; None: no such input
    lateness_us: float  # this tick's start after its deadline (0 in virtual time)
    moving: bool  # a stroke is in its moving phase


UNAVAILABLE = object()  # a check's answer when this bench cannot make it


@dataclass
class Armed:
    """One interlock as this run checks it."""

    decl: InterlockDecl
    action: str
    priority: int
    th: dict[str, float]
    check: Callable[[Armed, object, Reading], object]
    since: float | None = None  # when the condition began [s]
    latched: bool = False  # a warn already reported for this excursion
    unavailable: str = ""  # why this bench cannot make the check

    @property
    def name(self) -> str:
        return self.decl.name


# --- the checks: None = fine, a string = the trip message -----------------------------------

def _force_limit(a, bench, r):
    lim = a.th["limit_n"]
    if not abs(r.force_n) <= lim:  # NaN trips too
        return f"load cell reads {r.force_n:.0f} N, beyond the +-{lim:.0f} N limit"


def _force_tracking(a, bench, r):
    if r.demand_n is None:
        return None
    err = r.demand_n - r.force_n
    if not abs(err) <= a.th["max_error_n"]:
        return (f"force-tracking error {err:.0f} N (demand {r.demand_n:.0f} N, load cell "
                f"{r.force_n:.0f} N), beyond {a.th['max_error_n']:.0f} N")


def _rod_position(a, bench, r):
    mm = r.lvdt_m * 1e3
    if not a.th["min_mm"] <= mm <= a.th["max_mm"]:
        return (f"LVDT reads {mm:.1f} mm, outside the soft end stops "
                f"{a.th['min_mm']:g}..{a.th['max_mm']:g} mm")


def _phase_current(a, bench, r):
    if r.phase_current_arms > a.th["max_arms"]:
        return f"phase current {r.phase_current_arms:.1f} A rms > {a.th['max_arms']:g} A rms"


def _dc_current(a, bench, r):
    if abs(r.idc_a) > a.th["max_a"]:
        return f"DC bus current {r.idc_a:.1f} A beyond +-{a.th['max_a']:g} A"


def _supply_voltage(a, bench, r):
    s = r.supply
    if s is None:
        return None
    if s.voltage_v > a.th["max_v"]:
        return f"supply VOUT {s.voltage_v:.2f} V > {a.th['max_v']:g} V"
    if r.moving and s.voltage_v < a.th["min_v"]:
        return f"supply VOUT {s.voltage_v:.2f} V < {a.th['min_v']:g} V while moving"


def _motor_speed(a, bench, r):
    if abs(r.speed_rpm) > a.th["max_rpm"]:
        return f"motor speed {r.speed_rpm:.0f} rpm beyond +-{a.th['max_rpm']:g} rpm"


def _load_plausibility(a, bench, r):
    if r.pressures_pa is None:
        return UNAVAILABLE
    p_a, p_b = r.pressures_pa
    # + tensile on the EMA rod: chamber A pressure pulls the rod out (the load cell's sign).
    f_p = (p_a - p_b) * bench.config.force_control.piston_area
    if not abs(r.force_n - f_p) <= a.th["tolerance_n"]:
        return (f"load cell {r.force_n:.0f} N disagrees with the chamber pressures "
                f"({p_a / 1e5:.1f} / {p_b / 1e5:.1f} bar: {f_p:.0f} N) by more than "
                f"{a.th['tolerance_n']:.0f} N")


def _position_plausibility(a, bench, r):
    d_mm = (r.lvdt_m - r.acu_position_m) * 1e3
    if not abs(d_mm) <= a.th["tolerance_mm"]:
        return (f"LVDT {r.lvdt_m * 1e3:.1f} mm disagrees with the ACU's position "
                f"{r.acu_position_m * 1e3:.1f} mm by {d_mm:.1f} mm (> "
                f"{a.th['tolerance_mm']:g} mm)")


def _loop_stall(a, bench, r):
    if r.lateness_us > a.th["max_ms"] * 1e3:
        return (f"the loop stalled: a tick started {r.lateness_us / 1e3:.1f} ms late "
                f"(> {a.th['max_ms']:g} ms)")


def _acu_link(a, bench, r):
    try:
        bench.acu.check_feedback()
    except AcuFeedbackTimeout as exc:
        return f"ACU feedback lost ({exc})"


def _load_io_link(a, bench, r):
    try:
        bench.load.check_alive()
    except LoadIoTimeout as exc:
        return f"load-servo I/O lost ({exc})"


def _io_module_fault(a, bench, r):
    if bench.load.received("IO_STATUS") and not r.io_status & IoStatus.MODULE_OK:
        return f"the I/O module reports a fault (IO_STATUS {r.io_status!r})"


_SUPPLY_TRIPS = int(Status.OV | Status.OT | Status.AC | Status.FOLD | Status.RI)
_ACU_TRIPS = int(AcuStatus.FAULT_OVERCURRENT | AcuStatus.FAULT_HEARTBEAT_LOST)


def _supply_link(a, bench, r):
    if bench.monitor is None:
        return UNAVAILABLE
    if r.supply_age_s > a.th["max_age_s"] and math.isfinite(r.supply_age_s):
        err = bench.monitor.last_error
        return (f"no supply reading for {r.supply_age_s:.2f} s (> {a.th['max_age_s']:g} s)"
                + (f": {err}" if err is not None else ""))


def _supply_protection(a, bench, r):
    bad = int(r.supply.status) & _SUPPLY_TRIPS if r.supply is not None else 0
    if bad:
        return f"HP 6032A reports {Status(bad)!r}"


def _acu_faults(a, bench, r):
    bad = int(r.acu_status) & _ACU_TRIPS
    if bad:
        return f"ACU reports {AcuStatus(bad)!r}"


def _estop(a, bench, r):
    if r.estop_open is None:
        return UNAVAILABLE
    if r.estop_open:
        return "emergency stop pressed (e-stop chain open)"


CHECKS: dict[str, Callable] = {
    "emergency-stop": _estop, "force-limit": _force_limit, "force-tracking": _force_tracking,
    "rod-position": _rod_position, "phase-current": _phase_current,
    "dc-current": _dc_current, "supply-voltage": _supply_voltage,
    "motor-speed": _motor_speed, "load-plausibility": _load_plausibility,
    "position-plausibility": _position_plausibility, "loop-stall": _loop_stall,
    "acu-link": _acu_link, "load-io-link": _load_io_link,
    "io-module-fault": _io_module_fault, "supply-link": _supply_link,
    "supply-protection": _supply_protection, "acu-faults": _acu_faults,
}


def refine(bench_settings: tuple[InterlockSetting, ...],
           plan_settings: tuple[InterlockSetting, ...] = ()) -> list[Armed]:
    """The declared set with the bench's settings, then the plan's refinements: a plan
    threshold only tighter than the bench's, a plan action only stronger. Raises
    :class:`InterlockConfigError` naming the plan key otherwise."""
    bench_by = {s.name: s for s in bench_settings}
    plan_by = {s.name: s for s in plan_settings}
    out = []
    for name, decl in INTERLOCKS.items():
        b = bench_by.get(name)
        if b is not None and b.enabled is False:
            continue
        action = (b.action if b and b.action else decl.action)
        priority = (b.priority if b and b.priority else decl.priority)
        th = {k: t.default for k, t in decl.thresholds.items()}
        th.update(b.thresholds if b else {})
        p = plan_by.get(name)
        if p is not None:
            for key, value in p.thresholds.items():
                t = decl.thresholds[key]
                looser = value > th[key] if t.safer == "low" else value < th[key]
                if looser:
                    raise InterlockConfigError(
                        f"{p.where}.{key} = {value:g} {t.rng.unit} loosens the bench's "
                        f"{th[key]:g} {t.rng.unit}; a plan may only tighten an interlock "
                        f"({'lower' if t.safer == 'low' else 'higher'} here)")
                th[key] = value
            if p.action is not None:
                if ACTIONS.index(p.action) < ACTIONS.index(action):
                    raise InterlockConfigError(
                        f"{p.where}.action = {p.action!r} weakens the bench's {action!r}; "
                        f"a plan may only strengthen it ({', '.join(ACTIONS)})")
                action = p.action
            if p.priority is not None:
                priority = min(priority, p.priority)
        out.append(Armed(decl, action, priority, th, CHECKS[name]))
    return out


@dataclass
class InterlockSet:
    """The armed interlocks of a run; ``record(t_s, armed, message)`` is called for every
    trip, warn or unavailability (the session logs it and adds the summary row)."""

    armed: list[Armed]
    record: Callable[[float, Armed, str], None] = lambda t, a, m: None
    paused: bool = False  # the safe-state sequence records; the checks are done
    _reported: set = field(default_factory=set)

    def __iter__(self):
        return iter(self.armed)

    def get(self, name: str) -> Armed | None:
        return next((a for a in self.armed if a.name == name), None)

    def check(self, bench, r: Reading) -> None:
        """Check every armed interlock on ``r``; raise :class:`Trip` for the most urgent
        stopping one (every trip of the tick is recorded first)."""
        if self.paused:
            return
        hits = []
        for a in self.armed:
            msg = a.check(a, bench, r)
            if msg is UNAVAILABLE:
                if not a.unavailable:
                    a.unavailable = "this bench has no input for it"
                    self.record(r.t_s, a, a.unavailable)
                continue
            if msg is None:
                if a.since is not None or a.latched:  # an excursion just ended
                    a.since, a.latched = None, False
                continue
            if a.since is None:
                a.since = r.t_s
            if r.t_s - a.since < a.th.get("persist_s", 0.0) - 1e-9:
                continue
            hits.append((a, msg))
        if not hits:
            return
        hits.sort(key=lambda h: (h[0].priority, -ACTIONS.index(h[0].action)))
        stop = None
        for a, msg in hits:
            if a.action == "warn":
                if not a.latched:
                    a.latched = True
                    self.record(r.t_s, a, msg)
                continue
            self.record(r.t_s, a, msg)
            if stop is None:
                stop = (a, msg)
        if stop is not None:
            a, msg = stop
            raise Trip(a.name, msg, a.action, a.priority)

    def reset(self) -> None:
        """A new case: every excursion, persistence and warn latch starts afresh."""
        for a in self.armed:
            a.since, a.latched = None, False
