"""HMPCC MPC on OSQP: the paper's proposition, the chance constraint, obstacles, fallbacks."""

import dataclasses

import numpy as np
import pytest
from scipy.stats import ncx2

from agents.mpc import HmpccMpc, OsqpAdapter, Plan, chance_kappa, convex_halfplanes
from agents.mpc.obstacles import edge_table, near_distances, near_pieces, support
from agents.mpc.safety.backup import first_distinct
from agents.prediction import HumanPredictor
from hmpcc.contract.scenario import ControllerConfig
from hmpcc.model.dynamics import make_dynamics

DT = 0.1  # [s]
SQUARE = convex_halfplanes([[0, 0], [10, 0], [10, 10], [0, 10]])
FAR = convex_halfplanes([[-100, -100], [100, -100], [100, 100], [-100, 100]])
RADIUS = 0.1  # [m]


def make(
    name="single_integrator", boundary=SQUARE, bounds=None, osqp_settings=None, solver=None, **cfg
):
    dyn = make_dynamics(name)
    lo, hi = dyn.default_bounds() if bounds is None else bounds
    return HmpccMpc(
        dyn,
        ControllerConfig(**cfg),
        DT,
        lo,
        hi,
        1.5,
        RADIUS,
        boundary,
        osqp_settings=osqp_settings,
        solver=solver,
    )


