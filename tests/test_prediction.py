"""Robot-side human prediction: the paper's constant velocity from the last M positions with a
growing covariance, and the Kalman filter (`predictor = "kalman"`)."""

from dataclasses import replace

import numpy as np
import pytest

from agents.calibration import SETTLED, YOUNG
from agents.prediction import HumanPredictor, build_tracker
from agents.tracking import KalmanTracker
from hmpcc.contract.scenario import ControllerConfig, ScenarioError, controller_from_table

DT = 0.1  # [s]


def walk(pred, hid, start, velocity, steps, first_step=0):
    """Observe one human walking at constant velocity [m/s]; returns its last position."""
    p = np.asarray(start, float)
    for k in range(steps):
        pred.observe(first_step + k, [hid], p[None])
        last = p
        p = p + np.asarray(velocity) * DT
    return last


def test_constant_velocity_means_and_covariances():
    pred = HumanPredictor(horizon=10, dt=DT, history=5, cov0=0.1, cov_growth=0.1)
    last = walk(pred, 3, [1.0, 2.0], [0.6, -0.8], 7)  # 1 m/s, heading -53 deg
    means, covs = pred.predict([3])
    assert means.shape == (1, 10, 2) and covs.shape == (1, 10, 2, 2)
    j = np.arange(1, 11)[:, None]
    np.testing.assert_allclose(means[0], last + j * DT * np.array([0.6, -0.8]), atol=1e-12)
    # Sigma^j = (0.1 + 0.1 j) I: 0.2 I one step ahead, 1.1 I ten steps ahead
    np.testing.assert_allclose(covs[0], (0.1 + 0.1 * j)[..., None] * np.eye(2), atol=1e-15)
    np.testing.assert_allclose(pred.velocity(3), [0.6, -0.8], atol=1e-12)


def test_speed_from_window_heading_from_last_displacement():
    """nu = |xi^t - xi^(t-M+1)| / ((M-1) dt); the heading is the latest displacement's."""
    pred = HumanPredictor(horizon=3, dt=DT, history=3)
    for k, p in enumerate([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.2, 0.1]]):  # turns left
        pred.observe(k, [1], [p])
    track = pred.track(1)
    np.testing.assert_allclose(track, [[0.1, 0.0], [0.2, 0.0], [0.2, 0.1]])  # last M = 3
    speed = np.hypot(0.1, 0.1) / (2 * DT)
    np.testing.assert_allclose(pred.velocity(1), [0.0, speed], atol=1e-12)


def _velocity_alone(track):
    """eq. vel_estimate for one track (M, 2), written out: the window's speed along the latest
    displacement (the window's chord if that is zero), 0 for a single sample."""
    if len(track) < 2:
        return np.zeros(2)
    chord, recent = track[-1] - track[0], track[-1] - track[-2]
    speed = np.hypot(*chord) / ((len(track) - 1) * DT)
    heading = recent if np.hypot(*recent) > 0 else chord
    norm = np.hypot(*heading)
    return speed * heading / norm if norm > 0 else np.zeros(2)


def test_motion_of_many_humans_is_each_one_alone():
    """The vectorized last positions, velocities and latest displacements equal each human's
    own: a walker, one seen once, one that paused (no latest displacement: the window's
    direction) and one that stood still throughout (zero velocity)."""
    pred = HumanPredictor(horizon=3, dt=DT, history=4)
    tracks = {1: [[0.0, 0.0], [0.1, 0.0], [0.2, 0.1]], 2: [[0.0, 0.0], [0.1, 0.0], [0.1, 0.0]],
              3: [[5.0, 5.0]] * 3}
    for k in range(3):
        pred.observe(k, [1, 2, 3], [tracks[h][k] for h in (1, 2, 3)])
    pred.observe(3, [1, 2, 3, 4], [[0.3, 0.2], [0.1, 0.0], [5.0, 5.0], [9.0, 9.0]])
    last, vel, recent = pred.motion([4, 2, 1, 3])
    for row, hid in enumerate([4, 2, 1, 3]):
        track = pred.track(hid)
        assert np.array_equal(last[row], track[-1])
        assert np.array_equal(vel[row], _velocity_alone(track))
        want = (track[-1] - track[-2]) / DT if len(track) > 1 else np.zeros(2)
        assert np.array_equal(recent[row], want)
    np.testing.assert_allclose(vel[1], [0.1 / (3 * DT), 0.0])  # paused: the window's heading
    assert not vel[0].any() and not vel[3].any()  # seen once; standing still
    empty = pred.motion([])
    assert all(a.shape == (0, 2) for a in empty)


