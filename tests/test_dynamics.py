"""The shared motion models: exact Euler steps, linearizations, rollouts and safe inputs."""

import numpy as np
import pytest

from hmpcc.model.dynamics import DYNAMICS_NAMES, condensed, make_dynamics

DT = 0.1  # [s]


def test_step_formulas():
    si, di, uni = (make_dynamics(n) for n in DYNAMICS_NAMES)
    np.testing.assert_allclose(si.step([1.0, 2.0], [0.5, -1.0], DT), [1.05, 1.9], atol=1e-12)
    # double integrator: p+ = p + v dt (the old velocity), v+ = v + u dt
    np.testing.assert_allclose(
        di.step([1.0, 2.0, 0.3, -0.4], [1.0, 2.0], DT), [1.03, 1.96, 0.4, -0.2], atol=1e-12
    )
    th = 0.7
    np.testing.assert_allclose(
        uni.step([1.0, 2.0, th], [1.2, -0.5], DT),
        [1.0 + 1.2 * np.cos(th) * DT, 2.0 + 1.2 * np.sin(th) * DT, th - 0.05],
        atol=1e-12,
    )


@pytest.mark.parametrize("name", DYNAMICS_NAMES)
def test_step_is_vectorized_over_robots(name):
    dyn = make_dynamics(name)
    rng = np.random.default_rng(1)
    x, u = rng.normal(size=(7, dyn.nx)), rng.normal(size=(7, dyn.nu))
    batch = dyn.step(x, u, DT)
    one_by_one = np.array([dyn.step(x[i], u[i], DT) for i in range(7)])
    np.testing.assert_allclose(batch, one_by_one, atol=1e-14)


@pytest.mark.parametrize("name", DYNAMICS_NAMES)
def test_linearize_matches_finite_differences(name):
    dyn = make_dynamics(name)
    rng = np.random.default_rng(2)
    eps = 1e-6
    for _ in range(5):
        x, u = rng.normal(size=dyn.nx), rng.normal(size=dyn.nu)
        a, b, c = dyn.linearize(x, u, DT)
        fd_a = np.column_stack(
            [
                (dyn.step(x + eps * e, u, DT) - dyn.step(x - eps * e, u, DT)) / (2 * eps)
                for e in np.eye(dyn.nx)
            ]
        )
        fd_b = np.column_stack(
            [
                (dyn.step(x, u + eps * e, DT) - dyn.step(x, u - eps * e, DT)) / (2 * eps)
                for e in np.eye(dyn.nu)
            ]
        )
        np.testing.assert_allclose(a, fd_a, atol=1e-6)
        np.testing.assert_allclose(b, fd_b, atol=1e-6)
        # exact at the linearization point
        np.testing.assert_allclose(a @ x + b @ u + c, dyn.step(x, u, DT), atol=1e-12)


@pytest.mark.parametrize("name", DYNAMICS_NAMES)
def test_rollout_and_condensed_map(name):
    dyn = make_dynamics(name)
    rng = np.random.default_rng(3)
    x0, us = rng.normal(size=dyn.nx), rng.normal(size=(10, dyn.nu))
    xs = [x0]
    for u in us:
        xs.append(dyn.step(xs[-1], u, DT))
    np.testing.assert_allclose(dyn.rollout(x0, us, DT), np.array(xs), atol=1e-12)
    # the condensed map of the linearization along that trajectory reproduces it (centred)
    a, b, c = dyn.linearize(np.array(xs[:-1]), us, DT)
    e = c + a @ x0 - x0
    g, free = getattr(dyn, "condensed", condensed)(a, b, e)
    pred = free + g.reshape(10, dyn.nx, -1) @ us.ravel()
    np.testing.assert_allclose(pred, np.array(xs[1:]) - x0, atol=1e-12)
    g_ref, free_ref = condensed(a, b, e)  # closed forms agree with the generic recursion
    np.testing.assert_allclose(g, g_ref, atol=1e-14)
    np.testing.assert_allclose(free, free_ref, atol=1e-14)


def test_bounds_and_initial_states():
    for name in DYNAMICS_NAMES:
        lo, hi = make_dynamics(name).default_bounds()
        np.testing.assert_array_equal(lo, [-1.5, -1.5])
        np.testing.assert_array_equal(hi, [1.5, 1.5])
    si, di, uni = (make_dynamics(n) for n in DYNAMICS_NAMES)
    np.testing.assert_array_equal(si.initial_state([1, 2, 3]), [1, 2])
    np.testing.assert_array_equal(di.initial_state([1, 2]), [1, 2, 0, 0])  # at rest
    np.testing.assert_array_equal(uni.initial_state([1, 2]), [1, 2, 0])
    np.testing.assert_array_equal(uni.initial_state([1, 2, 0.5]), [1, 2, 0.5])
    with pytest.raises(ValueError):
        si.initial_state([1.0])
    with pytest.raises(ValueError):
        make_dynamics("bicycle")


