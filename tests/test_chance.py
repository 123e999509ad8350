"""The conservative chance rows keep P(|xi - p| < D_s) <= alpha at every Sigma (Monte Carlo).

Rows are built exactly as the QP gets them (`agents.mpc.humans`), at random linearization
points, for sigma from 0.05 to 1.5 m, isotropic and anisotropic, alpha 0.1 and 0.01; the worst
point a row admits (on its boundary) is sampled. Then the same through real OSQP solves of the
project's MPC: wherever a plan needs no slack, the intrusion probability is at most alpha.
"""

import numpy as np
import pytest

from agents.mpc.humans import ChanceForm, chance_rows, select_humans, true_slack
from hmpcc.contract.scenario import ControllerConfig
from tests.test_mpc import make

DS = 0.5  # [m] D_s
SIGMAS = (0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5)  # [m]
Z = np.random.default_rng(22).standard_normal((400_000, 2))  # common samples, N(0, I)
MC_TOL = 0.01  # the Monte Carlo estimate's std is <= 8e-4 at these probabilities


def covariance(sigma: float, shape: str) -> np.ndarray:
    """sigma^2 I, or an ellipse of axes sigma and sigma / 3 turned by 30 degrees."""
    if shape == "isotropic":
        return sigma**2 * np.eye(2)
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    rot = np.array([[c, -s], [s, c]])
    return rot @ np.diag([sigma**2, (sigma / 3.0) ** 2]) @ rot.T


def intrusion(p, mu, cov) -> float:
    """P(|xi - p| < D_s), xi ~ N(mu, cov), by sampling."""
    xi = mu + Z @ np.linalg.cholesky(cov).T - p
    return float(np.mean(xi[:, 0] ** 2 + xi[:, 1] ** 2 < DS**2))


def rows_for(mu, cov, alpha, points):
    """The conservative rows of one human at mu, linearized at each of points (K, 2): the QP's
    own code, one step per point."""
    k = len(points)
    means = np.tile(mu, (1, k, 1))
    covs = np.tile(cov, (1, k, 1, 1))
    form = ChanceForm("conservative", alpha, DS)
    h = select_humans(np.zeros(2), means, covs, reach=1e3, t=k, n_max=1, form=form)
    return h, chance_rows(points[:, 0], points[:, 1], h, np.zeros(2))