def test_new_static_and_forgotten_humans():
    pred = HumanPredictor(horizon=4, dt=DT, kind="constant_velocity")
    pred.observe(0, [5, 6], [[1.0, 1.0], [3.0, 3.0]])
    means, covs = pred.predict([5])  # seen once: held where last seen
    np.testing.assert_allclose(means[0], np.tile([1.0, 1.0], (4, 1)))
    np.testing.assert_allclose(covs[0, :, 0, 0], [0.2, 0.3, 0.4, 0.5])
    pred.observe(1, [6], [[3.1, 3.0]])  # 5 is not seen: forgotten
    np.testing.assert_array_equal(pred.tracked_ids, [6])
    with pytest.raises(ValueError):
        pred.predict([5])
    pred.observe(3, [6], [[3.3, 3.0]])  # a gap: a new track, predicted static
    np.testing.assert_allclose(pred.predict([6])[0][0, -1], [3.3, 3.0])
    pred.observe(3, [6], [[3.4, 3.0]])  # the same step again replaces its sample
    assert len(pred.track(6)) == 1 and pred.track(6)[0, 0] == pytest.approx(3.4)


def test_static_kind_holds_every_human():
    cfg = ControllerConfig(predictor="static", horizon=5)
    pred = HumanPredictor.from_config(cfg, DT)
    last = walk(pred, 0, [0.0, 0.0], [1.0, 0.0], 6)
    means, covs = pred.predict([0])
    np.testing.assert_allclose(means[0], np.tile(last, (5, 1)))
    np.testing.assert_allclose(covs[0, :, 1, 1], 0.1 + 0.1 * np.arange(1, 6))
    assert np.all(covs[0, :, 0, 1] == 0.0)


def test_bad_arguments():
    # the predictor's parameters are checked once, where the controller table is read
    with pytest.raises(ScenarioError, match=r"controller\.predictor"):
        controller_from_table({"predictor": "social_force"})
    with pytest.raises(ScenarioError, match=r"controller\.history"):
        controller_from_table({"history": 1})
    pred = HumanPredictor(horizon=10, dt=DT)
    with pytest.raises(ValueError):
        pred.observe(0, [1, 1], [[0.0, 0.0], [1.0, 1.0]])
    assert pred.predict([])[0].shape == (0, 10, 2)


# --- the Kalman filter (predictor = "kalman", agents.tracking) ---

Q, SM, SV = 0.5, 0.05, 1.0  # [m^2/s^3], [m], [m/s]


def kalman(horizon=10, coast_time=0.5, **kw):
    """The filter at sigma_m = SM fixed (``estimate_noise=True``: SM is where it starts), its
    covariances as its motion model gives them (``calibration_level``: scaled online)."""
    return KalmanTracker(horizon, DT, **{"accel_noise": Q, "measurement_noise": SM,
                                         "velocity_prior": SV, "coast_time": coast_time,
                                         "estimate_noise": False, "calibration_level": None,
                                         **kw})


