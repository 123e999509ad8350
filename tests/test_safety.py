"""The safety stage (`agents.mpc.safety`): its score against references written here by hand
(loops over steps and people, the dynamics stepped one step at a time), its one ordering key,
the people's paths built from the predicted means alone, the braking backup, the manoeuvres a
robot pinned at a wall still has, which plan flies and where its command came from."""

from __future__ import annotations

import numpy as np
import pytest

from agents.mpc import HmpccMpc
from agents.mpc.fallback import hard_constraints_ok_batch
from agents.mpc.safety import MANOEUVRE, SOLVE, Score, backup, paths
from agents.mpc.safety.score import (
    CLOSING_TOL,
    EMERGENCY_MARGIN,
    FAR_WEIGHT,
    INSIDE_HANDICAP,
    SCORE_TOL,
    far_weights,
    intrusion,
)
from agents.mpc.safety.yielding import (
    Nearby,
    about_to_reach,
    closing_in,
    yielding_directions,
)
from hmpcc.contract.scenario import (
    ControllerConfig,
    load_scenario,
    parse_setting,
    resolve,
    with_overrides,
)
from hmpcc.model.dynamics import DYNAMICS_NAMES, make_dynamics
from hmpcc.model.geometry import convex_halfplanes
from hmpcc_launch.inprocess import run_inprocess

DT = 0.1  # [s]
LIMITS = (np.array([-1.5, -1.5]), np.array([1.5, 1.5]))
SQUARE = convex_halfplanes([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])


def _mpc(name: str, **cfg) -> HmpccMpc:
    return HmpccMpc(make_dynamics(name), ControllerConfig(**cfg), DT, *LIMITS, 1.5, 0.1, SQUARE)


def _no_rows(model, cfg, neighbours=np.zeros((0, 2))):
    def feasible(states):
        return hard_constraints_ok_batch(model, cfg, states, None, np.zeros((0, 3)), neighbours)
    return feasible


def _walker_at(start, velocity, t=10):
    """(1, t, 2) [m] a constant-velocity walker's centres at j = 1..t."""
    return (np.asarray(start, float) + np.asarray(velocity, float) * DT
            * np.arange(1, t + 1)[:, None])[None]


# -- the score ---------------------------------------------------------------------------------

def test_intrusion_is_the_deepest_reach_into_the_clearance_over_people_and_steps():
    rng = np.random.default_rng(4)
    pos = rng.uniform(0, 3, size=(5, 12, 2))
    centres = rng.uniform(0, 3, size=(4, 12, 2))
    want = np.zeros(5)
    for n in range(5):
        for k in range(4):
            for j in range(12):
                d = float(np.hypot(*(pos[n, j] - centres[k, j])))
                want[n] = max(want[n], 0.6 - d)
    np.testing.assert_allclose(intrusion(pos, centres, 0.6), want, atol=1e-12)
    assert intrusion(pos, centres[:0], 0.6).tolist() == [0.0] * 5


def test_the_key_puts_safety_first_then_an_osqp_solve_unless_a_manoeuvre_is_an_emergency():
    def score(into, solved, cost=0.0, turned=0.0, order=0, margin=0.1):
        return Score(intrusion=into, inside=max(into - margin, 0.0), turned=turned, cost=cost,
                     solved=solved, order=order)

    # outside D_s (within the margin): a solve wins unless a manoeuvre is EMERGENCY_MARGIN safer
    solve = score(0.08, True, cost=1.0)
    assert min([solve, score(0.0, False, order=1)], key=Score.key) is solve
    # predicted inside D_s: a manoeuvre INSIDE_HANDICAP shallower wins, one less does not
    deep = score(0.315, True, cost=1.0)  # (values off the SCORE_TOL steps' edges)
    safer = score(0.315 - INSIDE_HANDICAP - 1.5 * SCORE_TOL, False, cost=9.0, order=1)
    assert min([deep, safer], key=Score.key) is safer
    barely = score(0.315 - 0.5 * INSIDE_HANDICAP, False, order=1)
    assert min([deep, barely], key=Score.key) is deep
    far_safer = score(0.315 - EMERGENCY_MARGIN - 2 * SCORE_TOL, False, order=1)
    assert min([deep, far_safer], key=Score.key) is far_safer
    # a manoeuvre as deep inside D_s as a solve does not replace it
    assert min([deep, score(0.315, False, order=1)], key=Score.key) is deep
    # among solves: the shallower intrusion, then the turned paths, then the cost
    assert min([score(0.08 + 2 * SCORE_TOL, True), solve], key=Score.key) is solve
    assert min([score(0.08, True, cost=1.0, turned=0.2, order=1), solve], key=Score.key) is solve
    cheaper = score(0.08 + 0.1 * SCORE_TOL, True, cost=0.5, order=1)  # the same SCORE_TOL step
    assert min([solve, cheaper], key=Score.key) is cheaper
    assert score(0.0, True).clear and not solve.clear


