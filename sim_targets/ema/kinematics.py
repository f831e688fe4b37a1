"""Landing-gear kinematics (seed 000 eq. 11-12, Fig. 6) and the position tables the kernels use.

Geometry: the leg pivots at the origin; the EMA case pivot sits at distance ``d_a`` along
the reference axis and ``e_a`` off it; the horn point (EMA rod end on the leg) turns on a
circle of radius ``g_a``. With the leg angle ``alpha_c`` (0 = retracted):

    l_a(alpha) = hypot(d_a - g_a cos(alpha), e_a + g_a sin(alpha))      (pin-to-pin length)
    x_a(alpha) = l_a(alpha) - l_a_min,  h_a = dx_a / dalpha_c            (eq. 11-12)

The leg's weight moment about its pivot, ``M_w = m g r_cg cos(alpha)``, is largest with the
leg stowed and vanishes as the leg hangs vertical; seen through the horn radius it is the
rod force at 1 g, ``F_1g = M_w / h_a`` (positive = tensile, pulling the rod out, i.e. aiding
extension and opposing retraction, as in the paper).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import layout as L

G = 9.80665  # standard gravity [m/s^2]


@dataclass(frozen=True)
class Kinematics:
    g_a: float
    d_a: float
    e_a: float
    alpha_extended_deg: float
    leg_mass: float
    leg_cg_radius: float

    def pin_length(self, alpha: np.ndarray) -> np.ndarray:
        """EMA pin-to-pin length l_a [m] at leg angle ``alpha`` [rad] (eq. 11)."""
        return np.hypot(self.d_a - self.g_a * np.cos(alpha), self.e_a + self.g_a * np.sin(alpha))

    def horn_radius(self, alpha: np.ndarray) -> np.ndarray:
        """h_a = dx_a/dalpha_c [m/rad] (eq. 12), analytic derivative of :meth:`pin_length`."""
        c, s = np.cos(alpha), np.sin(alpha)
        dx, dy = self.d_a - self.g_a * c, self.e_a + self.g_a * s
        return (dx * self.g_a * s + dy * self.g_a * c) / np.hypot(dx, dy)

    def sample(self, n: int = 4001) -> dict[str, np.ndarray]:
        """Leg angle, rod stroke, horn radius and F_1g on a uniform grid of leg angles."""
        alpha = np.linspace(0.0, math.radians(self.alpha_extended_deg), n)
        x = self.pin_length(alpha) - self.pin_length(alpha[:1])
        h = self.horn_radius(alpha)
        if np.any(h <= 1e-4):
            raise ValueError("kinematics pass through a dead centre (h_a <= 0.1 mm): "
                             "adjust [kinematics] d_a / e_a / alpha_extended")
        f1g = self.leg_mass * G * self.leg_cg_radius * np.cos(alpha) / h
        return {"alpha": alpha, "x": x, "h": h, "f1g": f1g}

    def table(self, *, kx: float, tau_g: float, j_motor: float, j_gear: float, j_screw: float,
              m_nut: float, j_leg: float, n: int = 2048) -> tuple[np.ndarray, float, float]:
        """Tabulate F_1g, J_tot (eq. 16) and dJ_tot/dx on a uniform rod-position grid.

        Returns ``(tab, stroke, inv_dx)``. The kernels interpolate linearly; 2048 rows keep
        the interpolation error of F_1g below 0.01 %.
        """
        s = self.sample()
        stroke = float(s["x"][-1])
        xg = np.linspace(0.0, stroke, n)
        h = np.interp(xg, s["x"], s["h"])
        tab = np.zeros((n, L.N_TAB))
        tab[:, L.T_F1G] = np.interp(xg, s["x"], s["f1g"])
        # eq. 16 written with kx = p_s / (2 pi tau_g): the nut moves kx per motor radian and
        # the leg turns kx / h_a per motor radian.
        tab[:, L.T_JTOT] = j_motor + j_gear + j_screw / tau_g**2 + kx**2 * (m_nut + j_leg / h**2)
        tab[:, L.T_DJDX] = np.gradient(tab[:, L.T_JTOT], xg)
        return tab, stroke, (n - 1) / stroke