def reference_filter(zs, seen, q=Q, sm=SM, sv=SV):
    """The textbook filter with explicit 4 x 4 matrices, one track: (x, P) after each step."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = DT
    qd = q * np.kron(np.array([[DT**3 / 3, DT**2 / 2], [DT**2 / 2, DT]]), np.eye(2))
    h = np.hstack([np.eye(2), np.zeros((2, 2))])
    x, p, out = None, None, []
    for z, s in zip(zs, seen, strict=True):
        if x is not None:
            x, p = f @ x, f @ p @ f.T + qd
        if s and x is None:
            x, p = np.r_[z, 0.0, 0.0], np.diag([sm**2, sm**2, sv**2, sv**2])
        elif s:
            k = p @ h.T @ np.linalg.inv(h @ p @ h.T + sm**2 * np.eye(2))
            x, p = x + k @ (z - h @ x), (np.eye(4) - k @ h) @ p
        out.append(None if x is None else (x.copy(), p.copy()))
    return out


def test_kalman_is_the_textbook_filter():
    """Vectorized over tracks, with misses and a new track joining: every track's state and
    covariance equal the explicit 4 x 4 filter's, and the prediction is F^j x, (F^j P F^j' +
    Q(j dt)) at every step ahead."""
    rng = np.random.default_rng(3)
    steps, horizon = 25, 6
    zs = {h: np.cumsum(rng.normal(0, 0.1, (steps, 2)), axis=0) for h in (2, 7, 9)}
    seen = {h: rng.random(steps) > 0.25 for h in (2, 7, 9)}
    seen[9][:8] = False  # 9 joins later
    for h in (2, 7):
        seen[h][0] = True
    kf = kalman(horizon=horizon, coast_time=10.0)
    for k in range(steps):
        ids = [h for h in (2, 7, 9) if seen[h][k]]
        kf.observe(k, ids, [zs[h][k] for h in ids])
    f = np.eye(4)
    f[0, 2] = f[1, 3] = DT
    means, covs = kf.predict([9, 2, 7])
    for row, h in enumerate([9, 2, 7]):
        x, p = reference_filter(zs[h], seen[h])[-1]
        np.testing.assert_allclose(kf.velocity(h), x[2:], atol=1e-10)
        for j in range(1, horizon + 1):
            fj = np.linalg.matrix_power(f, j)
            t = j * DT
            qj = Q * np.kron(np.array([[t**3 / 3, t**2 / 2], [t**2 / 2, t]]), np.eye(2))
            np.testing.assert_allclose(means[row, j - 1], (fj @ x)[:2], atol=1e-10)
            np.testing.assert_allclose(covs[row, j - 1], (fj @ p @ fj.T + qj)[:2, :2],
                                       atol=1e-12)


def _own_model_walkers(rng, n, steps, q=Q):
    """(steps, n, 2) [m]: walkers that move exactly as the filter assumes (white acceleration
    of density q, Q by default; initial velocity from the prior)."""
    qd = q * np.array([[DT**3 / 3, DT**2 / 2], [DT**2 / 2, DT]])
    chol = np.linalg.cholesky(qd)
    x = np.zeros((n, 2, 2))  # (walker, axis, [position, velocity])
    x[..., 1] = rng.normal(0.0, SV, (n, 2))  # the filter's velocity prior
    path = []
    for _ in range(steps):
        path.append(x[..., 0].copy())
        w = rng.standard_normal((n, 2, 2)) @ chol.T
        x = np.stack([x[..., 0] + DT * x[..., 1], x[..., 1]], axis=-1) + w
    return np.array(path)


@pytest.mark.parametrize("estimate", [False, True])
def test_kalman_calibrated_on_its_own_model(estimate):
    """Walkers that move exactly as the filter assumes (white acceleration, noisy sensing):
    the 50 / 90 / 99 % ellipses hold 50 / 90 / 99 % +- 2 points one step, T/2 and T ahead;
    with the noise estimated, from a start 4 times too large, too."""
    rng = np.random.default_rng(4)
    n, steps, horizon = 3000, 30, 10
    path = _own_model_walkers(rng, n, steps + horizon)  # (steps + T, n, 2)
    kf = kalman(horizon=horizon, estimate_noise=estimate,
                measurement_noise=4 * SM if estimate else SM)
    ids = np.arange(n)
    for k in range(steps):
        kf.observe(k, ids, path[k] + rng.normal(0.0, SM, (n, 2)))
    assert kf.noise == pytest.approx(SM, rel=0.03)
    means, covs = kf.predict(ids)
    e = path[steps : steps + horizon].transpose(1, 0, 2) - means  # (n, T, 2)
    d2 = np.einsum("ntj,ntjk,ntk->nt", e, np.linalg.inv(covs), e)
    for p in (0.5, 0.9, 0.99):
        inside = (d2 <= -2 * np.log(1 - p)).mean(axis=0)
        np.testing.assert_allclose(inside[[0, 4, 9]], p, atol=0.02)


@pytest.mark.parametrize("factor", [0.2, 8.0])
@pytest.mark.parametrize("noise", [0.0, SM])
def test_kalman_calibration_holds_its_ellipse_when_the_model_is_wrong(factor, noise):
    """Walkers whose acceleration is ``factor`` times the filter's q, sensed with ``noise``
    (the filter estimates it): as the motion model gives them, the 90 % ellipses hold far from
    90 % (the check is not vacuous); calibrated online (`agents.calibration`) they hold
    90 % +- 4 points one step, T/2 and T ahead, wherever the sensed positions can tell
    (one step ahead under 5 cm of noise they cannot: there it stays within 85-97 %)."""
    n, steps, horizon = 400, 120, 10
    shares = {}
    for level in (None, 0.9):
        rng = np.random.default_rng(11)
        path = _own_model_walkers(rng, n, steps + horizon, q=factor * Q)
        kf = kalman(horizon=horizon, estimate_noise=True, calibration_level=level)
        ids = np.arange(n)
        for k in range(steps):
            kf.observe(k, ids, path[k] + rng.normal(0.0, noise, (n, 2)))
        means, covs = kf.predict(ids)
        e = path[steps : steps + horizon].transpose(1, 0, 2) - means  # (n, T, 2)
        d2 = np.einsum("ntj,ntjk,ntk->nt", e, np.linalg.inv(covs), e)
        shares[level] = (d2 <= -2 * np.log(0.1)).mean(axis=0)[[0, 4, 9]]
    assert np.abs(shares[None][1:] - 0.9).min() > 0.06  # the model's ellipses are wrong
    np.testing.assert_allclose(shares[0.9][1:], 0.9, atol=0.04)
    if noise == 0.0:
        assert shares[0.9][0] == pytest.approx(0.9, abs=0.04)
    else:
        assert 0.85 <= shares[0.9][0] <= 0.97


def test_kalman_calibration_keeps_young_tracks_apart():
    """Walkers who barely accelerate (a fifth of q) scale the settled tracks' ellipses down. For
    people who keep arriving, with velocities drawn from the filter's prior, most of Σ is that
    prior's, which is right for them: their own scales follow their own checks and stay about
    twice as large (pooled, they would have the settled crowd's), so a person just seen is not
    predicted with the settled crowd's confidence."""
    rng = np.random.default_rng(12)
    steps, horizon, settled_n, arrivals = 100, 10, 200, 6
    settled = _own_model_walkers(rng, settled_n, steps, q=0.2 * Q)
    kf = kalman(horizon=horizon, calibration_level=0.9)
    young = {}  # id -> (first step, path)
    next_id = settled_n
    for k in range(steps):
        for _ in range(arrivals):
            young[next_id] = (k, _own_model_walkers(rng, 1, 15, q=0.2 * Q)[:, 0])
            next_id += 1
        live = {h: p[k - k0] for h, (k0, p) in young.items() if k - k0 < len(p)}
        ids = np.concatenate([np.arange(settled_n), list(live)])
        xy = np.vstack([settled[k], np.array(list(live.values())).reshape(-1, 2)])
        kf.observe(k, ids, xy + rng.normal(0.0, SM, xy.shape))
    scales = kf.calibration
    assert scales.shape == (2, horizon)
    assert scales[SETTLED, -1] < 0.5  # the settled walkers' ellipses were too wide
    assert scales[YOUNG, -1] > 1.5 * scales[SETTLED, -1]


@pytest.mark.parametrize("sigma", [0.0, 0.02, 0.1])
def test_kalman_estimates_the_sensing_noise_of_turning_walkers(sigma):
    """The paper's walkers (1 m/s, heading turned by N(0, 1 rad/s) per step) sensed with sigma
    of noise, a fifth of the sightings missed: the filter's sigma_m is the sensor's within 5 %
    (exact sensing: under 3 mm, what is left of the 5 cm it started from after 6 s); gaps in a
    track bias nothing."""
    rng = np.random.default_rng(6)
    n, steps = 200, 60
    heading = rng.uniform(-np.pi, np.pi, n)
    xy = rng.uniform(0.0, 10.0, (n, 2))
    kf = kalman(estimate_noise=True, measurement_noise=0.05)
    for k in range(steps):
        seen = rng.random(n) >= 0.2
        kf.observe(k, np.flatnonzero(seen), xy[seen] + rng.normal(0.0, sigma, (seen.sum(), 2)))
        heading += rng.normal(0.0, 1.0, n) * DT
        xy = xy + DT * np.column_stack([np.cos(heading), np.sin(heading)])
    if sigma:
        assert kf.noise == pytest.approx(sigma, rel=0.05)
    else:
        assert kf.noise < 3e-3


def test_kalman_fixed_noise_stays_fixed():
    kf = kalman(estimate_noise=False, measurement_noise=0.2)
    for k in range(30):
        kf.observe(k, [1, 2], [[0.1 * k, 0.0], [0.0, 0.1 * k]])
    assert kf.noise == pytest.approx(0.2)


def test_kalman_new_track_uses_the_velocity_prior():
    """Seen once: held where seen, Sigma^j = (sigma_m^2 + sigma_v^2 tau^2 + q tau^3 / 3) I."""
    kf = kalman(horizon=4)
    kf.observe(0, [5], [[1.0, 2.0]])
    means, covs = kf.predict([5])
    tau = DT * np.arange(1, 5)
    np.testing.assert_allclose(means[0], np.tile([1.0, 2.0], (4, 1)))
    var = SM**2 + SV**2 * tau**2 + Q * tau**3 / 3
    np.testing.assert_allclose(covs[0], var[:, None, None] * np.eye(2), atol=1e-15)


def test_kalman_noisy_walk_converges():
    """200 walkers at 1 m/s along a diagonal, sensed with 5 cm noise for 3 s: the filter is
    unbiased (mean velocity within 0.03 m/s, mean of the means 1 s ahead within 0.03 m)."""
    rng = np.random.default_rng(5)
    v, n = np.array([0.6, 0.8]), 200
    kf = kalman()
    for k in range(31):
        kf.observe(k, np.arange(n), v * k * DT + rng.normal(0.0, SM, (n, 2)))
    vel = np.array([kf.velocity(h) for h in range(n)])
    np.testing.assert_allclose(vel.mean(axis=0), v, atol=0.03)
    means, _ = kf.predict(np.arange(n))
    np.testing.assert_allclose(means[:, -1].mean(axis=0), v * 4.0, atol=0.03)


def test_kalman_coasts_then_drops_an_unseen_track():
    """Occluded: still predicted (from where the filter expects it), its covariance growing,
    for coast_time; then dropped. Seen again within that time, it keeps its velocity."""
    kf = kalman(coast_time=0.3)
    for k in range(10):
        kf.observe(k, [1, 2], [[0.1 * k, 0.0], [5.0, 5.0]])
    _, cov_seen = kf.predict([1])
    kf.observe(10, [2], [[5.0, 5.0]])  # 1 is not sensed
    np.testing.assert_array_equal(kf.tracked_ids, [1, 2])
    np.testing.assert_array_equal(kf.coasting(), [True, False])
    ids, xy = kf.current()
    assert xy[0, 0] == pytest.approx(1.0, abs=0.05)  # propagated, not held
    _, cov_coast = kf.predict([1])
    assert np.all(cov_coast[0, :, 0, 0] > cov_seen[0, :, 0, 0])
    kf.observe(12, [2], [[5.0, 5.0]])  # 0.3 s unseen: still kept
    np.testing.assert_array_equal(kf.tracked_ids, [1, 2])
    kf.observe(13, [1, 2], [[1.3, 0.0], [5.0, 5.0]])  # back: the same track, same velocity
    assert kf.velocity(1)[0] == pytest.approx(1.0, abs=0.1)
    for k in range(14, 18):  # 0.4 s unseen: dropped
        kf.observe(k, [2], [[5.0, 5.0]])
    np.testing.assert_array_equal(kf.tracked_ids, [2])
    with pytest.raises(ValueError, match="not tracked"):
        kf.predict([1])


@pytest.mark.parametrize("calibrated", [False, True])
def test_kalman_same_step_again_replaces_and_bad_input(calibrated):
    kf = kalman(estimate_noise=True, calibration_level=0.9 if calibrated else None)
    rng = np.random.default_rng(7)
    for k in range(8):  # long enough for the noise estimate to take the sightings in
        kf.observe(k, [3], [[0.1 * k + rng.normal(0, 0.05), 0.0]])
    kf.observe(8, [3], [[0.8, 0.0]])
    once, noise = kf.predict([3]), kf.noise
    scales = kf.calibration
    kf.observe(8, [3], [[1.5, 0.3]])
    assert kf.noise != noise
    assert not calibrated or not np.array_equal(kf.calibration, scales)
    kf.observe(8, [3], [[0.8, 0.0]])  # the same step again, as at first
    assert kf.noise == noise
    np.testing.assert_array_equal(kf.calibration, scales)
    for a, b in zip(once, kf.predict([3]), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="duplicate"):
        kf.observe(2, [1, 1], [[0.0, 0.0], [1.0, 1.0]])
    with pytest.raises(ValueError, match="ids for"):
        kf.observe(2, [1], [[0.0, 0.0], [1.0, 1.0]])
    assert kf.predict([])[0].shape == (0, 10, 2)


def test_kalman_is_built_from_the_config():
    cfg = ControllerConfig(predictor="kalman")
    assert ControllerConfig().chance == "conservative"
    kf = build_tracker(replace(cfg, kalman_coast_time=0.7, horizon=4), DT)
    assert isinstance(kf, KalmanTracker) and (kf.coast_time, kf.horizon) == (0.7, 4)
    assert kf.q == cfg.kalman_accel_noise
    assert kf.estimate_noise and kf.noise == cfg.kalman_measurement_noise  # where it starts
    assert not build_tracker(replace(cfg, kalman_estimate_noise=False), DT).estimate_noise
    assert kf.calibration_level == pytest.approx(0.9)  # 1 - alpha: the ellipse the rows use
    # ... but never beyond the 90 % ellipse (heavy tails: agents.calibration.level_for)
    assert build_tracker(replace(cfg, alpha=0.01), DT).calibration_level == pytest.approx(0.9)
    assert build_tracker(replace(cfg, alpha=0.2), DT).calibration_level == pytest.approx(0.8)
    assert build_tracker(replace(cfg, kalman_calibrate=False), DT).calibration_level is None
    assert isinstance(build_tracker(replace(cfg, predictor="constant_velocity"), DT),
                      HumanPredictor)
    with pytest.raises(ScenarioError, match=r"controller\.kalman_measurement_noise"):
        controller_from_table({"kalman_measurement_noise": 0.0})
    with pytest.raises(ScenarioError, match=r"controller\.chance"):
        controller_from_table({"chance": "exact"})
    with pytest.raises(ScenarioError, match=r"controller\.kalman_estimate_noise"):
        controller_from_table({"kalman_estimate_noise": "yes"})


def test_controller_predicts_an_occluded_human_while_it_coasts():
    """The HMPCC controller takes its humans from the tracker: a human it stops sensing is
    still predicted (and constrained) for kalman_coast_time, then no more."""
    from dataclasses import replace as copy_with

    from agents.controller import make_controller
    from hmpcc.contract.scenario import load_scenario, resolve, with_overrides
    from world.sim import Simulation

    s = resolve(with_overrides(load_scenario("crowd"), seed=1))
    s = replace(s, controller=replace(s.controller, predictor="kalman"))
    sim = Simulation(s)
    sim.add_robot(0, sim.slot_state(0))
    ctrl = make_controller(0, sim.spec())
    view = sim.sense(0)
    hid, xy = 42, view.state[:2] + [1.5, 0.0]  # a human 1.5 m ahead, walking at 1 m/s
    coast = s.controller.kalman_coast_time
    for k in range(8):
        v = copy_with(view, step=k, human_ids=np.array([hid]),
                      humans=np.array([xy + [0.0, 0.1 * k]]))
        assert hid in ctrl.step(v).prediction_ids
    hidden = copy_with(view, human_ids=np.zeros(0, int), humans=np.zeros((0, 2)))
    k = 8
    while (k - 7) * s.dt <= coast + 1e-9:
        cmd = ctrl.step(copy_with(hidden, step=k))
        assert list(cmd.prediction_ids) == [hid]
        np.testing.assert_allclose(cmd.prediction_means[0, 0], xy + [0, 0.1 * (k + 1)],
                                   atol=0.1)  # where it walks, not where it was last seen
        k += 1
    assert len(ctrl.step(copy_with(hidden, step=k)).prediction_ids) == 0