# -- the people's paths: the predictor's means, nothing of the world's model -------------------

def test_paths_carry_the_predicted_means_on_and_turn_them_more_at_a_stricter_risk_level():
    t, look = 10, paths.look_ahead(0.01)
    means = np.array([[0.5, 0.0]]) + np.array([[1.0, 0.0]]) * DT * np.arange(1, t + 1)[:, None]
    out = paths.predicted_paths(means[None], look, paths.fan(0.01), [0.0, 0.0], 100.0)
    assert out.centres.shape == (3, t + look, 2)
    assert out.turned.tolist() == [False, True, True]
    straight = 0.5 + DT * np.arange(1, t + look + 1)
    np.testing.assert_allclose(out.centres[0, :, 0], straight, atol=1e-12)
    np.testing.assert_allclose(out.centres[0, :, 1], 0.0, atol=1e-12)
    # turned about where the person stands (0.5, 0): the same speed, 0.6 rad off both ways
    for k, sign in ((1, 1.0), (2, -1.0)):
        d = out.centres[k, -1] - [0.5, 0.0]
        assert np.hypot(*d) == pytest.approx((t + look) * DT, abs=1e-9)
        assert np.arctan2(d[1], d[0]) == pytest.approx(sign * 0.6, abs=1e-9)
    at_paper = paths.predicted_paths(means[None], paths.look_ahead(0.1), paths.fan(0.1),
                                     [0.0, 0.0], 100.0)
    assert at_paper.centres.shape == (3, t + 15, 2)
    d = at_paper.centres[1, -1] - [0.5, 0.0]
    assert np.arctan2(d[1], d[0]) == pytest.approx(0.3, abs=1e-9)
    straight_only = paths.predicted_paths(means[None], 15, 0.0, [0.0, 0.0], 100.0)
    assert len(straight_only) == 1 and not straight_only.turned.any()


def test_without_walls_a_path_goes_straight_on_and_far_people_are_dropped():
    """With no walls given (``free`` None) a predicted path is carried on as it is, through
    where the boundary would be: the stage mirrors nothing (walls: the reachable-set test)."""
    means = np.array([[9.5, 5.0]]) + np.array([[1.0, 0.0]]) * DT * np.arange(1, 11)[:, None]
    out = paths.predicted_paths(means[None], 15, 0.0, [9.0, 5.0], 3.0)
    assert out.centres[0, -1, 0] == pytest.approx(9.5 + 2.5)  # past the wall at x = 10
    assert len(paths.predicted_paths(means[None], 15, 0.0, [0.0, 0.0], 3.0)) == 0


def test_a_stricter_risk_level_never_loosens_the_stage():
    for strict, loose in ((0.01, 0.1), (0.001, 0.01), (0.1, 0.3)):
        assert paths.clearance(0.5, strict) >= paths.clearance(0.5, loose)
        assert paths.look_ahead(strict) >= paths.look_ahead(loose)
        assert paths.fan(strict) >= paths.fan(loose)
    assert paths.clearance(0.5, 0.1) == pytest.approx(0.8)
    assert paths.clearance(0.5, 0.01) == pytest.approx(0.9)


