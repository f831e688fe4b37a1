"""Fitting a candidate's coefficients and judging it on held-out strokes.

Each balance's residual is whitened by its noise level (a robust scale of the nominal
residual's block-to-block differences, so that a slow systematic error does not inflate
it). The nuisance coefficients (the nominal parameters' recalibration) are bounded by the
declared tolerance (a uniform prior: the data sheet's +-tolerance): an effect is named
only for what that tolerance cannot explain. Effect coefficients stay inside the
effect's own bounds (scipy's bounded linear least squares).

Residuals of neighbouring blocks are correlated (the sensors' filters, the PI), so the
likelihood counts an *effective* number of independent rows per balance, from the lag-1
autocorrelation of the whitened residual. The score of a candidate on held-out rows is
``sum_b n_eff_b ln(mse_b) + k ln(n_eff)``: the log-likelihood of independent Gaussian
balances with a BIC penalty for its ``k`` parameters. Lower is better.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import product

import numpy as np
from scipy.optimize import lsq_linear

from hil.analysis.discrepancy.candidates import NUISANCE_OFFSETS, NUISANCE_RELATIVE, Candidate
from hil.analysis.discrepancy.terms import Rows, lock_column, subset


def replayed_column(rows: Rows, term: str, grid: dict[str, float]) -> np.ndarray:
    """A term with no closed form, one column per grid value, computed from the model's
    own replay with the effect on (:func:`.workflow.add_replayed_terms`)."""
    (value,) = grid.values()
    return rows.columns.get(f"{term}@{value:g}", np.zeros(rows.n))


# Terms whose column depends on a candidate's grid value: term -> (a column the rows must
# have, the column's function).
GRID_COLUMNS = {
    "lock:unlock_force_n": ("lock:drive", lambda rows, g: lock_column(rows, g["travel_mm"])),
    "hall_offset:scale": ("hall_offset:replayed",
                          lambda rows, g: replayed_column(rows, "hall_offset:scale", g)),
}


@dataclass
class Fit:
    candidate: str
    coefficients: dict[str, float]  # term -> value (effect terms and nuisance)
    std: dict[str, float]  # term -> standard error (correlation-corrected)
    grid: dict[str, float]  # the nonlinear parameters' chosen values
    k: int
    score_train: float
    score_heldout: float = math.nan
    mse_heldout: dict[str, float] = field(default_factory=dict)  # balance -> whitened mse
    n_eff_heldout: dict[str, float] = field(default_factory=dict)  # balance -> rows
    # held-out rows, in the design's order (the same for every candidate): the whitened
    # residual, each row's effective weight, and where the candidate's own terms act
    z_heldout: np.ndarray | None = None
    w_heldout: np.ndarray | None = None
    support: np.ndarray | None = None
    # judged on the effect's own replayed model (workflow.on_own_model; None: not judged
    # there): the held-out score and the share explained of that comparison
    score_own: float | None = None
    explained_own: float | None = None

    @property
    def score(self) -> float:
        """The held-out score the verdict ranks by: on the effect's own model once it
        has been judged there, else on its first-order terms."""
        return self.score_heldout if self.score_own is None else self.score_own

    def pooled_mse(self) -> float:
        """The held-out whitened mean square, balances weighted by their effective rows."""
        n = sum(self.n_eff_heldout.values())
        return (sum(self.mse_heldout[b] * self.n_eff_heldout[b] for b in self.mse_heldout)
                / n if n else math.nan)

    def effect_coefficients(self) -> dict[str, float]:
        return {k: v for k, v in self.coefficients.items() if not k.startswith("nuisance")}


def noise_scale(residual: np.ndarray, stroke: np.ndarray) -> float:
    """Robust noise level of a balance: the MAD of block-to-block differences within each
    stroke, / sqrt(2) (differences of independent noise have twice its variance)."""
    d = [np.diff(residual[stroke == k]) for k in np.unique(stroke)]
    d = np.concatenate([x for x in d if x.size]) if d else np.zeros(0)
    if d.size < 8:
        return float(np.std(residual)) or 1.0
    mad = float(np.median(np.abs(d - np.median(d)))) * 1.4826 / math.sqrt(2.0)
    return mad if mad > 0 else (float(np.std(d)) / math.sqrt(2.0) or 1.0)


def effective_fraction(z: np.ndarray, stroke: np.ndarray) -> float:
    """n_eff / n from the lag-1 autocorrelation ``rho`` of the noise in ``z``, within
    strokes, for an AR(1) noise: ``(1 - rho) / (1 + rho)``.

    ``rho`` is read from the block-to-block *differences* (their lag-1 autocorrelation is
    ``(rho - 1) / 2``), not from ``z`` itself: a smooth systematic error, such as the
    effect being looked for, would otherwise read as correlated noise and shrink the
    very balance that shows it."""
    num = den = 0.0
    for k in np.unique(stroke):
        d = np.diff(z[stroke == k])
        if d.size < 3:
            continue
        d = d - d.mean()
        num += float(np.dot(d[1:], d[:-1]))
        den += float(np.dot(d, d))
    r_d = num / den if den > 0 else -0.5
    rho = min(max(1.0 + 2.0 * r_d, 0.0), 0.98)
    return (1.0 - rho) / (1.0 + rho)


@dataclass
class Design:
    """The whitened system of one candidate (at one grid point) over chosen rows."""

    names: list[str]
    a: np.ndarray
    y: np.ndarray
    balance: np.ndarray  # balance index of each row
    lower: np.ndarray
    upper: np.ndarray


class Fitter:
    """Fits candidates on a set of rows (all balances), with a train/held-out split."""

    def __init__(self, rows: dict[str, Rows], tolerance: float, heldout: set[int],
                 floor: dict[str, float] | None = None):
        """``floor``: per balance, the smallest noise level to assume (the balance's own
        error on the nominal model, :class:`~.calibrate.BalanceError`): a record cleaner
        than the equations that judge it must not make their approximations significant."""
        self.rows = {k: r for k, r in rows.items() if r.n}
        self.tolerance = tolerance
        self.heldout = heldout
        floor = floor or {}
        self.sigma = {k: max(noise_scale(r.residual, r.stroke), floor.get(k, 0.0))
                      for k, r in self.rows.items()}
        self.eff = {k: effective_fraction(r.residual / self.sigma[k], r.stroke)
                    for k, r in self.rows.items()}

    def _columns(self, r: Rows, names: list[str], grid: dict[str, float]) -> np.ndarray:
        cols = []
        for n in names:
            if n in GRID_COLUMNS:
                needs, column = GRID_COLUMNS[n]
                cols.append(column(r, grid) if needs in r.columns else np.zeros(r.n))
            else:
                cols.append(r.columns.get(n, np.zeros(r.n)))
        return np.column_stack(cols) if cols else np.zeros((r.n, 0))

    def design(self, cand: Candidate, grid: dict[str, float], train: bool) -> Design:
        names = list(NUISANCE_RELATIVE) + list(NUISANCE_OFFSETS) + list(cand.terms)
        # per-balance offsets are separate coefficients: one per balance that has one
        names = [n for n in names if any(n in r.columns or n in GRID_COLUMNS
                                         for r in self.rows.values())]
        blocks_a, blocks_y, bal = [], [], []
        offset_names = []
        for bi, (bname, r) in enumerate(self.rows.items()):
            sel = ~np.isin(r.stroke, list(self.heldout)) if train else np.isin(
                r.stroke, list(self.heldout))
            if not sel.any():
                continue
            sub = subset(r, sel)
            a = self._columns(sub, names, grid) / self.sigma[bname]
            # the offset of each balance is its own coefficient
            extra = np.zeros((sub.n, len(self.rows)))
            if "nuisance:offset" in sub.columns:
                extra[:, bi] = sub.columns["nuisance:offset"] / self.sigma[bname]
                a[:, names.index("nuisance:offset")] = 0.0
            blocks_a.append(np.hstack([a, extra]))
            blocks_y.append(sub.residual / self.sigma[bname])
            bal.append(np.full(sub.n, bi))
        offset_names = [f"offset:{b}" for b in self.rows]
        all_names = names + offset_names
        a = np.vstack(blocks_a) if blocks_a else np.zeros((0, len(all_names)))
        y = np.concatenate(blocks_y) if blocks_y else np.zeros(0)
        lower = np.full(len(all_names), -np.inf)
        upper = np.full(len(all_names), np.inf)
        for i, n in enumerate(all_names):
            if n in NUISANCE_RELATIVE:
                lower[i], upper[i] = -self.tolerance, self.tolerance
        for t, lo, hi in zip(cand.terms, cand.lower, cand.upper, strict=True):
            if t in all_names:
                lower[all_names.index(t)], upper[all_names.index(t)] = lo, hi
        return Design(all_names, a, y, np.concatenate(bal) if bal else np.zeros(0, int),
                      lower, upper)

    def solve(self, d: Design) -> tuple[np.ndarray, np.ndarray]:
        """Bounded least squares with the nuisances' prior; (coefficients, standard
        errors).

        The rows are weighted by their balance's effective fraction (correlated blocks
        carry less information than their count), and each relative nuisance gets the
        prior its tolerance implies: a data sheet's +-tol, read as a uniform
        distribution, has a standard deviation tol / sqrt(3). Where an effect's term and
        a nuisance share a direction the data cannot split (the winding temperature and a
        3 % error on R both scale the copper loss), the prior leaves it to the effect,
        as it should: the tolerance is what a real actuator's data sheet allows, the
        effect is what the record shows beyond it."""
        used = np.any(d.a != 0.0, axis=0)
        x = np.zeros(d.a.shape[1])
        std = np.full(x.size, math.nan)
        if not used.any():
            return x, std
        names = list(self.rows)
        w = np.sqrt(np.array([self.eff[names[b]] for b in d.balance])) if d.y.size \
            else np.zeros(0)
        a, y = d.a[:, used] * w[:, None], d.y * w
        prior = [i for i, n in enumerate(np.array(d.names)[used]) if n in NUISANCE_RELATIVE]
        sd = self.tolerance / math.sqrt(3.0)
        rows = np.zeros((len(prior), a.shape[1]))
        for r, i in enumerate(prior):
            rows[r, i] = 1.0 / sd
        a, y = np.vstack([a, rows]), np.concatenate([y, np.zeros(len(prior))])
        sol = lsq_linear(a, y, bounds=(d.lower[used], d.upper[used]),
                         method="bvls" if used.sum() < 40 else "trf")
        x[used] = sol.x
        try:
            std[used] = np.sqrt(np.maximum(np.diag(np.linalg.inv(a.T @ a)), 0.0))
        except np.linalg.LinAlgError:
            pass
        return x, std

    def score(self, d: Design, x: np.ndarray, k: int
              ) -> tuple[float, dict[str, float], dict[str, float]]:
        """Gaussian log-likelihood per balance (effective rows) + BIC penalty; also the
        whitened mse and the effective rows per balance."""
        r = d.y - d.a @ x if d.y.size else d.y
        total, mse, rows = 0.0, {}, {}
        for i, b in enumerate(self.rows):
            sel = d.balance == i
            if not sel.any():
                continue
            mse[b] = float(np.mean(r[sel] ** 2))
            rows[b] = float(sel.sum()) * self.eff[b]
            total += rows[b] * math.log(max(mse[b], 1e-12))
        return total + k * math.log(max(sum(rows.values()), 2.0)), mse, rows

    def fit(self, cand: Candidate) -> Fit:
        """The best grid point on the training rows, then its held-out score."""
        best = None
        keys = list(cand.grid)
        for values in product(*(cand.grid[k] for k in keys)) if keys else [()]:
            grid = dict(zip(keys, values, strict=True))
            d = self.design(cand, grid, train=True)
            x, std = self.solve(d)
            s, _, _ = self.score(d, x, cand.k)
            if best is None or s < best[0]:
                best = (s, grid, d.names, x, std)
        s, grid, names, x, std = best
        fit = Fit(cand.name, dict(zip(names, map(float, x), strict=True)),
                  dict(zip(names, map(float, std), strict=True)), grid, cand.k, s)
        # with no held-out stroke (a single stroke), the training rows are the judgement
        dh = self.design(cand, grid, train=not self.heldout)
        fit.score_heldout, fit.mse_heldout, fit.n_eff_heldout = self.score(dh, x, cand.k)
        names = list(self.rows)
        fit.z_heldout = dh.y - dh.a @ x if dh.y.size else dh.y
        fit.w_heldout = np.array([self.eff[names[b]] for b in dh.balance])
        own = [i for i, n in enumerate(dh.names) if n in cand.terms]
        fit.support = np.any(dh.a[:, own] != 0.0, axis=1) if own else None
        return fit

    def effect_part(self, fit: Fit, cand: Candidate, r: Rows) -> np.ndarray:
        """What ``fit``'s effect terms add to the balance of ``r`` [its unit] (terms
        without a column in ``r``, replayed ones, add nothing)."""
        cols = self._columns(r, list(cand.terms), fit.grid)
        return cols @ np.array([fit.coefficients.get(t, 0.0) for t in cand.terms]) \
            if cand.terms else np.zeros(r.n)

    def residuals(self, fit: Fit, cand: Candidate) -> dict[str, np.ndarray]:
        """Each balance's residual after ``fit``, over all rows, in the balance's unit."""
        out = {}
        names = list(fit.coefficients)
        x = np.array([fit.coefficients[n] for n in names])
        for b, r in self.rows.items():
            cols = []
            for n in names:
                if n.startswith("offset:"):
                    cols.append(np.ones(r.n) if n == f"offset:{b}"
                                and "nuisance:offset" in r.columns else np.zeros(r.n))
                elif n == "nuisance:offset":
                    cols.append(np.zeros(r.n))
                else:
                    cols.append(self._columns(r, [n], fit.grid)[:, 0])
            out[b] = r.residual - np.column_stack(cols) @ x if cols else r.residual
        return out
