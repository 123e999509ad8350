"""The humans' chance constraints: kappa, which humans get rows, and the linearized rows.

Step j's constraint P(|xi^j - p^j| < D_s) <= alpha (xi^j ~ N(mu^j, Sigma^j)) is approximated
(small disk) by d_M^2(p^j) = (p^j - mu^j)' Sigma^-1 (p^j - mu^j) >= kappa_j. It is linearized
at the previous iterate p if p is outside the ellipse d_M^2 = kappa, else at p's radial
projection onto it (d_M^2 is convex: any point gives a conservative row), and divided by
|grad d_M^2| so that the row is in metres:

    g_hat' (p^j - p_0) + zeta_j c_j >= rhs_j,  c_j = max(1/|grad|, w_j / CHANCE_PRICE_CAP) / Omega

Rows with kappa <= KAPPA_MIN are vacuous.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.mpc.constants import DIRECTION_EPS, GRADIENT_FLOOR, KAPPA_MIN, PRUNE_PAD


def chance_kappa(covs, alpha: float, safety_distance: float) -> np.ndarray:
    """kappa = -2 ln(sqrt(det(2 pi Sigma)) alpha / (pi D_s^2)) for covs (..., 2, 2) [m^2].

    >>> float(chance_kappa(0.2 * np.eye(2), 0.1, 0.5)).__round__(4)
    3.6652
    """
    covs = np.asarray(covs, dtype=float)
    det = covs[..., 0, 0] * covs[..., 1, 1] - covs[..., 0, 1] * covs[..., 1, 0]
    return -np.log((2.0 * np.pi) ** 2 * det) - 2.0 * np.log(alpha / (np.pi * safety_distance**2))


def true_slack(positions, means, covs, alpha: float, safety_distance: float) -> np.ndarray:
    """delta^j (T,) [d_M^2] on the paper's own (nonlinear) chance rows: the largest
    kappa_j - d_M^2(p^j) over the humans at each step, 0 where every row is met.

    positions (T, 2) [m]; means (H, T, 2) [m]; covs (H, T, 2, 2) [m^2].
    """
    t = len(positions)
    if not len(means):
        return np.zeros(t)
    s00, s11 = covs[..., 0, 0], covs[..., 1, 1]
    s01 = 0.5 * (covs[..., 0, 1] + covs[..., 1, 0])
    det = s00 * s11 - s01 * s01
    kappa = chance_kappa(covs, alpha, safety_distance)
    dx = positions[None, :, 0] - means[..., 0]
    dy = positions[None, :, 1] - means[..., 1]
    dm2 = (s11 * dx * dx - 2.0 * s01 * dx * dy + s00 * dy * dy) / det
    return np.where(kappa > KAPPA_MIN, np.maximum(kappa - dm2, 0.0), 0.0).max(axis=0)


@dataclass(frozen=True, slots=True)
class HumanRows:
    """The H humans with rows in one solve, per step and human (T, H).

    mu_x, mu_y [m] predicted means; inv00, inv01, inv11 [1/m^2] Sigma^-1; kappa; active
    (kappa > KAPPA_MIN); fb_x, fb_y the linearization direction for an iterate on a mean.
    """

    mu_x: np.ndarray
    mu_y: np.ndarray
    inv00: np.ndarray
    inv01: np.ndarray
    inv11: np.ndarray
    kappa: np.ndarray
    active: np.ndarray
    fb_x: np.ndarray
    fb_y: np.ndarray
    count: int


@dataclass(frozen=True, slots=True)
class ChanceRows:
    """Linearized chance rows (T, H): g_hat' p~ + delta / |g| >= rhs, centred on p_0.

    g_x, g_y unit gradient; inv_gn 1/|grad d_M^2| [m per d_M^2]; rhs [m]; active mask.
    """

    g_x: np.ndarray
    g_y: np.ndarray
    inv_gn: np.ndarray
    rhs: np.ndarray
    active: np.ndarray
    count: int


def select_humans(p0, means, covs, reach: float, t: int, n_max: int, log_term: float):
    """Rows for the humans that a plan within ``reach`` [m] can come near, nearest first.

    means (H, T, 2), covs (H, T, 2, 2); log_term = 2 ln(alpha / (pi D_s^2)). Returns
    `HumanRows` or None.
    """
    dm = np.hypot(means[..., 0] - p0[0], means[..., 1] - p0[1])  # (H, T)
    s00, s11 = covs[..., 0, 0], covs[..., 1, 1]
    s01 = 0.5 * (covs[..., 0, 1] + covs[..., 1, 0])
    det = s00 * s11 - s01 * s01
    kappa = -np.log((2.0 * np.pi) ** 2 * det) - log_term  # chance_kappa
    lam = 0.5 * (s00 + s11) + np.sqrt(0.25 * (s00 - s11) ** 2 + s01**2)  # largest
    r_kappa = np.sqrt(np.maximum(kappa, 0.0) * lam)  # [m] the ellipse's far extent
    reach_j = reach * np.arange(1, t + 1) / t
    relevant = (dm - reach_j < r_kappa + PRUNE_PAD).any(axis=1)
    keep = np.argsort(dm[:, 0], kind="stable")
    keep = keep[relevant[keep]][:n_max]
    if not len(keep):
        return None
    mu = means[keep].transpose(1, 0, 2)  # (T, H, 2)
    s00, s01, s11, det, kappa = (v[keep].T for v in (s00, s01, s11, det, kappa))
    fb = p0 - mu  # linearization direction when an iterate sits on a mean
    fbn = np.hypot(fb[..., 0], fb[..., 1])
    return HumanRows(
        mu_x=mu[..., 0],
        mu_y=mu[..., 1],
        inv00=s11 / det,
        inv01=-s01 / det,
        inv11=s00 / det,
        kappa=kappa,
        active=kappa > KAPPA_MIN,
        fb_x=np.where(fbn > DIRECTION_EPS, fb[..., 0], 1.0),
        fb_y=np.where(fbn > DIRECTION_EPS, fb[..., 1], 0.0),
        count=len(keep),
    )


def chance_rows(px, py, h: HumanRows, p0) -> ChanceRows:
    """The chance rows linearized at the points px, py (T,) [m], in metres (over |grad|)."""
    mux, muy, i00, i01, i11, kappa = h.mu_x, h.mu_y, h.inv00, h.inv01, h.inv11, h.kappa
    dx, dy = px[:, None] - mux, py[:, None] - muy
    on_mean = dx * dx + dy * dy < DIRECTION_EPS**2
    if on_mean.any():
        dx, dy = np.where(on_mean, h.fb_x, dx), np.where(on_mean, h.fb_y, dy)
    sd = i00 * dx * dx + 2.0 * i01 * dx * dy + i11 * dy * dy  # d_M^2 at the iterate
    inside = sd < kappa
    if inside.any():  # (outside every ellipse, as mostly: the same numbers without these)
        grow = np.where(inside, np.sqrt(np.maximum(kappa, 0.0) / sd), 1.0)
        dx, dy = dx * grow, dy * grow  # radial projection onto the ellipse when inside
        sd = np.where(inside, kappa, sd)
    gx, gy = 2.0 * (i00 * dx + i01 * dy), 2.0 * (i01 * dx + i11 * dy)  # grad d_M^2
    gn = np.maximum(np.hypot(gx, gy), GRADIENT_FLOOR)
    ghx, ghy = gx / gn, gy / gn
    rhs = (kappa - sd) / gn + ghx * (mux + dx - p0[0]) + ghy * (muy + dy - p0[1])
    return ChanceRows(ghx, ghy, 1.0 / gn, rhs, h.active, h.count)


def slack_used(states, p0, chance: ChanceRows | None, t: int) -> np.ndarray:
    """delta^j (T,) [d_M^2]: the largest shortfall of a plan on step j's chance rows (as
    linearized, before any relaxation), i.e. the slack the paper's problem would need."""
    if chance is None:
        return np.zeros(t)
    have = chance.g_x * (states[1:, 0:1] - p0[0]) + chance.g_y * (states[1:, 1:2] - p0[1])
    short = np.where(chance.active, np.maximum(chance.rhs - have, 0.0) / chance.inv_gn, 0.0)
    return short.max(axis=1)