@pytest.mark.parametrize("name", DYNAMICS_NAMES)
def test_far_intrusions_weigh_less_only_for_a_robot_that_stops_at_once(name):
    w = far_weights(10, 15)
    assert len(w) == 25 and np.all(w[:10] == 1.0) and w[-1] == pytest.approx(FAR_WEIGHT)
    assert np.all(np.diff(w) <= 0.0)
    stage = _mpc(name).stage
    if make_dynamics(name).has_velocity:
        assert stage.weights is None
    else:
        np.testing.assert_array_equal(stage.weights, far_weights(10, stage.look_ahead))
    # a weighted intrusion: 0.3 m deep at the last step counts FAR_WEIGHT of it
    centres = np.zeros((1, 25, 2))
    positions = np.zeros((1, 25, 2)) + [5.0, 0.0]
    positions[0, -1] = [0.5, 0.0]
    assert intrusion(positions, centres, 0.8, None, w)[0] == pytest.approx(0.3 * FAR_WEIGHT)
    assert intrusion(positions, centres, 0.8)[0] == pytest.approx(0.3)


# -- the braking backup ------------------------------------------------------------------------

def _braking_by_hand(x, steps, lo, hi):
    """A double integrator braked one step at a time: a = clip(-v / dt), then p += v dt."""
    out = []
    p, v = np.array(x[:2], float), np.array(x[2:4], float)
    for _ in range(steps):
        a = np.array([min(max(-vi / DT, lo[i]), hi[i]) for i, vi in enumerate(v)])
        p, v = p + v * DT, v + a * DT
        out.append(p.copy())
    return np.array(out)


def test_a_robot_with_momentum_brakes_where_the_hand_reference_does_and_the_others_stop():
    di = make_dynamics("double_integrator")
    starts = np.array([[1.0, 2.0, 1.5, -0.4], [0.0, 0.0, -0.7, 1.2], [3.0, 3.0, 0.0, 0.0]])
    got = di.braking_rollout(starts, 15, DT, *LIMITS)
    for i, x in enumerate(starts):
        np.testing.assert_allclose(got[i], _braking_by_hand(x, 15, *LIMITS), atol=1e-12)
    # from 1.5 m/s at 1.5 m/s^2 it needs 0.75 m (0.825 m in Euler steps of 0.1 s)
    assert got[0, -1, 0] - 1.0 == pytest.approx(0.825, abs=1e-9)
    # stopped_rollout is the same braking, not another implementation
    xs, _ = di.stopped_rollout(starts[0], 15, DT, *LIMITS)
    np.testing.assert_allclose(xs[1:, :2], got[0], atol=1e-12)
    assert di.has_velocity
    for name in ("single_integrator", "unicycle"):
        dyn = make_dynamics(name)
        x = np.array([1.0, 2.0, 0.3])[: dyn.nx]
        assert not dyn.has_velocity
        np.testing.assert_array_equal(dyn.braking_rollout(x[None], 4, DT)[0], [[1.0, 2.0]] * 4)


def test_a_braking_backup_is_held_before_it_would_cross_a_hard_row():
    """A double integrator at 1.5 m/s whose plan ends 0.3 m from the (shrunk) wall at 9.9 m
    needs 0.825 m to stop: its backup is held at the last point before the wall."""
    cfg = ControllerConfig()
    mpc = _mpc("double_integrator")
    x0 = np.array([8.1, 5.0, 1.5, 0.0])
    plan = mpc.dynamics.rollout(x0, np.zeros((10, 2)), DT)  # 1.5 m on, to 9.6
    assert plan[-1, 0] == pytest.approx(9.6)
    held = backup.held_positions(mpc.model, plan[None], 15, _no_rows(mpc.model, cfg))[0]
    free = backup.held_positions(mpc.model, plan[None], 15, None)[0]
    assert held.shape == free.shape == (25, 2)
    np.testing.assert_array_equal(held[:10], plan[1:, :2])
    assert free[-1, 0] == pytest.approx(9.6 + 0.825)  # unchecked: through the wall
    assert held[:, 0].max() <= 9.9 + 1e-9 and held[-1, 0] > 9.75  # stopped at the wall


# -- the manoeuvres ----------------------------------------------------------------------------