def test_stopped_input_brakes_within_bounds():
    di = make_dynamics("double_integrator")
    x = np.array([[0, 0, 0.05, -1.0], [0, 0, 0.0, 0.3]])
    u = di.stopped_input(x, [-1.5, -1.5], [1.5, 1.5], DT)
    np.testing.assert_allclose(u, [[-0.5, 1.5], [0.0, -1.5]], atol=1e-12)  # exact stop or max
    xs, us = di.stopped_rollout([0, 0, 1.0, -0.32], 10, DT)
    assert np.all(np.abs(us) <= 1.5 + 1e-12)
    np.testing.assert_allclose(xs[-1, 2:], [0.0, 0.0], atol=1e-12)  # stopped within 1 s
    assert np.all(np.diff(np.abs(xs[:, 2:]), axis=0) <= 1e-12)  # |v| never grows
    # the rollout's braking equals the step-by-step rule
    v = np.array([1.0, -0.32])
    for k in range(10):
        ref = np.clip(-v / DT, -1.5, 1.5)
        np.testing.assert_allclose(us[k], ref, atol=1e-12)
        v = v + ref * DT
    for name in ("single_integrator", "unicycle"):
        dyn = make_dynamics(name)
        np.testing.assert_array_equal(dyn.stopped_input(np.zeros((3, dyn.nx))), np.zeros((3, 2)))


def test_saturate_state():
    di = make_dynamics("double_integrator")
    x = np.array([[0.0, 1.0, 2.0, -3.0], [0.0, 1.0, 0.2, 0.1]])
    np.testing.assert_allclose(di.saturate_state(x, 1.5), [[0, 1, 1.5, -1.5], [0, 1, 0.2, 0.1]])
    uni = make_dynamics("unicycle")
    np.testing.assert_array_equal(uni.saturate_state([1.0, 2.0, 9.0], 1.5), [1.0, 2.0, 9.0])


@pytest.mark.parametrize("name", DYNAMICS_NAMES)
def test_each_model_answers_for_itself_speed_linearity_and_velocity_tracking(name):
    """speed_bound bounds the planar speed of random inputs within the bounds; velocity_input
    moves the robot (its look-ahead point, for the unicycle) at the asked velocity where the
    bounds allow it; linear says whether linearize depends on the state."""
    dyn = make_dynamics(name)
    rng = np.random.default_rng(2)
    lo, hi = np.array([-1.0, -1.5]), np.array([1.2, 0.8])
    v_max, dt = 0.9, 0.1
    x0 = dyn.initial_state([0.3, -0.2, 0.4])
    if dyn.has_velocity:
        x0[2:4] = [1.1, -0.3]  # faster than v_max on one axis
    bound = dyn.speed_bound(x0, lo, hi, v_max)
    for _ in range(50):
        us = rng.uniform(lo, hi, (20, 2))
        if dyn.has_velocity:  # the world keeps |v| <= v_max per axis, beyond what x0 has
            cap = np.maximum(v_max, np.abs(x0[2:4]))
            xs = [x0]
            for u in us:
                nxt = dyn.step(xs[-1], u, dt)
                nxt[2:4] = np.clip(nxt[2:4], -cap, cap)
                xs.append(nxt)
            xs = np.array(xs)
        else:
            xs = dyn.rollout(x0, us, dt)
        speed = np.hypot(*np.diff(xs[:, :2], axis=0).T) / dt
        assert np.all(speed <= bound + 1e-12)
    v = np.array([0.3, -0.2])
    u = dyn.velocity_input(x0, v, 2.0, 0.2)
    if name == "single_integrator":
        np.testing.assert_array_equal(u, v)
    elif name == "double_integrator":
        np.testing.assert_allclose(u, 2.0 * (v - x0[2:4]))
    else:  # the point 0.2 m ahead of the axle moves at v
        th = x0[2]
        ahead = x0[:2] + 0.2 * np.array([np.cos(th), np.sin(th)])
        moved = (dyn.step(x0, u, 1e-6)[:2] + 0.2 * np.array([np.cos(th + u[1] * 1e-6),
                                                             np.sin(th + u[1] * 1e-6)]))
        np.testing.assert_allclose((moved - ahead) / 1e-6, v, atol=1e-5)
    a1 = dyn.linearize(x0, np.array([0.5, 0.5]), dt)[0]
    a2 = dyn.linearize(x0 + 0.3, np.array([-0.4, 0.2]), dt)[0]
    assert dyn.linear == bool(np.array_equal(a1, a2))
    assert dyn.has_heading == (name == "unicycle")
