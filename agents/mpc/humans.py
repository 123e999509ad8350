"""The humans' chance constraints: which humans get rows, and the rows, linearized, in metres.

Step j's constraint is P(|xi^j - p^j| < D_s) <= alpha with xi^j ~ N(mu^j, Sigma^j). Two forms
(`controller.chance`, docs/design.md §4):

- ``"paper"``: the small-disk approximation d_M^2(p^j) >= kappa_j, d_M^2 = (p - mu)' Sigma^-1
  (p - mu), kappa = -2 ln(sqrt(det(2 pi Sigma)) alpha / (pi D_s^2)); linearized at the previous
  iterate p if it is outside the ellipse d_M^2 = kappa, else at its radial projection onto it.
  Optimistic at small Sigma (sigma 0.1 m: P = 0.96 on its boundary at alpha 0.1).
- ``"conservative"`` (default): with a the unit vector from mu^j to the linearization point,
  the less demanding of two half-planes each of which implies P <= alpha (and neither nearer
  the mean than `ChanceForm.floor`, the safety stage's clearance when the stage is on):
  the slab a'(p - mu) >= D_s + z_alpha sqrt(a' Sigma a), z_alpha = Phi^-1(1 - alpha) (the disk
  lies in {a'(xi - p) > -D_s}), and the tangent at the ray's crossing of the inflated ellipse
  d_M(p) >= sqrt(kappa) + D_s / sqrt(lambda_min(Sigma)) (the density's largest value on the
  disk times its area is <= alpha there). Vacuous (no row) when kappa <= 0, where that bound
  holds everywhere.

Every row is g_hat' (p^j - p_0) + zeta_j c_j >= rhs_j, in metres (g_hat a unit normal), with
c_j = max(s_j, w_j / CHANCE_PRICE_CAP) / Omega and s_j metres per unit of slack: 1/|grad d_M^2|
(slack in d_M^2, paper) or the std of g_hat' xi (slack in standard deviations, conservative).
Rows with kappa <= KAPPA_MIN are vacuous.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from statistics import NormalDist

import numpy as np

from agents.mpc.constants import DIRECTION_EPS, GRADIENT_FLOOR, KAPPA_MIN, PRUNE_PAD
from agents.mpc.safety.paths import clearance


def chance_kappa(covs, alpha: float, safety_distance: float) -> np.ndarray:
    """kappa = -2 ln(sqrt(det(2 pi Sigma)) alpha / (pi D_s^2)) for covs (..., 2, 2) [m^2].

    >>> float(chance_kappa(0.2 * np.eye(2), 0.1, 0.5)).__round__(4)
    3.6652
    """
    covs = np.asarray(covs, dtype=float)
    det = covs[..., 0, 0] * covs[..., 1, 1] - covs[..., 0, 1] * covs[..., 1, 0]
    return -np.log((2.0 * np.pi) ** 2 * det) - 2.0 * np.log(alpha / (np.pi * safety_distance**2))


@dataclass(frozen=True, slots=True)
class ChanceForm:
    """How the chance rows are written: form ("paper" | "conservative"), alpha, D_s [m], and
    floor [m]: the least distance a conservative row keeps from the mean (0: none); with
    log_term, kappa's constant part, and z, the slab's margin [std], derived from them."""

    form: str
    alpha: float
    safety_distance: float
    floor: float = 0.0
    # worked out once (the rows ask for them at every linearization)
    log_term: float = field(init=False, repr=False, compare=False)
    z: float = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        # 2 ln(alpha / (pi D_s^2)), kappa's constant part
        object.__setattr__(self, "log_term",
                           2.0 * np.log(self.alpha / (np.pi * self.safety_distance**2)))
        # z_alpha = Phi^-1(1 - alpha), the slab's margin in standard deviations
        object.__setattr__(self, "z", NormalDist().inv_cdf(1.0 - self.alpha))

    @classmethod
    def of(cls, controller) -> ChanceForm:
        """From a ``ControllerConfig``: its `chance`, `alpha` and `safety_distance`; with the
        safety stage on, the floor is the stage's clearance (`paths.clearance`), so that the
        MPC plans what the stage accepts (``controller.safety = "none"``: no floor)."""
        floor = 0.0
        if controller.safety != "none":
            floor = clearance(controller.safety_distance, controller.alpha)
        return cls(controller.chance, controller.alpha, controller.safety_distance, floor)


def everyone_rows(means, covs, form: ChanceForm) -> HumanRows | None:
    """The conservative form's `HumanRows` of every human (means (H, T, 2), covs (H, T, 2, 2)),
    centred at the origin: what `true_slack` checks plans against (None for the paper's form
    or nobody), to build once for many plans."""
    if form.form != "conservative" or not len(means):
        return None
    return _human_rows(np.zeros(2), means, covs, np.arange(len(means)), form)


def true_slack(positions, means, covs, form: ChanceForm, rows: HumanRows | None = None
               ) -> np.ndarray:
    """delta^j (T,) on the nonlinear chance rows at the plan: the largest shortfall over the
    humans at each step, 0 where every row is met. Paper: kappa_j - d_M^2(p^j) [d_M^2];
    conservative: the rows written at the plan's own points, short by [standard deviations].

    positions (T, 2) [m]; means (H, T, 2) [m]; covs (H, T, 2, 2) [m^2]; rows: their
    `everyone_rows`, if already built.
    """
    t = len(positions)
    if not len(means):
        return np.zeros(t)
    if form.form == "conservative":
        h = rows if rows is not None else everyone_rows(means, covs, form)
        ch = chance_rows(positions[:, 0], positions[:, 1], h, np.zeros(2))
        have = ch.g_x * positions[:, 0:1] + ch.g_y * positions[:, 1:2]
        short = np.where(ch.active, np.maximum(ch.rhs - have, 0.0) / ch.inv_gn, 0.0)
        return short.max(axis=1)
    s00, s11 = covs[..., 0, 0], covs[..., 1, 1]
    s01 = 0.5 * (covs[..., 0, 1] + covs[..., 1, 0])
    det = s00 * s11 - s01 * s01
    kappa = -np.log((2.0 * np.pi) ** 2 * det) - form.log_term  # chance_kappa
    dx = positions[None, :, 0] - means[..., 0]
    dy = positions[None, :, 1] - means[..., 1]
    dm2 = (s11 * dx * dx - 2.0 * s01 * dx * dy + s00 * dy * dy) / det
    return np.where(kappa > KAPPA_MIN, np.maximum(kappa - dm2, 0.0), 0.0).max(axis=0)


@dataclass(frozen=True, slots=True)
class HumanRows:
    """The H humans with rows in one solve, per step and human (T, H).

    mu_x, mu_y [m] predicted means; s00, s01, s11 [m^2] Sigma; inv00, inv01, inv11 [1/m^2]
    Sigma^-1; kappa; rho the inflated ellipse's Mahalanobis radius (conservative form);
    active (kappa > KAPPA_MIN); fb_x, fb_y the linearization direction for an iterate on a
    mean; form the `ChanceForm`.
    """

    mu_x: np.ndarray
    mu_y: np.ndarray
    s00: np.ndarray
    s01: np.ndarray
    s11: np.ndarray
    inv00: np.ndarray
    inv01: np.ndarray
    inv11: np.ndarray
    kappa: np.ndarray
    rho: np.ndarray
    active: np.ndarray
    fb_x: np.ndarray
    fb_y: np.ndarray
    count: int
    form: ChanceForm


@dataclass(frozen=True, slots=True)
class ChanceRows:
    """Linearized chance rows (T, H): g_hat' p~ + delta / |g| >= rhs, centred on p_0.

    g_x, g_y unit normal; inv_gn [m per unit of slack]: 1/|grad d_M^2| (paper) or the std
    of g_hat' xi (conservative); rhs [m]; active mask.
    """

    g_x: np.ndarray
    g_y: np.ndarray
    inv_gn: np.ndarray
    rhs: np.ndarray
    active: np.ndarray
    count: int


def _spread(covs):
    """Sigma's entries (symmetrized), det, and largest and smallest eigenvalues."""
    s00, s11 = covs[..., 0, 0], covs[..., 1, 1]
    s01 = 0.5 * (covs[..., 0, 1] + covs[..., 1, 0])
    det = s00 * s11 - s01 * s01
    half = np.sqrt(0.25 * (s00 - s11) ** 2 + s01**2)
    mid = 0.5 * (s00 + s11)
    return s00, s01, s11, det, mid + half, np.maximum(mid - half, det / (mid + half))