def test_direction_inputs_track_the_direction_for_every_dynamics():
    dirs = np.array([[0.0, 1.0], [1.0, 0.0]])
    shares = np.array([1.0, 0.5])
    si = make_dynamics("single_integrator")
    u = si.direction_inputs([0.0, 0.0], dirs, shares, 10, DT, *LIMITS, 1.5)
    np.testing.assert_allclose(u[0], [[0.0, 1.5]] * 10)
    np.testing.assert_allclose(u[1], [[0.75, 0.0]] * 10)
    di = make_dynamics("double_integrator")
    u = di.direction_inputs([0.0, 0.0, 0.0, 0.0], dirs, shares, 10, DT, *LIMITS, 1.5)
    v = np.cumsum(u, axis=1) * DT  # the velocity reached
    np.testing.assert_allclose(v[0, -1], [0.0, 1.5], atol=1e-12)
    np.testing.assert_allclose(v[1, -1], [0.75, 0.0], atol=1e-12)
    uni = make_dynamics("unicycle")
    u = uni.direction_inputs([0.0, 0.0, 0.0], dirs, shares, 10, DT, *LIMITS, 1.5)
    assert u.shape == (4, 10, 2)  # plain, then turning on the spot first
    turned = np.concatenate([[0.0], np.cumsum(u[2, :-1, 1]) * DT])  # heading at each input
    waiting = np.abs(np.pi / 2 - turned) >= 0.35
    assert np.all(u[2, waiting, 0] == 0.0) and np.all(u[2, ~waiting, 0] > 0.0)
    assert u[0, 0, 0] > 0.0  # the plain one drives while it turns
    np.testing.assert_allclose(u[1, :, 0], 0.75)  # straight ahead at half speed


@pytest.mark.parametrize("name", DYNAMICS_NAMES)
def test_a_robot_a_few_millimetres_past_the_shrunk_boundary_still_has_manoeuvres(name):
    """The solver leaves a robot up to its tolerance past its rows; rows stopping breaks are
    relaxed to what stopping keeps, so stopping and moving back in pass."""
    cfg = ControllerConfig()
    mpc = _mpc(name)
    x0 = np.array([9.904, 0.096, 0.0, 0.0])[: mpc.model.nx]
    walker = paths.extrapolate(_walker_at([8.5, 1.6], [0.7, -0.7]), 15)
    moves = backup.manoeuvres(mpc.model, x0, walker, _no_rows(mpc.model, cfg))
    assert len(moves) > 1
    np.testing.assert_allclose(moves[0][1], mpc.model.stopped_rollout(x0)[0])  # stopping first


def test_a_unicycle_pressed_against_a_wall_facing_into_it_has_a_manoeuvre_that_gets_clear():
    """Driving while it turns breaks the boundary row and backing up breaks the neighbour's
    cell: only turning on the spot first gets it out of the walker's way."""
    cfg = ControllerConfig()
    mpc = _mpc("unicycle")
    x0 = np.array([5.0, 9.898, np.pi - 0.23])
    neighbour = np.array([[6.1, 9.6]])
    walker = np.array([[5.6, 8.3]]) + np.array([[-0.45, 0.9]]) * DT * np.arange(1, 26)[:, None]
    walker = np.minimum(walker, 9.75)[None]  # (it stops at the wall, as far as this test goes)
    moves = backup.manoeuvres(mpc.model, x0, walker, _no_rows(mpc.model, cfg, neighbour))
    clear = cfg.safety_distance + 0.1  # (0.1 m of margin: this checks the manoeuvres' shapes)
    held = backup.held_positions(mpc.model, np.stack([x for _, x in moves]), 15, None)
    scores = intrusion(held, walker, clear)
    assert scores[0] > 0.3  # staying put is run over
    assert scores.min() == 0.0


# -- which plan flies --------------------------------------------------------------------------

@pytest.mark.parametrize("name", DYNAMICS_NAMES)
def test_with_nobody_near_the_first_solve_flies(name):
    mpc = _mpc(name)
    x0 = make_dynamics(name).initial_state([2.0, 2.0, 0.0])
    plan = mpc.solve(x0, [6.0, 6.0], 1.0)
    assert plan.ok and plan.source == SOLVE and "escape" not in plan.status