@pytest.mark.parametrize("shape", ["isotropic", "anisotropic"])
@pytest.mark.parametrize("alpha", [0.1, 0.01])
def test_every_row_admits_only_safe_points(alpha, shape):
    """Linearized anywhere, a row's worst admitted point (its boundary, nearest the mean and
    along it) has P <= alpha + 0.01; the rows are not vacuous, and not far from tight where
    the slab is exact (small sigma: the boundary's P is within a factor 4 of alpha)."""
    rng = np.random.default_rng([22, int(1000 * alpha), len(shape)])
    mu = np.array([1.0, -2.0])
    worst = 0.0
    for sigma in SIGMAS:
        cov = covariance(sigma, shape)
        ang = rng.uniform(-np.pi, np.pi, 6)
        dist = rng.uniform(0.0, 3.0, 6)
        points = mu + dist[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
        h, rows = rows_for(mu, cov, alpha, points)
        for j in range(len(points)):
            if not h.active[j, 0]:  # vacuous: the density's bound holds at every point
                assert intrusion(mu, mu, cov) <= alpha + MC_TOL
                continue
            g = np.array([rows.g_x[j, 0], rows.g_y[j, 0]])
            foot = mu + g * (rows.rhs[j, 0] - g @ mu)  # the boundary's point nearest the mean
            for along in (0.0, 0.3, -0.3):  # and along the boundary, both ways
                p = foot + along * np.array([-g[1], g[0]])
                prob = intrusion(p, mu, cov)
                assert prob <= alpha + MC_TOL, (sigma, shape, j, p, prob)
                worst = max(worst, prob)
        if sigma <= 0.1:  # the slab is nearly exact: the boundary is close to alpha
            p = foot
            assert intrusion(p, mu, cov) >= alpha / 4
    assert worst > alpha / 4  # the test sampled points near the promise, not only far ones


def test_the_paper_form_is_optimistic_at_small_sigma():
    """Why the default changed: at sigma = 0.1 m the paper's boundary has P ~ 0.96."""
    cov = covariance(0.1, "isotropic")
    form = ChanceForm("paper", 0.1, DS)
    mu = np.zeros(2)
    h = select_humans(np.array([1.0, 0.0]), mu[None, None], cov[None, None], 1e3, 1, 1, form)
    rows = chance_rows(np.array([0.1]), np.array([0.0]), h, np.zeros(2))  # inside: projected
    p = np.array([rows.rhs[0, 0], 0.0])  # its boundary on the x axis
    assert p[0] == pytest.approx(0.311, abs=2e-3)
    assert intrusion(p, mu, cov) == pytest.approx(0.96, abs=0.01)


def test_true_slack_is_zero_exactly_outside_the_rows():
    """A plan point on or outside the conservative rows' region needs no slack; inside, it
    needs the shortfall in standard deviations."""
    cov = covariance(0.2, "isotropic")
    form = ChanceForm("conservative", 0.1, DS)
    mu = np.zeros((1, 3, 2))
    covs = np.tile(cov, (1, 3, 1, 1))
    need = DS + form.z * 0.2  # the slab crosses every ray here at sigma 0.2
    positions = np.array([[need + 0.01, 0.0], [0.0, -(need + 0.2)], [need - 0.1, 0.0]])
    slack = true_slack(positions, mu, covs, form)
    np.testing.assert_allclose(slack, [0.0, 0.0, 0.1 / 0.2], atol=1e-9)


@pytest.mark.parametrize("alpha", [0.1, 0.01])
@pytest.mark.parametrize("sigma,shape", [(0.05, "isotropic"), (0.2, "isotropic"),
                                         (0.6, "isotropic"), (1.5, "isotropic"),
                                         (0.4, "anisotropic")])
def test_mpc_plans_without_slack_keep_the_promise(sigma, shape, alpha):
    """Real OSQP solves: a robot drives past a standing human (between it and its centroid);
    every plan step that needs no slack has P <= alpha + 0.01, and some step came within 5 cm
    of what the rows allow (the constraint was active)."""
    mpc = make(alpha=alpha, chance="conservative", safety="none")  # the QP's own rows
    cov = covariance(sigma, shape)
    mu = np.array([3.2, 5.05])
    means, covs = np.tile(mu, (1, 10, 1)), np.tile(cov, (1, 10, 1, 1))
    form = ChanceForm.of(ControllerConfig(alpha=alpha, safety="none"))
    x = np.array([2.0, 5.0]) if sigma < 1.0 else np.array([0.6, 5.0])
    tightest = np.inf
    for _ in range(12):
        plan = mpc.solve(x, [6.0, 5.0], 1.0, human_means=means, human_covs=covs)
        assert plan.ok
        _, rows = rows_for(mu, cov, alpha, plan.positions)
        have = rows.g_x[:, 0] * plan.positions[:, 0] + rows.g_y[:, 0] * plan.positions[:, 1]
        margin = have - rows.rhs[:, 0]  # [m] >= 0: on or outside the rows at the plan
        np.testing.assert_allclose(plan.slack, true_slack(plan.positions, means, covs, form))
        for j in np.flatnonzero(plan.slack < 1e-6):
            assert intrusion(plan.positions[j], mu, cov) <= alpha + MC_TOL, (j, plan.positions)
        active = rows_for(mu, cov, alpha, plan.positions[:1])[0].active[0, 0]
        if active:
            tightest = min(tightest, margin[plan.slack < 1e-6].min(initial=np.inf))
        x = plan.states[1]
    if sigma < 1.5 or alpha < 0.1:  # at sigma 1.5, alpha 0.1 the rows are vacuous (kappa < 0)
        assert tightest < 0.05


@pytest.mark.parametrize("shape", ["isotropic", "anisotropic"])
@pytest.mark.parametrize("alpha", [0.1, 0.01])
def test_with_the_safety_stage_on_the_rows_keep_its_clearance_and_the_promise(alpha, shape):
    """With the stage on, every row's nearest admitted point is at least the stage's clearance
    from the mean (the MPC plans what the stage accepts) and still has P <= alpha + 0.01; with
    it off (the paper's controller) the rows have no floor."""
    from agents.mpc.safety.paths import clearance

    form = ChanceForm.of(ControllerConfig(alpha=alpha))
    assert form.floor == pytest.approx(clearance(DS, alpha)) and form.floor > DS
    assert ChanceForm.of(ControllerConfig(alpha=alpha, safety="none")).floor == 0.0
    rng = np.random.default_rng([23, int(1000 * alpha), len(shape)])
    mu = np.array([1.0, -2.0])
    checked = 0
    for sigma in SIGMAS:
        cov = covariance(sigma, shape)
        ang = rng.uniform(-np.pi, np.pi, 6)
        points = mu + rng.uniform(0.0, 3.0, 6)[:, None] * np.column_stack([np.cos(ang),
                                                                          np.sin(ang)])
        k = len(points)
        h = select_humans(np.zeros(2), np.tile(mu, (1, k, 1)), np.tile(cov, (1, k, 1, 1)),
                          reach=1e3, t=k, n_max=1, form=form)
        if h is None:  # kappa <= 0: the chance constraint holds everywhere, no row
            continue
        rows = chance_rows(points[:, 0], points[:, 1], h, np.zeros(2))
        for j in np.flatnonzero(rows.active[:, 0]):
            g = np.array([rows.g_x[j, 0], rows.g_y[j, 0]])
            offset = rows.rhs[j, 0] - g @ mu  # the boundary's distance from the mean along g
            assert offset >= form.floor - 1e-9, (sigma, j, offset)
            assert intrusion(mu + offset * g, mu, cov) <= alpha + MC_TOL
            checked += 1
    assert checked >= 4 * len(SIGMAS)  # rows at most points (42-48 of 48): the checks ran
