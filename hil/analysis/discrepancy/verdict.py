"""The conclusion: one of four verdicts, from the candidates' held-out scores and from what
structure the best of them leaves.

* **effect**: the best candidate beats "none" by at least :data:`EFFECT_MARGIN` of score
  *and* removes at least :data:`EXPLAINED_MIN` of the held-out disagreement (whitened
  mean square, balances weighted by their effective rows), beats every other candidate
  by :data:`AMBIGUOUS_MARGIN` or :data:`AMBIGUOUS_SHARE` of its gain, whichever is
  larger, and leaves no region standing out of the noise;
* **none**: no candidate does, "none" leaves no structure, and no signal-level finding
  (the paper's two gaps, findings.py) holds at :data:`Z_STRUCTURE`;
* **unexplained**: structure remains whatever the library offers: the localisation
  says where;
* **ambiguous between X and Y**: two effects explain the data within that margin of each
  other; or the evidence is split: X scores best but leaves a region standing out on
  its own model, while Y, within :data:`RIVAL_SHARE` of X's gain, leaves none. The
  separating plan is the run that tells them apart.

The leading candidates are first scored on their first-order terms; when that leaves the
record unexplained, they are scored again on their own replayed models
(``workflow.on_own_model``), and that score and explained share are the ones judged. A
rival with one parameter more that the fit switched off (:func:`nested`) is the best one
under another name, not a rival.

The margins are in units of the score (twice a log-likelihood): 10 is "very strong
evidence" on the Kass & Raftery scale of Bayes factors. A score alone is not enough: over
the ~10^4 blocks of a six-case run, a candidate that absorbs a few per cent of what the
+-3 % parameter errors leave gains hundreds of points (measured before the power balance
was split in two: backdrive efficiency +709 on data with nothing hidden, removing 11 %).
The explained share, counted where the effect's terms act, asks the question an engineer
asks: does the effect account for the disagreement, or only nibble at it? Measured on
synthetic six-case data (seed 0): a hidden winding temperature 97 %, a hidden lock 78 %,
the best candidate on data with nothing hidden 0 %.

:data:`EXPLAINED_MIN` is 15 %, not the 30 % it was. On the full sweep (seeds 0-4, stop
20) the best candidate with nothing hidden removed 0-1 % (gains 17-112), while a hidden
backdrive efficiency, the one effect that acts where the extension's limit cycle lives,
removed 21-30 % on its own replayed model (gains 1,700-2,370) and was called
`unexplained` on all five seeds. What it leaves is the cycle's phase, which nothing
explains; 15 % keeps a factor of 15 over the nibbling of clean data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil.analysis.discrepancy.fit import Fit
from hil.analysis.discrepancy.localise import Region

EFFECT_MARGIN = 25.0  # score a candidate must gain over "none" to be named
AMBIGUOUS_MARGIN = 10.0  # two effects closer than this are not told apart...
AMBIGUOUS_SHARE = 0.05  # ...nor closer than this share of the best one's gain
# A rival within this share of the best one's gain that leaves no structure where the best
# leaves some splits the evidence: the score (the effects' first-order terms) favours
# one, the structure (each effect's own model replayed) the other. Measured on a hidden
# inverter drop (six-case, seed 1): winding temperature scores 8 % of the gain better
# but leaves the drop's threshold (0.37 V of V_dem below 5 A, z = 44); the inverter
# drop leaves nothing. Neither is named; the separating plan decides.
RIVAL_SHARE = 0.10
# Pairs of the library with one form in every balance (docs/effects.md's signature table:
# friction's Coulomb and viscous torques and an iron loss's hysteresis and eddy torques are
# both ``c sat(w) + b w`` at the shaft, told apart only by an ambient temperature). Their
# scores differ by what each one's extra shape fits of the noise: on six-case logs with
# either hidden (seeds 0-2), 1-7 % of the gain, and either way round (a hidden friction
# was named iron_loss at 5.3 %). On a record at one ambient they are ambiguous at any
# lead; across ambients, within RIVAL_SHARE of each other (judge's ``one_ambient``).
LOOK_ALIKE = (frozenset({"friction", "iron_loss"}),)
def look_alike(rivals: list[str]) -> bool:
    """The two leading rivals are a :data:`LOOK_ALIKE` pair: only a run at another ambient
    temperature tells them apart (their separating plan has one: separate.choose)."""
    return frozenset(rivals[:2]) in LOOK_ALIKE


EXPLAINED_MIN = 0.15  # share of the held-out mean square an effect must remove
Z_STRUCTURE = 8.0  # a region this many standard errors off is systematic...
SHARE_STRUCTURE = 0.5  # ...if its mean is also this large a share of the noise level


@dataclass
class Verdict:
    verdict: str  # effect | none | unexplained | ambiguous
    effect: str | None
    ranked: list[Fit]
    rivals: list[str] = field(default_factory=list)  # the ambiguous set (best first)
    remaining: list[Region] = field(default_factory=list)  # structure after the best
    reason: str = ""
    # signal-level findings (findings.py) strong enough to rule out "none"
    findings: list = field(default_factory=list)


def explained(fit: Fit, none: Fit) -> float:
    """Share of the nominal model's held-out whitened mean square that ``fit`` removes,
    on the rows where the effect acts (its terms' support: the lock's first millimetres
    of a retraction, the backdrive's aiding-load blocks), balances weighted by their
    effective rows. A local effect is judged where it is, not diluted in the record.
    Once the effect has been judged on its own replayed model, that share is the one."""
    if fit.explained_own is not None:
        return fit.explained_own
    sup = fit.support
    if sup is None or not sup.any() or none.z_heldout is None:
        return 1.0 - fit.pooled_mse() / none.pooled_mse() if none.pooled_mse() > 0 else 0.0
    w = fit.w_heldout[sup]
    before = float(np.sum(w * none.z_heldout[sup] ** 2))
    after = float(np.sum(w * fit.z_heldout[sup] ** 2))
    return 1.0 - after / before if before > 0 else 0.0


def passes_gain(best: Fit, none: Fit) -> bool:
    """``best`` gains the score and explains the share a name needs (structure aside)."""
    return (none.score - best.score >= EFFECT_MARGIN
            and explained(best, none) >= EXPLAINED_MIN)


def nested(rival: Fit, best: Fit) -> bool:
    """``rival`` is ``best`` under another name: it has more parameters and the fit
    switched one of its own off (at a lower bound of 0). The inverter drop with no
    threshold is an on-resistance in the loop, which is what a hotter winding is; the
    record cannot prefer it, and parsimony names the simpler (measured on six-case seed
    1, a 90 C winding hidden: U_th = 0.00 V, within 10 of the winding's score). Only the
    rival is tested: a best candidate nested over a simpler rival is not (not seen)."""
    from hil.analysis.discrepancy.candidates import CANDIDATES

    cand = CANDIDATES[rival.candidate]
    return rival.k > best.k and any(
        lo == 0.0 and rival.coefficients.get(t, 0.0) <= 0.0
        for t, lo in zip(cand.terms, cand.lower, strict=True))


def close_rivals(best: Fit, fits: dict[str, Fit], one_ambient: bool = True) -> list[Fit]:
    """The other effects that pass the gain test and score within :data:`RIVAL_SHARE` of
    ``best``'s gain (or :data:`AMBIGUOUS_MARGIN`) of it, best first; ``best``'s
    :data:`LOOK_ALIKE` partner at any lead on a record at one ambient."""
    none = fits["none"]
    band = max(AMBIGUOUS_MARGIN, RIVAL_SHARE * (none.score - best.score))

    def near(f: Fit) -> bool:
        return f.score - best.score < band or (
            one_ambient and look_alike([f.candidate, best.candidate]))

    return sorted((f for f in fits.values()
                   if f.candidate not in ("none", best.candidate)
                   and near(f) and passes_gain(f, none) and not nested(f, best)),
                  key=lambda f: f.score)


def judge(fits: dict[str, Fit], remaining: dict[str, list[Region]], findings=(), *,
          one_ambient: bool = True) -> Verdict:
    """``fits``: candidate -> its fit (held-out score); ``remaining``: candidate -> the
    regions that still stand out after it; ``findings``: the signal-level findings
    (findings.py). One that holds at :data:`Z_STRUCTURE` rules out ``none``: the lock's
    extra current at a retraction's start (0.9 A rms, z = 26 over six strokes) is a few
    watts of the power balance over a few blocks, under its floor, and plain in the
    current.

    ``one_ambient``: every stroke of the record was run at one ambient temperature. Then
    a :data:`LOOK_ALIKE` pair is the same form in every balance, and whichever of the two
    scores better does so on what its extra shape fits of the noise: the pair is
    ambiguous at any lead (measured: a hidden friction, six-case seed 3, scored as an
    iron loss by 8.6 % of the gain, and by 11.6 % once the rod balance lost a few blocks
    that neither effect touches). Across ambients the score decides, within
    :data:`RIVAL_SHARE`."""
    ranked = sorted(fits.values(), key=lambda f: f.score)
    none = fits["none"]
    effects = [f for f in ranked if f.candidate != "none"]
    best = effects[0] if effects else None
    gain = none.score - best.score if best else 0.0
    share = explained(best, none) if best else 0.0
    if best is None or gain < EFFECT_MARGIN or share < EXPLAINED_MIN:
        left = remaining.get("none", [])
        why = (f"best: {best.candidate}, {gain:.0f} of score ({EFFECT_MARGIN:.0f} needed), "
               f"{100 * share:.0f} % of the disagreement ({100 * EXPLAINED_MIN:.0f} % "
               "needed)") if best else "the library is empty"
        if left:
            return Verdict("unexplained", None, ranked, remaining=left,
                           reason="the nominal model leaves systematic disagreement and no "
                                  f"effect of the library explains it ({why})")
        strong = [f for f in findings if f.holds and abs(f.z) >= Z_STRUCTURE]
        if strong:
            return Verdict("unexplained", None, ranked, findings=strong,
                           reason="the record disagrees with the model at signal level ("
                                  + "; ".join(f.text() for f in strong) + ") and no effect "
                                  f"of the library explains it ({why})")
        return Verdict("none", None, ranked,
                       reason=f"no effect explains enough of the held-out balances ({why})")
    left = remaining.get(best.candidate, [])
    if left:
        clean = [f.candidate for f in close_rivals(best, fits, one_ambient)
                 if f.candidate in remaining and not remaining[f.candidate]]
        if clean:
            return Verdict("ambiguous", None, ranked, rivals=[best.candidate, *clean],
                           remaining=left,
                           reason=f"{best.candidate} scores best but leaves the regions "
                                  f"below standing out; {' and '.join(clean)} "
                                  f"{'leaves' if len(clean) == 1 else 'leave'} none, within "
                                  f"{100 * RIVAL_SHARE:.0f} % of its gain: the record does "
                                  "not tell them apart")
        return Verdict("unexplained", None, ranked, remaining=left,
                       reason=f"{best.candidate} explains {100 * share:.0f} % of the "
                              "disagreement but not all of it: the regions below still "
                              "stand out")
    margin = max(AMBIGUOUS_MARGIN, AMBIGUOUS_SHARE * gain)

    def band(f: Fit) -> float:
        if not look_alike([f.candidate, best.candidate]):
            return margin
        return math.inf if one_ambient else max(margin, RIVAL_SHARE * gain)

    # A rival scores within its band of the best, is not the best under another name,
    # explains its share and leaves nothing standing out; one admitted by the look-alike
    # rule at any lead must also pass the gain test itself.
    rivals = [f.candidate for f in effects
              if f.score - best.score < band(f) and (f is best or not nested(f, best))
              and explained(f, none) >= EXPLAINED_MIN and not remaining.get(f.candidate)
              and (f is best or math.isfinite(band(f)) or passes_gain(f, none))]
    if len(rivals) > 1:
        alike = (" (one torque form at the shaft: only a run at another ambient "
                 "temperature separates them, docs/effects.md)" if look_alike(rivals) else "")
        bands = [band(fits[r]) for r in rivals[1:]]
        near = [b for b in bands if math.isfinite(b)]
        how = ([f"within {max(near):.0f} of score"] if near else []) + (
            ["one form at one ambient temperature, at any lead"] if len(near) < len(bands)
            else [])
        return Verdict("ambiguous", None, ranked, rivals=rivals,
                       reason=f"{' and '.join(rivals)} explain the record "
                              f"{'equally ' if not len(near) < len(bands) else ''}well "
                              f"({'; '.join(how)})" + alike)
    return Verdict("effect", best.candidate, ranked,
                   reason=f"{best.candidate} gains {gain:.0f} of score over the nominal "
                          f"model on held-out strokes, explains {100 * share:.0f} % of the "
                          "disagreement and leaves no structure")