@pytest.mark.parametrize("name", DYNAMICS_NAMES)
def test_a_walker_head_on_gets_a_solve_whose_backup_is_clear(name):
    """A walker 1.5 m off straight at a robot that wants to stay: the paper's controller keeps
    the robot on the walker's path; the stage flies an OSQP solve whose plan and braking backup
    keep the clearance from the walker's predicted path."""
    dyn = make_dynamics(name)
    x0 = dyn.initial_state([5.0, 5.0, 0.0])
    means = _walker_at([6.5, 5.0], [-1.0, 0.0])
    covs = np.broadcast_to(0.1 * np.eye(2), (1, 10, 2, 2)) * np.arange(2, 12)[None, :, None, None]
    staged = _mpc(name).solve(x0, [5.0, 5.0], 1.0, human_means=means, human_covs=covs)
    paper = _mpc(name, safety="none").solve(x0, [5.0, 5.0], 1.0, human_means=means,
                                            human_covs=covs)
    assert paper.source == SOLVE and "escape" not in paper.status
    path = paths.extrapolate(means, 15)
    clear = paths.clearance(0.5)
    mpc = _mpc(name)
    held = backup.held_positions(mpc.model, np.stack([staged.states, paper.states]), 15, None)
    staged_in, paper_in = intrusion(held, path, clear)
    assert paper_in > 0.3  # the paper's plan waits on the walker's path
    assert staged.source in (SOLVE, MANOEUVRE)
    assert staged_in < paper_in - 0.2
    if staged.source == SOLVE:
        assert staged.ok


@pytest.mark.parametrize("name", DYNAMICS_NAMES)
def test_the_contingency_stage_flies_a_solve_whose_best_backup_is_clear(name):
    """The head-on walker with `controller.safety = "contingency"`: the flown plan is an OSQP
    solve, and it followed by its braking or one of its evasive backups keeps the clearance
    from the walker's predicted path, weighed as the stage weighs it."""
    x0 = make_dynamics(name).initial_state([5.0, 5.0, 0.0])
    means = _walker_at([6.5, 5.0], [-1.0, 0.0])
    covs = np.broadcast_to(0.1 * np.eye(2), (1, 10, 2, 2)) * np.arange(2, 12)[None, :, None, None]
    mpc = _mpc(name, safety="contingency")
    plan = mpc.solve(x0, [5.0, 5.0], 1.0, human_means=means, human_covs=covs)
    assert plan.source == SOLVE and plan.ok
    path, clear, model = paths.extrapolate(means, 15), paths.clearance(0.5), mpc.model
    weights = None if model.has_velocity else far_weights(model.horizon, 15)
    braking = intrusion(backup.held_positions(model, plan.states[None], 15, None), path, clear,
                        None, weights)[0]
    tails, inputs = backup.evasive_tails(model, plan.states[-1], path, 15, x0,
                                         lambda rollouts: np.ones(len(rollouts), bool))
    assert inputs.shape == (len(tails), 15, model.nu) and len(tails) >= 3
    ahead = np.broadcast_to(plan.states[1:, :2], (len(tails), model.horizon, 2))
    evading = intrusion(np.concatenate([ahead, tails], axis=1), path, clear, None, weights)
    assert min(braking, evading.min()) < 1e-3


def test_evasive_backups_leave_the_path_and_stop_at_walls():
    """A single integrator standing on a walker's path evades both ways across it at full
    speed (away from a path through it is no direction); the one that would cross the wall at
    y = 5.3 holds there (a robot that stops at once), and for a double integrator it is
    dropped (it could not stop there)."""
    path = _walker_at([7.0, 5.0], [-1.0, 0.0], t=25)
    wall = lambda rollouts: np.asarray(rollouts)[:, :, 1].max(axis=1) <= 5.3  # noqa: E731
    single = _mpc("single_integrator").model
    here = np.array([5.0, 5.0])
    tails, _ = backup.evasive_tails(single, here, path, 15, here, wall)
    assert len(tails) == 2
    down, up = tails[np.argsort(tails[:, -1, 1])]
    np.testing.assert_allclose(down[:, 1], 5.0 - 0.15 * np.arange(1, 16), atol=1e-9)
    assert up[:, 1].max() == pytest.approx(5.3) and np.all(up[-1] == up[-2])
    double = _mpc("double_integrator").model
    still = np.array([5.0, 5.0, 0.0, 0.0])
    kept, _ = backup.evasive_tails(double, still, path, 15, still, wall)
    assert len(kept) == 1 and kept[0, -1, 1] < 5.0 - 1.0


