"""The effect library: physical effects the nominal model leaves out, each switchable.

They are the vocabulary of the discrepancy workflow (``hil discrepancy``) and what
``hil synth`` hides in measured-like data. Each effect is physically parameterised (units,
plausible bounds, a realistic default magnitude) and **off in the nominal model**: every
parameter of an effect has an ``off`` value at which the effect is absent, and the
nominal parameter file (``params.toml``) holds those. In a parameter file an effect is the
section ``[effect_<name>]``; a file without it has the effect off.

The kernels read an effect through its ``P_*`` slots (``layout.py``), packed by
``params.pack``; which signals it moves, in which strokes and by how much is in
``docs/effects.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.ranges import Range

SECTION_PREFIX = "effect_"


@dataclass(frozen=True)
class EffectParam:
    """One parameter of an effect: ``default`` is the realistic magnitude used when the
    effect is switched on without a value; ``off`` is the value at which it is absent."""

    key: str
    unit: str
    default: float
    off: float
    bounds: Range
    note: str


@dataclass(frozen=True)
class Effect:
    name: str
    description: str  # one line
    params: tuple[EffectParam, ...]
    source: str  # where the physics comes from (seed paper, textbook)

    @property
    def section(self) -> str:
        """The parameter-file section that holds it."""
        return SECTION_PREFIX + self.name

    def param(self, key: str) -> EffectParam:
        for p in self.params:
            if p.key == key:
                return p
        raise KeyError(key)


def _p(key, unit, default, off, lo, hi, note, lo_incl=True) -> EffectParam:
    return EffectParam(key, unit, default, off, Range(lo, hi, lo_incl=lo_incl, unit=unit), note)


EFFECTS: dict[str, Effect] = {e.name: e for e in (
    Effect("lock", "mechanical lock device at full extension: a force opposing the start "
           "of a retraction over a short travel", (
               _p("unlock_force_n", "N", 600.0, 0.0, 0.0, 5000.0,
                  "force to unlatch, opposing the retraction, at the extended end (acts "
                  "between rod and case: the load cell does not see it); default: ~1/3 of the "
                  "Nz 1 peak load, +2 A over the first 0.3 s, 8x the +-3 % floor"),
               _p("travel_mm", "mm", 4.0, 4.0, 0.5, 20.0,
                  "travel from the extended end over which the latch force falls to 0"),
           ), "seed 000 section 2 and 5: 'the model does not simulate the lock device'"),
    Effect("winding_temperature", "winding temperature above 20 C: the phase resistance "
           "R = R0 (1 + 0.00393 (T - 20))", (
               _p("t_winding_c", "degC", 90.0, 20.0, -40.0, 200.0,
                  "copper temperature of the windings; default: a warm motor after repeated "
                  "strokes, R +27.5 %, 9x a 3 % error on R"),
           ), "seed 001 eq. 11 (copper, alpha = 0.00393 / K)"),
    Effect("magnet_temperature", "magnet temperature above 20 C: torque and back-EMF "
           "constant ke(T) = ke0 (1 - 0.0012 (T - 20))", (
               _p("t_magnet_c", "degC", 100.0, 20.0, -40.0, 180.0,
                  "temperature of the rotor's NdFeB magnets; default: ke -9.6 %, 3x a 3 % "
                  "error on ke; not higher: past ~125 C (ke -13 %) Grounded Mode can no "
                  "longer hold the Nz 3.5 extension (it runs away)"),
           ), "seed 001 section 3.2.4 (Kt falls with temperature); NdFeB remanence -0.12 %/K"),
    Effect("friction", "extra friction at the motor shaft: Coulomb, viscous and a Stribeck "
           "breakaway peak, rising when cold", (
               _p("coulomb_nm", "N*m", 0.015, 0.0, 0.0, 1.0,
                  "extra Coulomb torque; default: half the nominal, worn or under-greased "
                  "bearings and screw, +0.5 A DC on the plateau, 7x the floor"),
               _p("viscous_nms", "N*m*s/rad", 1.5e-5, 0.0, 0.0, 1e-3,
                  "extra viscous torque per rad/s; default: 0.008 N*m at 5000 rpm"),
               _p("breakaway_nm", "N*m", 0.02, 0.0, 0.0, 1.0,
                  "extra breakaway torque at standstill, above the Coulomb level (Stribeck, "
                  "falling as exp(-(w/20 rad/s)^2))"),
               _p("temperature_c", "degC", 20.0, 20.0, -40.0, 120.0,
                  "temperature of bearings and screw: the whole shaft friction (nominal and "
                  "extra) times exp(-(T - 20)/40 K)"),
           ), "seed 001 section 3.2.1 and Fig. 7 (breakaway and running torque vs temperature)"),
    Effect("backdrive_efficiency", "the screw's efficiency when the load drives the motor is "
           "lower than the direct one", (
               _p("ratio", "-", 0.8, 1.0, 0.3, 1.2,
                  "backdrive efficiency / direct efficiency at the same load; default: a "
                  "roller screw's reverse efficiency is typically 0.7-0.9 of its direct one"),
           ), "seed 001 Fig. 7b (driving and reverse efficiency); seed 000 eq. 15"),
    Effect("iron_loss", "stator iron loss as a torque P_iron(w)/w: hysteresis (~w) and eddy "
           "(~w^2) terms",
           (
               _p("hysteresis_w", "W", 6.0, 0.0, 0.0, 200.0,
                  "hysteresis loss at 5000 rpm (scales with speed); default with eddy_w: "
                  "12 W, ~4 % of the motor's ~300 W at speed"),
               _p("eddy_w", "W", 6.0, 0.0, 0.0, 200.0,
                  "eddy-current loss at 5000 rpm (scales with speed squared)"),
           ), "seed 001 eq. 1"),
    Effect("inverter_drop", "inverter conduction drop U_th + R_on I in each conducting "
           "device, and switching loss drawn from the bus", (
               _p("u_th_v", "V", 0.3, 0.0, 0.0, 3.0,
                  "threshold voltage per conducting device; default: a MOSFET bridge lumped "
                  "(the channel has none, the body diodes ~0.8 V for part of each period)"),
               _p("r_on_ohm", "ohm", 0.025, 0.0, 0.0, 0.5,
                  "on-resistance per conducting device; default: MOSFET, shunt and "
                  "busbars, +16 % on the loop's 2 R"),
               _p("e_sw_uj", "uJ", 30.0, 0.0, 0.0, 1000.0,
                  "switching energy per PWM period at 28 V and 10 A (scales with V and I)"),
           ), "seed 001 eq. 8-9"),
    Effect("source_resistance", "resistance of the cable and connectors between the supply "
           "terminals and the ACU", (
               _p("r_source_ohm", "ohm", 0.1, 0.0, 0.0, 2.0,
                  "loop resistance, both leads; default: a few metres of harness, "
                  "connectors, fuse and contactor; 0.3-2.5 V drop at 3-25 A"),
           ), "bench wiring; seed 000 Fig. 2 (the supply feeds the ACU over its harness)"),
    Effect("backlash", "backlash between the screw nut and the rod: the motor crosses the "
           "gap unloaded when the transmitted force reverses", (
               _p("backlash_mm", "mm", 0.15, 0.0, 0.0, 2.0,
                  "total free play at the rod; default: a non-preloaded roller screw with "
                  "the gearbox's play, 4 Hall edges each way, 7x the LVDT's resolution"),
           ), "gearbox and screw free play (two-stage epicyclic and roller screw, seed 000 "
              "section 2)"),
    Effect("hall_offset", "misalignment of the three Hall sensors: the ACU commutates and "
           "counts on edges shifted from the rotor's electrical angle", (
               _p("offset_deg", "deg", 30.0, 0.0, -60.0, 60.0,
                  "Hall offset in electrical degrees (+: the sensors read ahead); default: a "
                  "sensor board off by 7.5 mechanical degrees; at 15 the current rises "
                  "~10 %, no more than +-3 % errors move it"),
           ), "seed 000 section 4.2.2 (modulation from three Hall-effect sensors)"),
)}


# Effects the plant renders and the discrepancy workflow's library has no term for: hidden
# by ``hil synth`` they are the control of its ``unexplained`` verdict (an effect the
# library lacks must be called unexplained, and located). Never candidates; the shift and
# signature tables (docs/effects.md) cover the library only.
OUTSIDE: dict[str, Effect] = {e.name: e for e in (
    Effect("friction_band", "a friction force on the rod over a band of its travel (a dry or "
           "damaged stretch of the rod seal or the screw), against the motion both ways", (
               _p("force_n", "N", 400.0, 0.0, 0.0, 5000.0,
                  "friction force inside the band, between rod and case (the load cell does "
                  "not see it); default: +1.1 A DC across the band in a 28 V, Nz 1 retraction "
                  "(12.8 J of work), ~15x the floor; in an aided extension it brakes what the "
                  "ACU would have"),
               _p("from_mm", "mm", 85.0, 85.0, 0.0, 231.0,
                  "rod position where the band starts (the force rises over 2 mm before it)"),
               _p("to_mm", "mm", 115.0, 115.0, 0.0, 231.0,
                  "rod position where the band ends (the force falls over 2 mm after it); "
                  "must exceed from_mm"),
           ), "outside the library: a position-dependent friction band, as the issue's "
              "example of an effect the library lacks"),
)}
ALL: dict[str, Effect] = {**EFFECTS, **OUTSIDE}  # what a parameter file and hil synth know


class EffectError(ValueError):
    """An effect name, parameter or value that the library does not have."""


def parse_spec(spec: str) -> tuple[str, dict[str, float]]:
    """``NAME`` or ``NAME=key=value,key=value`` (the ``--effect`` option) -> (name,
    overrides). Values are range-checked; unknown names and keys are refused."""
    from drivers.ranges import check_number

    name, _, rest = spec.partition("=")
    name = name.strip()
    if name not in ALL:
        raise EffectError(f"unknown effect {name!r}; the library has: {', '.join(EFFECTS)}; "
                          f"outside it: {', '.join(OUTSIDE)}")
    eff = ALL[name]
    out: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq:
            raise EffectError(f"--effect {spec}: {item!r} is not key=value")
        try:
            par = eff.param(key)
        except KeyError:
            raise EffectError(f"--effect {spec}: effect {name} has no parameter {key!r}; "
                              f"its parameters: {', '.join(p.key for p in eff.params)}") from None
        try:
            value = float(text)
        except ValueError:
            raise EffectError(f"--effect {spec}: {name}.{key} must be a number, got "
                              f"{text!r}") from None
        out[key] = check_number(value, par.bounds, where=f"--effect {name}.{key}", key=key,
                                error=EffectError)
    return name, out


def switched_on(name: str, overrides: dict[str, float] | None = None
                ) -> dict[tuple[str, str], float]:
    """The parameter values of effect ``name`` switched on: its defaults, with
    ``overrides``; as ``{(section, key): value}`` for :meth:`EmaParams.with_values`."""
    eff = ALL[name]
    vals = {p.key: p.default for p in eff.params}
    vals.update(overrides or {})
    return {(eff.section, k): v for k, v in vals.items()}


def active(values: dict[tuple[str, str], float]) -> list[str]:
    """Names of the effects that are on in a set of parameter values."""
    return [e.name for e in ALL.values()
            if any(values.get((e.section, p.key), p.off) != p.off for p in e.params)]


def toml_sections() -> str:
    """The ``[effect_<name>]`` sections of ``params.toml``: every parameter at its off value,
    with its unit and note (tests/test_effects.py checks that the file holds exactly this)."""
    out = []
    for e in ALL.values():
        out.append(f"[{e.section}]  # {e.description}")
        for p in e.params:
            unit = f' unit = "{p.unit}",' if p.unit != "-" else ""
            out.append(f'{p.key} = {{ value = {p.off!r},{unit} note = "effect off at {p.off:g}: '
                       f'{p.note}; default when on {p.default:g} ({e.source})" }}')
        out.append("")
    return "\n".join(out)


def schema() -> dict[tuple[str, str], Range]:
    """Every effect parameter's allowed range, keyed as params.SCHEMA is."""
    return {(e.section, p.key): p.bounds for e in ALL.values() for p in e.params}