class SpyAdapter(OsqpAdapter):
    """The real OSQP adapter, recording what the MPC sends: the length of every A update, and
    per QP solve [the limit OSQP held (read back from OSQP), the iterations it used]."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.a_updates, self.solves = [], []

    def update(self, q, lo, hi, ax, px):
        if ax is not None:
            self.a_updates.append(len(ax))
        super().update(q, lo, hi, ax, px)

    def solve(self):
        res = super().solve()
        self.solves.append([self.held_max_iter(), res.iter])
        return res


class InfeasibleAdapter(OsqpAdapter):
    """Every solve reported primal infeasible (OSQP's status 3)."""

    def solve(self):
        return dataclasses.replace(super().solve(), status="primal infeasible", status_val=3)


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def dist_to_box(p, b):
    lo, hi = b.min(axis=0), b.max(axis=0)
    return np.hypot(*np.maximum(np.maximum(lo - p, p - hi), 0.0).T)


def isotropic_predictions(means):
    """(H, T, 2) means with the default covariances (0.1 + 0.1 j) I."""
    t = means.shape[1]
    var = 0.1 + 0.1 * np.arange(1, t + 1)
    return means, np.broadcast_to(var[:, None, None] * np.eye(2), (len(means), t, 2, 2)).copy()


def test_proposition_1_first_input_points_at_the_centroid():
    """Single integrator, convex, no obstacles or humans: u^0 is parallel to C - p."""
    mpc = make(boundary=FAR, bounds=([-100.0, -100.0], [100.0, 100.0]))
    rng = np.random.default_rng(0)
    for _ in range(6):
        p = rng.uniform(-5, 5, 2)
        c = p + rng.uniform(-4, 4, 2)
        mpc.reset()
        plan = mpc.solve(p, c, 0.7)
        assert plan.ok and not plan.fallback
        d = c - p
        cosine = plan.u[0] @ d / (np.linalg.norm(plan.u[0]) * np.linalg.norm(d))
        assert cosine > 0.999, (c, p, plan.u[0])
        assert np.linalg.norm(plan.states[-1] - c) < np.linalg.norm(d)  # and it gets closer


def test_small_disk_approximation_on_its_boundary():
    """Exact P(|xi - p| < D_s) on the boundary d_M^2 = kappa: 0.120, 0.107, 0.101 (j = 1..3)."""
    var = 0.1 * (np.arange(1, 4) + 1)  # Sigma^j = 0.1 (j + 1) I
    kappa = chance_kappa(var[:, None, None] * np.eye(2), alpha=0.1, safety_distance=0.5)
    np.testing.assert_allclose(kappa, [3.6652, 2.8542, 2.2789], atol=1e-4)
    exact = ncx2.cdf(0.5**2 / var, df=2, nc=kappa)  # |xi - p|^2 / var is non-central chi^2
    np.testing.assert_allclose(exact, [0.120, 0.107, 0.101], atol=1e-3)
    z = np.random.default_rng(1).standard_normal((200_000, 2))
    for v, k, pe in zip(var, kappa, exact, strict=True):  # and by sampling
        xi = np.sqrt(v) * z + [np.sqrt(k * v), 0.0]  # the mean at the boundary distance
        assert np.mean(np.hypot(xi[:, 0], xi[:, 1]) < 0.5) == pytest.approx(pe, abs=3e-3)
    # vacuous when the covariance is large (sigma > 1.118 m at alpha 0.1, D_s 0.5)
    assert chance_kappa(1.3 * np.eye(2), 0.1, 0.5) < 0.0 < chance_kappa(1.2 * np.eye(2), 0.1, 0.5)


Z = np.random.default_rng(2).standard_normal((200_000, 2))  # common samples, N(0, I)


def check_plan_against_humans(plan, means, covs, alpha=0.1, ds=0.5):
    """Monte-Carlo check of the steps j whose slack is ~0; returns min(|p^j - mu^j| - r_j).

    Steps farther than 0.5 m outside the kappa-boundary are not sampled (their probability is
    below 1e-3 at these covariances); every step nearer is, with 200k samples.
    """
    kappa = chance_kappa(covs, alpha, ds)  # (H, T)
    gaps = []
    for h in range(len(means)):
        for j in range(means.shape[1]):
            p = plan.states[j + 1, :2]
            sigma = np.sqrt(covs[h, j, 0, 0])
            gap = np.linalg.norm(p - means[h, j]) - np.sqrt(max(kappa[h, j], 0.0)) * sigma
            gaps.append(gap)
            if plan.slack[j] < 1e-6 and gap < 0.5:
                xi = means[h, j] - p + sigma * Z
                prob = np.mean(xi[:, 0] ** 2 + xi[:, 1] ** 2 < ds**2)
                assert prob <= alpha + 0.03, (h, j, prob)
    return min(gaps)


QP_ONLY = {"safety": "none"}  # the QP's own rows, without the safety stage (test_safety.py)


def test_chance_constraint_static_human_between_robot_and_centroid():
    mpc = make(chance="paper", **QP_ONLY)  # the paper's rows (tests/test_chance.py: the default's)
    means, covs = isotropic_predictions(np.tile([3.2, 5.05], (1, 10, 1)))
    x = np.array([2.0, 5.0])
    closest = np.inf
    for _ in range(12):  # closed loop: the robot drives toward C, around the human
        plan = mpc.solve(x, [6.0, 5.0], 1.0, human_means=means, human_covs=covs)
        assert plan.ok
        closest = min(closest, check_plan_against_humans(plan, means, covs))
        x = plan.states[1]
    assert closest < 0.05  # the constraint was active: the plan went to the kappa-boundary
    assert np.linalg.norm(x - [6.0, 5.0]) < 4.0 - 0.9  # and it did progress past the human


@pytest.mark.parametrize("name", ["single_integrator", "unicycle"])
def test_chance_constraint_human_walking_at_the_robot(name):
    mpc = make(name, chance="paper", **QP_ONLY)
    dyn = mpc.dynamics
    pred = HumanPredictor(horizon=10, dt=DT)
    human = np.array([5.0, 5.1])
    x = dyn.initial_state([2.0, 5.0, 0.0])
    closest = np.inf
    for step in range(14):
        pred.observe(step, [0], human[None])
        means, covs = pred.predict([0])
        plan = mpc.solve(x, [7.0, 5.0], 1.0, human_means=means, human_covs=covs)
        assert plan.ok
        if step >= 1:  # from the second observation on, the human is predicted to walk
            closest = min(closest, check_plan_against_humans(plan, means, covs))
        x = dyn.step(x, plan.u[0], DT)
        human = human + [-1.0 * DT, 0.0]  # 1 m/s straight at the robot
    assert closest < 0.05


@pytest.mark.parametrize("name", ["single_integrator", "double_integrator"])
def test_box_obstacle_in_the_way(name):
    mpc = make(name)
    b = box(4.0, 4.7, 4.6, 5.3)
    x = mpc.dynamics.initial_state([1.0, 5.0])
    for _ in range(70):
        plan = mpc.solve(x, [9.0, 5.4], 1.0, obstacles=(b,))
        assert plan.ok
        assert np.all(dist_to_box(plan.positions, b) >= 0.5 - 1e-2)  # D_s, after SQP
        x = mpc.dynamics.step(x, plan.u[0], DT)
        assert dist_to_box(x[None, :2], b)[0] >= 0.5 - 1e-2
    assert np.linalg.norm(x[:2] - [9.0, 5.4]) < 0.5  # it went around, not stuck behind


def test_boundary_is_never_crossed():
    mpc = make()  # a centroid outside the square: the plan stops at the wall, less the radius
    x = np.array([8.0, 5.0])
    for _ in range(20):
        plan = mpc.solve(x, [12.0, 5.0], 1.0)
        # OSQP's tolerance is eps_abs + eps_rel |Az|_inf ~ 3e-3 m here
        assert np.all(plan.positions[:, 0] <= 10.0 - RADIUS + 5e-3)
        x = plan.states[1]
    assert x[0] == pytest.approx(10.0 - RADIUS, abs=1e-2)


def test_circle_obstacle_and_buffered_voronoi_rows():
    mpc = make()
    x = np.array([2.0, 2.0])
    neighbor = np.array([4.0, 2.0])  # in the way: the bisector is x = 3
    for _ in range(30):
        plan = mpc.solve(x, [6.0, 2.0], 1.0, circles=[[2.0, 3.2, 0.3]], neighbors=[neighbor])
        assert plan.ok
        # (p_l - p_0)' p <= (p_l - p_0)'(p_0 + p_l) / 2 - radius |p_l - p_0|
        n = (neighbor - x) / np.linalg.norm(neighbor - x)  # the row in metres
        assert np.all(plan.positions @ n <= n @ (x + neighbor) / 2 - RADIUS + 5e-3)
        assert np.all(np.hypot(*(plan.positions - [2.0, 3.2]).T) - 0.3 >= 0.5 - 1e-2)
        x = plan.states[1]
        assert np.linalg.norm(x - neighbor) >= 2 * RADIUS  # no contact, even when going round
    assert x[0] > 2.9 - 5e-3  # it pressed on to its buffered cell (and may slip round it)


def test_pushed_inside_the_safety_distance_is_relaxed_not_infeasible():
    """A robot already 0.3 m from a box (D_s = 0.5) still gets a QP plan that never closes in."""
    mpc = make()
    b = box(4.0, 4.0, 6.0, 6.0)
    x = np.array([3.7, 5.0])
    d0 = dist_to_box(x[None], b)[0]
    plan = mpc.solve(x, [5.0, 5.0], 1.0, obstacles=(b,))  # the centroid is behind the box
    assert plan.ok and not plan.fallback
    assert np.all(dist_to_box(plan.positions, b) >= d0 - 1e-3)
    # and with a neighbour closer than the buffered cell allows
    plan = mpc.solve(x, [5.0, 5.0], 1.0, neighbors=[[3.75, 5.0]])
    assert plan.ok and not plan.fallback
    assert np.all(plan.positions[:, 0] <= x[0] + 1e-3)


def test_fallback_never_returns_nan():
    mpc = make("double_integrator", **QP_ONLY)
    lo, hi = mpc.u_min, mpc.u_max
    x = np.array([5.0, 5.0, 1.0, -0.5])
    plan = mpc.solve(x, [np.nan, 5.0], 1.0)  # no previous plan: brake
    assert plan.fallback and not plan.ok and "stopped" in plan.status
    assert np.all(np.isfinite(plan.u)) and np.all(np.isfinite(plan.states))
    assert np.all((plan.u >= lo - 1e-12) & (plan.u <= hi + 1e-12))
    np.testing.assert_allclose(plan.u[0], [-1.5, 1.5])  # the braking acceleration
    good = mpc.solve(x, [7.0, 5.0], 1.0)
    assert good.ok
    x1 = mpc.dynamics.step(x, good.u[0], DT)
    means, covs = isotropic_predictions(np.full((1, 10, 2), np.nan))
    plan = mpc.solve(x1, [7.0, 5.0], 1.0, human_means=means, human_covs=covs)
    assert plan.fallback and "shifted previous plan" in plan.status
    np.testing.assert_allclose(plan.u[:-1], good.u[1:])  # the previous plan, shifted
    assert np.all(np.isfinite(plan.u)) and np.all(np.abs(plan.u) <= 1.5 + 1e-12)
    # every solve's status is checked: a QP reported infeasible gives a fallback too
    uni = make("unicycle", solver=InfeasibleAdapter)  # a factory, or an instance
    plan = uni.solve([5.0, 5.0, 0.0], [8.0, 6.0], 1.0)
    assert plan.fallback and "primal infeasible" in plan.status
    assert np.all(plan.u == 0.0)  # no previous plan: the unicycle stops
    # an iteration limit hit far from convergence: the iterate is checked against the rows
    starved = make("unicycle", osqp_settings={"max_iter": 1, "check_termination": 1})
    means, covs = isotropic_predictions(np.tile([5.6, 5.0], (1, 10, 1)))
    plan = starved.solve([5.0, 5.0, 0.0], [8.0, 5.0], 1.0, human_means=means, human_covs=covs)
    assert "maximum iterations" in plan.status
    assert plan.fallback or "accepted" in plan.status
    assert np.all(np.isfinite(plan.u)) and np.all(np.abs(plan.u) <= 1.5)
    with pytest.raises(ValueError):  # inconsistent bounds are refused up front
        make(bounds=([1.0, -1.5], [-1.0, 1.5]))
    with pytest.raises(ValueError):
        mpc.solve(x[:2], [7.0, 5.0], 1.0)


def test_sparsity_pattern_is_fixed():
    spy = SpyAdapter()
    mpc = make("unicycle", max_obstacles=3, max_humans=2, max_neighbors=2, solver=spy)
    nnz0 = mpc.nnz
    rng = np.random.default_rng(4)
    x = np.array([5.0, 5.0, 0.3])
    for k in range(25):
        n_obs, n_hum, n_nbr = k % 5, k % 4, k % 3  # more than reserved, sometimes
        obstacles = tuple(box(*(c - 0.3), *(c + 0.3)) for c in rng.uniform(1, 9, (n_obs, 2)))
        means, covs = isotropic_predictions(rng.uniform(1, 9, (n_hum, 1, 2)) + np.zeros((1, 10, 1)))
        plan = mpc.solve(
            x,
            rng.uniform(3, 7, 2),
            1.0,
            obstacles,
            rng.uniform(1, 9, (k % 2, 3)),
            rng.uniform(1, 9, (n_nbr, 2)),
            means,
            covs,
        )
        assert np.all(np.isfinite(plan.u))
        assert mpc.nnz == nnz0
        x = mpc.dynamics.step(x, plan.u[0], DT)
    assert spy.a_updates and set(spy.a_updates) == {nnz0[0]}


@pytest.mark.parametrize("name", ["unicycle", "double_integrator"])
def test_plans_move_toward_the_centroid_within_bounds(name):
    mpc = make(name)
    dyn = mpc.dynamics
    x = dyn.initial_state([1.0, 1.0, 2.5])  # the unicycle starts facing away
    c = np.array([6.0, 6.0])
    decreasing = 0
    for _ in range(70):
        plan = mpc.solve(x, c, 1.0)
        assert plan.ok
        assert np.all(np.abs(plan.u) <= 1.5 + 1e-3)
        if name == "double_integrator":
            assert np.all(np.abs(plan.states[:, 2:4]) <= 1.5 + 1e-3)
        d = np.linalg.norm(plan.states[:, :2] - c, axis=1)
        if d[0] > 3.0:  # far from C (no overshoot within the horizon): closer at each step
            # (a unicycle still turning may drift by millimetres at the horizon's end)
            assert np.all(np.diff(d) <= 1e-2) and d[-1] < d[0] - 0.3, d
            decreasing += 1
        x = dyn.step(x, plan.u[0], DT)
    assert decreasing >= 10
    assert np.linalg.norm(x[:2] - c) < 0.5  # and the closed loop got there


def test_deterministic_and_typed():
    plans = []
    for _ in range(2):
        mpc = make("unicycle")
        means, covs = isotropic_predictions(np.tile([4.0, 4.2], (1, 10, 1)))
        x = np.array([2.0, 2.0, 0.0])
        out = []
        for _ in range(5):
            plan = mpc.solve(
                x, [6.0, 6.0], 1.0, (box(4.5, 2.0, 5.0, 3.0),), None, None, means, covs
            )
            out.append(plan.u.copy())
            x = mpc.dynamics.step(x, plan.u[0], DT)
        plans.append(np.array(out))
    np.testing.assert_array_equal(plans[0], plans[1])
    assert isinstance(plan, Plan) and plan.u.shape == (10, 2) and plan.states.shape == (11, 3)
    assert plan.slack.shape == (10,) and {"linearize", "update", "solve"} <= set(plan.timings)


def test_coverage_scale_none_weighs_by_the_mass():
    """coverage_scale "none": the cost M |p - C|^2; "mass": |p - C|^2 (the same at M = 1)."""
    free = {"boundary": FAR, "bounds": ([-100.0, -100.0], [100.0, 100.0])}
    by_mass = make(coverage_scale="none", **free)
    unit = make(coverage_scale="mass", **free)
    p, c = np.zeros(2), np.array([2.0, 1.0])
    np.testing.assert_allclose(by_mass.solve(p, c, 1.0).u, unit.solve(p, c, 0.3).u, atol=1e-3)
    speeds = []
    for mass in (0.05, 1.0, 20.0):
        by_mass.reset()
        speeds.append(np.linalg.norm(by_mass.solve(p, c, mass).u[0]))
    assert speeds[0] < speeds[1] < speeds[2]  # more mass, a stronger pull
    assert by_mass.nnz == unit.nnz


@pytest.mark.parametrize(
    ("name", "heading"),
    [("unicycle", 0.0), ("unicycle", 0.4), ("single_integrator", 0.0), ("double_integrator", 0.0)],
)
def test_pressed_against_a_box_by_its_centroid(name, heading):
    """Inside D_s, the centroid behind the box: the robot never closes in, backs out to D_s,
    and (the anchor row) the QPs converge quickly although the best plan is nearly to stay."""
    mpc = make(name)
    b = box(4.0, 4.0, 6.0, 6.0)
    x = mpc.dynamics.initial_state([3.55, 5.0, heading])
    dist = [dist_to_box(x[None, :2], b)[0]]  # 0.45 m < D_s = 0.5 m
    admm = []
    for _ in range(40):
        plan = mpc.solve(x, [5.0, 5.3], 1.0, obstacles=(b,))
        assert plan.ok and not plan.fallback
        x = mpc.dynamics.step(x, plan.u[0], DT)
        dist.append(dist_to_box(x[None, :2], b)[0])
        admm.append(plan.qp_iterations)
    assert np.min(np.diff(dist)) > -1e-3  # no ratchet: at most the solver's tolerance, once
    assert dist[-1] > 0.5 - 1e-3  # each relaxed row asks 2 mm more than stopping keeps
    if name == "unicycle":  # without the anchor row: ~540 per solve (rho runs away)
        assert np.mean(admm) < 150


def test_admm_budget_covers_the_whole_solve():
    """max_iter bounds a solve's ADMM iterations over all its SQP iterations: each QP may use
    what the earlier ones left (only a first QP that must go on to avoid a fallback gets a
    second max_iter, and then nothing is refined)."""
    budget = 100
    spy = SpyAdapter()
    mpc = make("single_integrator", osqp_settings={"max_iter": budget}, solver=spy,
               chance="paper", **QP_ONLY)  # the paper's rows pin the human hard enough
    assert spy.compiled  # held_max_iter reads the compiled solver's own settings
    calls = spy.solves  # per QP solve: [the limit OSQP held, the iterations it used]
    pred = HumanPredictor(horizon=10, dt=DT)
    human = np.array([6.2, 5.05])
    x = np.array([5.0, 5.0])
    wall = box(4.0, 2.0, 4.4, 8.0)  # behind the robot: the human pins it against the wall
    refined = at_limit = 0
    for step in range(12):
        pred.observe(step, [0], human[None])
        means, covs = pred.predict([0])
        calls.clear()
        plan = mpc.solve(x, [7.0, 5.0], 1.0, (wall,), human_means=means, human_covs=covs)
        used = np.cumsum([0] + [n for _, n in calls])
        assert plan.qp_iterations == used[-1] <= 2 * budget
        if plan.iterations >= 2:  # refinements only get what the first QPs left
            assert [k for k, _ in calls] == list(budget - used[:-1])
            assert plan.qp_iterations <= budget
            refined += 1
        at_limit += "accepted" in plan.status
        assert np.all(np.isfinite(plan.u)) and np.all(np.abs(plan.u) <= 1.5)
        x = mpc.dynamics.step(x, plan.u[0], DT)
        human = human + [-0.8 * DT, 0.0]
    assert refined >= 3 and at_limit >= 3  # both cases happened


def test_compiled_solver_calls_match_the_public_api():
    """The direct calls into OSQP's solver object give bit-identical plans to osqp.OSQP's API."""
    plans = []
    for raw in (True, False):
        adapter = OsqpAdapter(public_api=not raw)
        mpc = make("unicycle", osqp_settings={"max_iter": 200}, solver=adapter)
        assert adapter.compiled is raw
        means, covs = isotropic_predictions(np.tile([4.0, 4.2], (1, 10, 1)))
        x = np.array([2.0, 2.0, 0.3])
        out = []
        for _ in range(8):
            plan = mpc.solve(
                x,
                [6.0, 6.0],
                1.0,
                (box(4.5, 2.0, 5.0, 3.0),),
                [[2.0, 3.5, 0.3]],
                [[3.0, 1.2]],
                means,
                covs,
            )
            out.append((plan.u.copy(), plan.qp_iterations, plan.status))
            x = mpc.dynamics.step(x, plan.u[0], DT)
        plans.append(out)
    for (ua, ia, sa), (ub, ib, sb) in zip(*plans, strict=True):
        np.testing.assert_array_equal(ua, ub)
        assert (ia, sa) == (ib, sb)


def test_supporting_half_planes_of_convex_pieces():
    """support against shapely: the distance, and a half-plane that holds the whole piece on
    one side and the point at that distance on the other (inside: the nearest edge's)."""
    import shapely

    rng = np.random.default_rng(7)
    pieces = []
    for _ in range(3):
        hull = shapely.convex_hull(shapely.MultiPoint(rng.uniform(-1.0, 1.0, (7, 2))))
        ring = shapely.get_coordinates(shapely.orient_polygons(hull).exterior)[:-1]
        pieces.append(ring + rng.uniform(-3.0, 3.0, 2))
    pts = rng.uniform(-5.0, 5.0, (400, 2))
    pts[:3] = pieces[0][:3]  # on vertices
    n_x, n_y, off, dist = support(pts[:, 0], pts[:, 1], edge_table(tuple(pieces)))
    for k, piece in enumerate(pieces):
        poly = shapely.Polygon(piece)
        ref = shapely.distance(poly, shapely.points(pts))
        np.testing.assert_allclose(dist[:, k], ref, atol=1e-9)
        np.testing.assert_allclose(np.hypot(n_x[:, k], n_y[:, k]), 1.0, atol=1e-12)
        side = n_x[:, k, None] * piece[None, :, 0] + n_y[:, k, None] * piece[None, :, 1]
        assert np.all(side <= off[:, k, None] + 1e-9)  # the piece: n' v <= off
        at_p = n_x[:, k] * pts[:, 0] + n_y[:, k] * pts[:, 1] - off[:, k]
        outside = ref > 1e-9
        np.testing.assert_allclose(at_p[outside], ref[outside], atol=1e-9)  # exact outside
        inside = shapely.contains_xy(poly, pts[:, 0], pts[:, 1])
        assert np.all(at_p[inside] <= 1e-9)  # inside: the nearest edge's outward normal


@pytest.mark.parametrize("gap", [0.0, 0.5])
def test_points_not_near_a_piece_are_farther_than_the_gap_from_every_piece(gap):
    """near_pieces, which lets callers run support on fewer points: a point it leaves out is
    farther than ``gap`` from every piece, and support on the points kept gives their rows of
    support on all points, to the bit."""
    rng = np.random.default_rng(3)
    pieces = tuple(rng.uniform(-1.0, 1.0, (1, 2)) + np.array([[0.0, 0.0], [0.4, 0.0],
                                                                [0.4, 0.3], [0.0, 0.3]])
                   for _ in range(4))
    edges = edge_table(pieces)
    pts = rng.uniform(-2.5, 2.5, (3000, 2))
    near = near_pieces(pts[:, 0], pts[:, 1], edges, gap)
    every = support(pts[:, 0], pts[:, 1], edges)
    assert 0 < near.sum() < len(pts)
    assert np.all(every[3][~near] > gap)
    kept = support(pts[near, 0], pts[near, 1], edges)
    for a, b in zip(every, kept, strict=True):
        assert np.array_equal(a[near], b)
    rows, dist = near_distances(pts, edges, gap)  # the callers' one helper: the same rows
    assert np.array_equal(rows, np.flatnonzero(near)) and np.array_equal(dist, every[3][near])
    rows, dist = near_distances(pts[~near][:5], edges, gap)  # none near: no support at all
    assert rows.shape == (0,) and dist.shape == (0, len(pieces))


def test_first_distinct_is_numpys_unique_rows_in_order():
    rng = np.random.default_rng(5)
    for _ in range(200):
        rows = rng.integers(-2, 3, (int(rng.integers(1, 30)), 4, 2)) * rng.choice([0.5, -1.0])
        rows[rows == 0] *= -1.0  # -0.0 among the 0.0
        ref = np.sort(np.unique(rows.reshape(len(rows), -1), axis=0, return_index=True)[1])
        assert np.array_equal(first_distinct(rows), ref)


def _same(a, b) -> bool:
    """Equal to the bit: arrays, dataclasses of them (field by field), and plain values."""
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(
            _same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    return a == b


@pytest.mark.parametrize("name", ["single_integrator", "double_integrator", "unicycle"])
def test_a_context_built_from_one_with_other_means_is_the_context_built_afresh(name):
    # the safety stage's escape solves move step T's means only: their context reuses the
    # first solve's rows but the chance rows, and must be what a fresh build gives
    from agents.mpc.context import build_context
    from agents.mpc.problem import parse_problem

    mpc = make(name, max_humans=3)
    x0 = np.zeros(mpc.model.nx)
    x0[:2] = [2.0, 2.0]
    pieces = (box(3.0, 1.0, 4.0, 3.0),)
    edges = edge_table(pieces)
    start, step = np.array([[3.0, 2.6], [1.2, 2.2]]), np.array([[-0.1, 0.0], [0.1, 0.0]])
    walker = start[:, None] + step[:, None] * np.arange(1, 11)[None, :, None]  # (2, T, 2)
    means, covs = isotropic_predictions(walker)
    moved = means.copy()
    moved[:, -1] += [0.4, -0.3]
    away = means + 50.0  # nobody near: no chance rows at all

    def context(m, like=None):
        prob = parse_problem(mpc.model, x0, [2.5, 2.5], 1.0, pieces, None, None, m, covs)
        return build_context(mpc.model, mpc.config, mpc.layout, mpc.values, prob, edges,
                             mpc.chance, like)

    first = context(means)
    assert first.humans is not None
    for other in (moved, away, means):
        assert _same(context(other, like=first), context(other))
    assert context(away).humans is None
    assert _same(context(means, like=context(away)), first)