def test_summary_counts_every_robot_step_by_its_source():
    s = resolve(with_overrides(load_scenario("crowd"), seed=3, humans=9,
                               settings=(parse_setting("duration=3"),)))
    summary = run_inprocess(s, None, progress=False)
    sources = summary["solver"]["command_sources"]
    assert set(sources) == {"solve", "fallback", "manoeuvre"}
    assert sum(sources.values()) == s.robots.count * summary["steps"]
    assert sources["solve"] >= 0.9 * sum(sources.values())


def test_a_path_that_meets_a_wall_becomes_a_reachable_set_there():
    """People do not walk through walls, and which way one turns there is not known: from the
    first step past the wall the path holds at its last free point and the person may be up to
    its speed times the time since (at most WALL_REACH_CAP) from it."""
    centres = _walker_at([9.0, 5.0], [1.0, 0.0], t=25)  # into the wall at x = 10
    free = np.array([9.0 + 0.1 * k <= 10.0 + 1e-9 for k in range(1, 26)])

    def inside(points):
        return points[:, 0] <= 10.0 + 1e-9

    held, reach = paths.at_walls(centres, inside, DT)
    first = int(np.argmin(free))  # the first step past the wall
    np.testing.assert_allclose(held[0, :first], centres[0, :first])
    np.testing.assert_allclose(held[0, first:], np.broadcast_to(centres[0, first - 1],
                                                                (25 - first, 2)))
    assert reach[0, :first].tolist() == [0.0] * first
    want = np.minimum(0.1 * np.arange(1, 26 - first), paths.WALL_REACH_CAP)
    np.testing.assert_allclose(reach[0, first:], want, atol=1e-9)
    # the score counts the reach: a robot 0.3 m from the wall point is inside clearance + reach
    robot = np.broadcast_to([[9.7, 5.0]], (1, 25, 2))
    assert intrusion(robot, held, 0.6, reach)[0] == pytest.approx(0.6 + reach.max() - 0.3)


# -- yielding: among plans as safe, the robot does not close in -----------------------------

def test_closing_in_is_the_first_steps_move_toward_a_person_about_to_be_near():
    x0 = np.array([0.0, 0.0])

    def rollout(step):  # a single integrator's rollout: the step, then held
        return np.vstack([x0, np.broadcast_to(x0 + step, (10, 2))])

    plans = np.stack([rollout([0.1, 0.0]), rollout([-0.1, 0.0]), rollout([0.0, 0.1]),
                      rollout([0.06, 0.08])])
    coming = _walker_at([1.0, 0.0], [-1.0, 0.0])  # within D_s + MARGIN of x0 in WINDOW
    np.testing.assert_allclose(closing_in(plans, coming, 0.5, DT),
                               [0.1, 0.0, 0.0, 0.06], atol=1e-12)
    # a person passing 1 m off: about to be near nobody who stands, or who steps aside
    passing = _walker_at([1.0, 1.0], [-1.0, 0.0])
    assert closing_in(plans, passing, 0.5, DT).tolist() == [0.0] * 4
    # a person walking away 0.8 m ahead: only the plan that catches up closes in on them
    away = _walker_at([0.8, 0.0], [0.3, 0.0])
    catching = np.vstack([x0, x0 + np.array([0.1, 0.0]) * np.arange(1, 11)[:, None]])
    got = closing_in(np.stack([catching, rollout([0.1, 0.0])]), away, 0.5, DT)
    np.testing.assert_allclose(got, [0.1, 0.0], atol=1e-12)
    assert closing_in(plans, np.zeros((0, 10, 2)), 0.5, DT).tolist() == [0.0] * 4


def test_crossing_manoeuvres_never_head_toward_where_the_person_is_next():
    """A person coming in at an angle: the directions across their path are turned off any
    part toward them, and the away direction and the compass ones are as they were."""
    p0 = np.array([0.0, 0.0])
    person = _walker_at([0.8, 0.4], [-1.0, -0.2])[0]
    dirs = backup.directions(p0, person[None], spread=4)
    toward = person[0] / np.hypot(*person[0])
    across = dirs[1:3]
    np.testing.assert_allclose(np.hypot(*across.T), 1.0)
    perpendicular = np.array([[0.2, -1.0], [-0.2, 1.0]]) / np.hypot(0.2, 1.0)
    # the one leading away from the person is kept, the one leading toward them is turned
    # until it only passes them
    np.testing.assert_allclose(across[0], perpendicular[0], atol=1e-12)
    assert perpendicular[1] @ toward > 0.2 and abs(across[1] @ toward) < 1e-12
    np.testing.assert_allclose(dirs[3:], [[1, 0], [0, 1], [-1, 0], [0, -1]], atol=1e-12)