def off_values() -> dict[tuple[str, str], float]:
    """Every effect parameter at its off value: the nominal model."""
    return {(e.section, p.key): p.off for e in ALL.values() for p in e.params}


# --- a case's ambient temperature --------------------------------------------------------

AMBIENT_C = 20.0  # the lab: the ambient at which every temperature of the library is given
# The temperatures a cold (or hot) soak moves: a part at rest takes the ambient, so each
# one's value in a parameter file is its temperature in the lab (20 C: the effect off)
# and a case at another ambient shifts it by as much. Approximate: after a soak, before
# the strokes warm anything (a winding's rise above ambient is kept, not modelled).
AMBIENT_PARTS = (("winding_temperature", "t_winding_c"), ("magnet_temperature", "t_magnet_c"),
                 ("friction", "temperature_c"))


# The effects whose own size follows the ambient: friction's extra torque is scaled by the
# bearings' temperature factor, as the nominal friction is. The others' temperatures are
# given as the part's in the lab and a soak moves them with the nominal's (a winding's
# extra resistance, a magnet's lost ke: the same at any ambient), or they have none. A soak
# can tell an effect of this set from one that is not; it cannot tell two of the others
# apart (it only moves the operating point).
FOLLOWS_AMBIENT = frozenset({"friction"})


def at_ambient(prm, ambient_c: float):
    """``prm`` (an :class:`~sim_targets.ema.params.EmaParams`) for a case at ``ambient_c``
    [degC]: the copper, magnet and bearing temperatures of :data:`AMBIENT_PARTS` moved by
    ``ambient_c - 20``, each kept within its parameter's bounds. ``prm`` itself at 20."""
    shift = float(ambient_c) - AMBIENT_C
    if shift == 0.0:
        return prm
    changes = {}
    for name, key in AMBIENT_PARTS:
        par = EFFECTS[name].param(key)
        t = prm[EFFECTS[name].section, key] + shift
        changes[EFFECTS[name].section, key] = min(max(t, par.bounds.lo), par.bounds.hi)
    return prm.with_values(changes, source=f"{prm.source} at {ambient_c:g} C ambient")