def select_humans(p0, means, covs, reach: float, t: int, n_max: int, form: ChanceForm):
    """Rows for the humans that a plan within ``reach`` [m] can come near, nearest first.

    means (H, T, 2), covs (H, T, 2, 2). Returns `HumanRows` or None.
    """
    dm = np.hypot(means[..., 0] - p0[0], means[..., 1] - p0[1])  # (H, T)
    s00, s01, s11, det, lam, lam_min = _spread(covs)
    kappa = -np.log((2.0 * np.pi) ** 2 * det) - form.log_term  # chance_kappa
    root = np.sqrt(np.maximum(kappa, 0.0))
    if form.form == "conservative":  # the farther a row's boundary can be from the mean
        far = np.minimum(form.safety_distance + max(form.z, 0.0) * np.sqrt(lam),
                         (root + form.safety_distance / np.sqrt(lam_min)) * np.sqrt(lam))
        far = np.where(kappa > KAPPA_MIN, np.maximum(far, form.floor), 0.0)
    else:
        far = np.sqrt(np.maximum(kappa, 0.0) * lam)  # [m] the ellipse's far extent
    reach_j = reach * np.arange(1, t + 1) / t
    relevant = (dm - reach_j < far + PRUNE_PAD).any(axis=1)
    keep = np.argsort(dm[:, 0], kind="stable")
    keep = keep[relevant[keep]][:n_max]
    if not len(keep):
        return None
    return _human_rows(p0, means, covs, keep, form, (s00, s01, s11, det, lam, lam_min))