def test_the_key_prefers_a_plan_that_yields_among_plans_as_deep_inside_d_s():
    def score(inside, solved, closing, order):
        return Score(intrusion=0.1 + inside, inside=inside, turned=0.0, cost=0.0,
                     solved=solved, order=order, closing=closing)

    closing_solve = score(0.03, True, 0.02, 0)
    yielding_solve = score(0.031, True, 0.0, 1)  # the same SCORE_TOL step inside D_s
    assert min([closing_solve, yielding_solve], key=Score.key) is yielding_solve
    # a plan deeper inside D_s does not win by yielding
    assert min([closing_solve, score(0.07, True, 0.0, 1)], key=Score.key) is closing_solve
    # below CLOSING_TOL a first step does not count as closing in
    assert min([score(0.03, True, 0.5 * CLOSING_TOL, 0), yielding_solve],
               key=Score.key).order == 0


def test_yielding_directions_close_in_on_nobody_and_vanish_when_people_surround_the_robot():
    rng = np.random.default_rng(7)
    for _ in range(200):
        k = int(rng.integers(1, 4))
        ang = rng.uniform(0, 2 * np.pi, k)
        toward = np.column_stack([np.cos(ang), np.sin(ang)])
        dirs = yielding_directions(toward)
        assert (dirs @ toward.T <= 1e-9).all()
        np.testing.assert_allclose(np.hypot(*dirs.T), 1.0)
        # some direction yields to all exactly when the people leave a half-plane open
        spread = np.sort(np.mod(ang - ang[0], 2 * np.pi))
        gaps = np.diff(np.append(spread, 2 * np.pi))
        if gaps.max() > np.pi + 1e-6:
            assert len(dirs)
        elif gaps.max() < np.pi - 1e-6:
            assert not len(dirs)
    one = yielding_directions(np.array([[1.0, 0.0]]))
    np.testing.assert_allclose(one, [[0, -1], [0, 1], [-1, 0]], atol=1e-12)
    assert yielding_directions(np.zeros((0, 2))).shape == (0, 2)


def test_about_to_reach_names_the_people_coming_within_d_s_of_where_the_robot_stands():
    coming = _walker_at([1.0, 0.0], [-1.0, 0.0])
    passing = _walker_at([1.0, 1.0], [-1.0, 0.0])
    both = np.concatenate([coming, passing])
    np.testing.assert_allclose(about_to_reach([0.0, 0.0, 0.0], both, 0.5, DT), [[1.0, 0.0]])
    assert about_to_reach([0.0, 0.0], passing, 0.5, DT).shape == (0, 2)


def test_when_the_safest_manoeuvre_closes_in_the_safest_that_yields_flies_beside_it():
    """`_raw_moves` (the manoeuvres that are candidates themselves): the safest alone when it
    closes in on nobody; else it and the safest of the rest that does not close in."""
    stage = _mpc("single_integrator").stage
    x0 = np.array([0.0, 0.0])
    nearby = Nearby(x0, _walker_at([1.0, 0.0], [-1.0, 0.0]), 0.5, DT)

    def move(step):  # (inputs, rollout) of a single integrator's manoeuvre: one step, held
        return np.zeros((10, 2)), np.vstack([x0, np.broadcast_to(x0 + step, (10, 2))])

    toward, also_toward, aside, back = (move([0.1, 0.0]), move([0.05, 0.05]),
                                        move([0.0, 0.1]), move([-0.1, 0.0]))
    assert stage._raw_moves([toward, also_toward, aside, back], nearby) == [toward, aside]
    assert stage._raw_moves([aside, toward], nearby) == [aside]
    assert stage._raw_moves([toward, also_toward], nearby) == [toward]
    assert stage._raw_moves([], nearby) == []
