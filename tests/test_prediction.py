"""Robot-side human prediction: constant velocity from the last M positions, growing covariance."""

import numpy as np
import pytest

from agents.prediction import HumanPredictor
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