def _human_rows(p0, means, covs, keep, form: ChanceForm, spread=None) -> HumanRows:
    """`HumanRows` of the humans ``keep`` (indices into means (H, T, 2), covs (H, T, 2, 2));
    ``spread``: `_spread` of every cov, if already worked out."""
    mu = means[keep].transpose(1, 0, 2)  # (T, H, 2)
    s00, s01, s11, det, _, lam_min = (v[keep].T for v in (spread or _spread(covs)))
    kappa = -np.log((2.0 * np.pi) ** 2 * det) - form.log_term  # chance_kappa
    rho = np.sqrt(np.maximum(kappa, 0.0)) + form.safety_distance / np.sqrt(lam_min)
    fb = p0 - mu  # linearization direction when an iterate sits on a mean
    fbn = np.hypot(fb[..., 0], fb[..., 1])
    return HumanRows(
        mu_x=mu[..., 0],
        mu_y=mu[..., 1],
        s00=s00,
        s01=s01,
        s11=s11,
        inv00=s11 / det,
        inv01=-s01 / det,
        inv11=s00 / det,
        kappa=kappa,
        rho=rho,
        active=kappa > KAPPA_MIN,
        fb_x=np.where(fbn > DIRECTION_EPS, fb[..., 0], 1.0),
        fb_y=np.where(fbn > DIRECTION_EPS, fb[..., 1], 0.0),
        count=len(keep),
        form=form,
    )


def chance_rows(px, py, h: HumanRows, p0) -> ChanceRows:
    """The chance rows linearized at the points px, py (T,) [m], in metres."""
    mux, muy = h.mu_x, h.mu_y
    dx, dy = px[:, None] - mux, py[:, None] - muy
    on_mean = dx * dx + dy * dy < DIRECTION_EPS**2
    if on_mean.any():
        dx, dy = np.where(on_mean, h.fb_x, dx), np.where(on_mean, h.fb_y, dy)
    if h.form.form == "conservative":
        return _conservative_rows(dx, dy, h, p0)
    i00, i01, i11, kappa = h.inv00, h.inv01, h.inv11, h.kappa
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


def _conservative_rows(dx, dy, h: HumanRows, p0) -> ChanceRows:
    """The conservative form's rows along a = (dx, dy) / |(dx, dy)| from each mean: the slab
    or the inflated ellipse's tangent, whichever crosses the ray nearer the mean."""
    n = np.hypot(dx, dy)
    ax, ay = dx / n, dy / n
    s00, s01, s11 = h.s00, h.s01, h.s11
    sig_a = np.sqrt(s00 * ax * ax + 2.0 * s01 * ax * ay + s11 * ay * ay)  # std of a' xi
    floor = h.form.floor
    t_slab = np.maximum(h.form.safety_distance + h.form.z * sig_a, floor)  # [m] slab's crossing
    wx, wy = h.inv00 * ax + h.inv01 * ay, h.inv01 * ax + h.inv11 * ay  # Sigma^-1 a
    m2 = ax * wx + ay * wy  # a' Sigma^-1 a
    wn = np.hypot(wx, wy)
    ex, ey = wx / wn, wy / wn  # the ellipse's normal where the ray crosses it
    t_ell = h.rho / np.sqrt(m2)  # [m] where the inflated ellipse crosses the ray
    r_ell = t_ell * m2 / wn  # its tangent's offset along (ex, ey)
    sig_e = np.sqrt(s00 * ex * ex + 2.0 * s01 * ex * ey + s11 * ey * ey)
    slab = (t_slab <= t_ell) | (t_ell < floor)  # the ellipse only where it keeps the floor
    gx, gy = np.where(slab, ax, ex), np.where(slab, ay, ey)
    r = np.where(slab, t_slab, r_ell)
    rhs = r + gx * (h.mu_x - p0[0]) + gy * (h.mu_y - p0[1])
    return ChanceRows(gx, gy, np.where(slab, sig_a, sig_e), rhs, h.active, h.count)


def slack_used(states, p0, chance: ChanceRows | None, t: int) -> np.ndarray:
    """delta^j (T,): the largest shortfall of a plan on step j's chance rows (as linearized,
    before any relaxation), i.e. the slack the problem would need (in the form's units)."""
    if chance is None:
        return np.zeros(t)
    have = chance.g_x * (states[1:, 0:1] - p0[0]) + chance.g_y * (states[1:, 1:2] - p0[1])
    short = np.where(chance.active, np.maximum(chance.rhs - have, 0.0) / chance.inv_gn, 0.0)
    return short.max(axis=1)
