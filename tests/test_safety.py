"""The walkers' paths of the safety score: the step-by-step billiard off the world's walls
(the reference here, with shapely's nearest points), whatever the shortcuts of
`safety.walker_paths`, and the world's own walkers; and the escape manoeuvres a robot pinned
at a wall still has."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import shapely.ops

from agents.mpc import HmpccMpc, escape, safety
from agents.mpc.fallback import hard_constraints_ok_batch
from hmpcc.contract.scenario import ControllerConfig, resolve, scenario_from_dict
from hmpcc.model.dynamics import make_dynamics
from hmpcc.model.geometry import convex_halfplanes
from world.sim import Simulation

BOX = convex_halfplanes([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]])
WALLS = (
    np.array([[-1.65, -5.0], [-1.35, -5.0], [-1.35, 1.0], [-1.65, 1.0]]),
    np.array([[1.35, -1.0], [1.65, -1.0], [1.65, 5.0], [1.35, 5.0]]),
    np.array([[2.5, 2.5], [3.5, 2.5], [3.0, 3.4]]),
)


def _reference(starts, velocities, steps, dt, halfplanes, pieces, circles=(),
               radius=safety.WALKER_RADIUS):
    """Every walker stepped and reflected, wall set by wall set, at every step: off the
    boundary's edges, off the nearest point of a piece within the walker's radius (shapely's
    distance), then off the round obstacles."""
    p = np.array(starts, dtype=float).reshape(-1, 2)
    v = np.array(velocities, dtype=float).reshape(-1, 2)
    if halfplanes is None and not len(pieces) and not len(circles):  # the closed form
        return p[:, None, :] + v[:, None, :] * dt * np.arange(1, steps + 1)[None, :, None]

    def bounce(i, n, depth):
        p[i] += 2.0 * depth * n
        v[i] -= 2.0 * float(n @ v[i]) * n

    out = np.empty((len(p), steps, 2))
    for j in range(steps):
        p = p + v * dt
        if halfplanes is not None:
            n, off, _ = safety._inward(*halfplanes, radius)
            for i in range(len(p)):
                s = n @ p[i] - off
                if s.max() > 0.0:
                    e = int(np.argmax(s))
                    bounce(i, -n[e], s[e])
        for piece in pieces:
            poly = shapely.Polygon(piece)
            n, off, _ = safety._outward(piece, radius)
            for i in range(len(p)):
                point = shapely.Point(p[i])
                d = poly.distance(point)
                if d >= radius:
                    continue
                if d > 0.0:  # off the nearest point of the piece: an edge or a round corner
                    q = shapely.get_coordinates(shapely.ops.nearest_points(poly, point)[0])[0]
                    bounce(i, (p[i] - q) / d, radius - d)
                else:  # deep inside: off the shallowest edge
                    s = n @ p[i] - off
                    e = int(np.argmax(s))
                    bounce(i, n[e], -s[e])
        for cx, cy, r in circles:
            for i in range(len(p)):
                d = float(np.hypot(p[i, 0] - cx, p[i, 1] - cy))
                if d < r + radius:
                    bounce(i, (p[i] - [cx, cy]) / d, r + radius - d)
        out[:, j] = p
    return out


PILLARS = np.array([[-3.0, 3.0, 0.4], [3.5, -3.0, 0.6]])


@pytest.mark.parametrize("walkers", [1, 2, 3, 12, 40])
@pytest.mark.parametrize("pieces", [(), WALLS[:1], WALLS])
@pytest.mark.parametrize("circles", [(), PILLARS])
def test_walker_paths_are_the_step_by_step_billiard(walkers, pieces, circles):
    """Within 1e-7 m of the reference (which finds the nearest points with shapely, to about
    1e-10 m: a fast walker bouncing often adds that up)."""
    rng = np.random.default_rng(walkers + 7 * len(pieces) + 3 * len(circles))
    for trial in range(30):
        starts = rng.uniform(-4.7, 4.7, size=(walkers, 2))
        speed = rng.uniform(0.0, 2.5 if trial % 3 else 8.0)  # fast ones hit several walls
        heading = rng.uniform(-np.pi, np.pi, size=walkers)
        vel = speed * np.column_stack([np.cos(heading), np.sin(heading)])
        for halfplanes in (BOX, None):
            want = _reference(starts, vel, 25, 0.1, halfplanes, pieces, circles)
            walls = safety.walls_of(halfplanes, pieces, circles=circles if len(circles) else None)
            got = safety.walker_paths(starts, vel, 25, 0.1, walls=walls)
            assert np.allclose(got, want, rtol=0.0, atol=1e-7)
            if not len(circles):
                assert np.array_equal(safety.walker_paths(starts, vel, 25, 0.1, halfplanes,
                                                          pieces), got)


def test_a_walker_into_a_pieces_corner_or_onto_a_pillar_comes_back_as_in_the_world():
    """The world's walkers bounce off obstacles grown round by their radius: one walking
    straight at a box's corner, or at a pillar's centre, turns back (a sharp-cornered model
    sent the first along a face of the box); the score's paths follow the world's crowd."""
    box = np.array([[4.0, 4.0], [7.0, 4.0], [7.0, 7.0], [4.0, 7.0]])
    pillar = np.array([[2.0, 8.0, 0.5]])
    scenario = scenario_from_dict({
        "name": "bounce", "seed": 0, "dt": 0.1, "duration": 3.0,
        "environment": {"boundary": [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]],
                        "obstacles": [box.tolist()],
                        "circles": [{"center": [2.0, 8.0], "radius": 0.5}]},
        "density": {"components": [{"weight": 1.0, "mean": [1.0, 1.0],
                                    "cov": [[1.0, 0.0], [0.0, 1.0]]}]},
        "robots": {"count": 1, "dynamics": "single_integrator", "initial": [[9.0, 1.0, 0.0]]},
        "humans": {"count": 2, "radius": safety.WALKER_RADIUS, "speed": 1.0,
                   "turn_sigma": 0.0, "initial": [[2.0, 2.0, np.pi / 4], [2.0, 5.5, np.pi / 2]]},
    }, "bounce")
    sim = Simulation(resolve(scenario))
    start, world = sim.crowd.xy.copy(), []
    vel = np.column_stack([np.cos(sim.crowd.heading), np.sin(sim.crowd.heading)])
    for _ in range(30):
        sim.crowd.step(0.1)
        world.append(sim.crowd.xy.copy())
    world = np.stack(world, axis=1)
    walls = safety.walls_of(convex_halfplanes(scenario.environment.boundary), (box,),
                            circles=pillar)
    path = safety.walker_paths(start, vel, 30, 0.1, walls=walls)
    corner, top = path[0], path[1]
    # back down the diagonal (not along a face of the box), and back down from the pillar
    assert np.allclose(corner[-1] - corner[-2], -0.1 * vel[0], atol=1e-9)
    assert np.allclose(top[-1] - top[-2], -0.1 * vel[1], atol=1e-9)
    # the world turns the step that would enter a wall into one from the walker's last
    # position (the billiard mirrors it): within that step's length of the world's walkers
    assert np.abs(path - world).max() < 0.15


def test_a_walkers_path_does_not_depend_on_who_else_is_traced():
    """Each walker alone gets bit for bit the path it gets among 12 others (the controller
    traces only the walkers that can come near, a different set at every step)."""
    rng = np.random.default_rng(3)
    starts = rng.uniform(-4.7, 4.7, size=(12, 2))
    heading = rng.uniform(-np.pi, np.pi, size=12)
    vel = rng.uniform(0.5, 3.0, size=(12, 1)) * np.column_stack([np.cos(heading),
                                                                  np.sin(heading)])
    walls = safety.walls_of(BOX, WALLS)
    together = safety.walker_paths(starts, vel, 25, 0.1, walls=walls)
    for i in range(12):
        alone = safety.walker_paths(starts[i:i + 1], vel[i:i + 1], 25, 0.1, walls=walls)
        assert np.array_equal(alone[0], together[i])


def test_a_walker_into_a_corner_comes_back_out():
    start, vel = np.array([[4.0, 4.0]]), np.array([[1.0, 1.0]])
    path = safety.walker_paths(start, vel, 20, 0.1, BOX)
    assert path[:, :, 0].max() <= 5.0 - safety.WALKER_RADIUS + 1e-12
    wall = 5.0 - safety.WALKER_RADIUS  # 0.75 m to it, then 1.25 m back: 2 m in 2 s
    assert np.allclose(path[0, -1], [2 * wall - 6.0, 2 * wall - 6.0], atol=1e-9)


LIMITS = (np.array([-1.5, -1.5]), np.array([1.5, 1.5]))  # [m/s, rad/s] of the unicycles below


def test_unicycle_escapes_come_plain_then_turning_on_the_spot_first_at_every_speed():
    x0 = np.array([5.0, 5.0, 0.0])
    dirs = np.array([[0.0, 1.0], [1.0, 0.0]])  # a quarter turn away, and straight ahead
    u = safety.escape_inputs("unicycle", x0, dirs, 10, 0.1, *LIMITS, 1.5, speeds=(1.0, 0.5))
    assert u.shape == (8, 10, 2)  # per speed: 2 plain, then 2 turn-first
    plain, first = u[0], u[2]
    assert np.array_equal(plain[:, 1], first[:, 1])  # the same turn
    assert plain[0, 0] > 0.0  # the plain one drives while it turns ...
    turned = np.cumsum(first[:, 1]) * 0.1  # [rad] heading after each step
    before = np.concatenate([[0.0], turned[:-1]])
    lined_up = np.abs(np.pi / 2 - before) < safety.TURN_FIRST
    assert np.all(first[~lined_up, 0] == 0.0) and np.all(first[lined_up, 0] > 0.0)  # ... this not
    assert np.array_equal(u[1], u[3])  # straight ahead: nothing to turn first
    assert np.allclose(u[4:, :, 0], 0.5 * u[:4, :, 0]) and np.array_equal(u[4:, :, 1], u[:4, :, 1])


def test_a_unicycle_pressed_against_a_wall_facing_into_it_has_a_moving_escape():
    """Driving while it turns breaks the boundary row (it faces slightly into the wall) and
    backing up breaks the neighbour's: only turning on the spot first gets it away from the
    walker coming at it. Set C had this: every full-speed manoeuvre was dropped and the
    robot held still until it was reached."""
    cfg = ControllerConfig()
    square = convex_halfplanes([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    mpc = HmpccMpc(make_dynamics("unicycle"), cfg, 0.1, *LIMITS, 1.5, 0.1, square)
    x0 = np.array([5.0, 9.898, np.pi - 0.23])  # on the boundary row, facing slightly into it
    neighbour = np.array([[6.1, 9.6]])  # behind it
    walker = safety.walker_paths([[5.6, 8.3]], [[-0.45, 0.9]], 25, 0.1, square)
    clear = safety.clearance(cfg.safety_distance)

    def feasible(states):
        return hard_constraints_ok_batch(mpc.model, cfg, states, None, np.zeros((0, 3)),
                                         neighbour)

    u, states = escape.manoeuvres(mpc.model, clear, x0, walker, feasible)[0]
    assert np.abs(u[:, 0]).max() > 0.1, "the best manoeuvre holds still"
    assert safety.intrusion(np.repeat(x0[None, :2], 10, axis=0), walker, clear) > 0.4
    assert safety.intrusion(states[1:, :2], walker, clear) == 0.0


def test_a_robot_a_few_millimetres_past_the_shrunk_boundary_still_has_escapes():
    """The solver leaves a robot pressed into a corner up to HARD_ROW_TOL past its rows. Set C
    had a double integrator 4 mm past both walls of a corner: every manoeuvre, stopping
    included, broke a boundary row by more than FEASIBILITY_TOL, none was kept, and it stayed
    while a walker came into the corner. Rows stopping breaks are relaxed to what it keeps:
    stopping and moving back in pass, going further out does not."""
    cfg = ControllerConfig()
    square = convex_halfplanes([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    for name, x0 in (("double_integrator", [9.904, 0.096, 0.0, 0.0]),
                     ("unicycle", [9.904, 0.096, 0.0]), ("single_integrator", [9.904, 0.096])):
        mpc = HmpccMpc(make_dynamics(name), cfg, 0.1, *LIMITS, 1.5, 0.1, square)
        x0 = np.array(x0)
        stop, _ = mpc.model.stopped_rollout(x0)
        inward = stop.copy()
        inward[1:, :2] += np.outer(np.arange(1, 11), [-0.01, 0.01])  # back in, on the diagonal
        outward = stop.copy()
        outward[1:, 0] += 0.003  # 3 mm further out than stopping
        ok = hard_constraints_ok_batch(mpc.model, cfg, np.stack([stop, inward, outward]), None,
                                       np.zeros((0, 3)), np.zeros((0, 2)))
        assert ok.tolist() == [True, True, False], name
        walker = safety.walker_paths([[8.5, 1.6]], [[0.7, -0.7]], 25, 0.1, square)
        def feasible(states, model=mpc.model):
            return hard_constraints_ok_batch(model, cfg, states, None, np.zeros((0, 3)),
                                             np.zeros((0, 2)))

        moves = escape.manoeuvres(mpc.model, safety.clearance(cfg.safety_distance), x0, walker,
                                  feasible)
        assert len(moves) > 1, name


def test_a_unicycle_fleeing_a_walker_head_on_carries_on_the_way_it_turned():
    """A walker straight at a robot: stepping aside left and right are equally safe. The
    manoeuvre ranked first is the one the robot started last step (its plan carried on),
    whichever side that was; turning back and forth as the sensed heading wobbles loses the
    time the robot had."""
    cfg = ControllerConfig()
    mpc = HmpccMpc(make_dynamics("unicycle"), cfg, 0.1, *LIMITS, 1.5, 0.1, BOX)
    x0 = np.array([0.0, 0.0, 0.0])
    walker = safety.walker_paths([[2.0, 0.0]], [[-1.0, 0.0]], 25, 0.1, BOX)
    clear = safety.clearance(cfg.safety_distance)

    def feasible(states):
        return hard_constraints_ok_batch(mpc.model, cfg, states, None, np.zeros((0, 3)),
                                         np.zeros((0, 2)))

    for side in (1.0, -1.0):  # the turn of last step's escape, carried on
        keep = safety.escape_inputs("unicycle", x0, [[0.0, side]], 10, 0.1, *LIMITS, 1.5)[0]
        u, states = escape.manoeuvres(mpc.model, clear, x0, walker, feasible, keep=keep)[0]
        assert np.array_equal(u, keep)
        assert np.sign(states[-1, 1]) == side
    mirror = safety.escape_inputs("unicycle", x0, [[0.0, 1.0], [0.0, -1.0]], 10, 0.1,
                                  *LIMITS, 1.5)
    pos = np.stack([mpc.model.dynamics.rollout(x0, m, 0.1)[1:, :2] for m in mirror])
    score = safety.intrusion(pos, walker, clear)
    assert abs(score[0] - score[1]) < escape.SCORE_TOL  # the two sides tie


def test_the_score_is_stricter_at_a_stricter_risk_level_and_no_looser_above_it():
    """Clearance, turned headings and look-ahead never shrink as alpha gets smaller; at the
    paper's 0.1 and above they are the paper-level ones (0.6 m at D_s 0.5 m, none, 15 steps)."""
    alphas = [0.5, 0.1, 0.05, 0.01, 0.001]
    for looser, stricter in zip(alphas, alphas[1:]):
        assert safety.clearance(0.5, stricter) >= safety.clearance(0.5, looser)
        assert safety.fan(stricter) >= safety.fan(looser)
        assert safety.look_ahead(stricter) >= safety.look_ahead(looser)
    for alpha in (0.5, 0.1):
        assert (safety.clearance(0.5, alpha), safety.fan(alpha), safety.look_ahead(alpha)) \
            == (pytest.approx(0.6), 0.0, safety.LOOK_AHEAD)
    assert safety.look_ahead(0.01) == safety.LOOK_AHEAD + safety.LOOK_AHEAD_PER_DECADE


def test_no_walker_no_path():
    assert safety.walker_paths(np.zeros((0, 2)), np.zeros((0, 2)), 25, 0.1, BOX, WALLS).shape \
        == (0, 25, 2)


def test_carrying_on_past_a_plan_stops_at_the_first_point_off_the_hard_rows():
    # a plan ending at (0.8, 0) moving +x at 0.1 m per step; the hard rows allow x <= 1.0
    states = np.zeros((11, 4))
    states[:, 0] = np.linspace(-0.2, 0.8, 11)
    feasible = lambda s: s[:, 1, 0] <= 1.0 + 1e-9  # noqa: E731
    onward = safety.carry_on(states, 5, feasible)
    np.testing.assert_allclose(onward[:, 0], [0.9, 1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(onward[:, 1], 0.0)
    onward = safety.carry_on(states, 5, lambda s: np.ones(len(s), dtype=bool))
    np.testing.assert_allclose(onward[:, 0], [0.9, 1.0, 1.1, 1.2, 1.3])


def test_a_robot_with_momentum_is_held_where_it_can_stop():
    """A double integrator's plan ending at 1.5 m/s is scored braking from there at its bound
    (1.5 m/s², 0.825 m on in 10 steps of 0.1 s, then still), not stopped at its plan's end,
    and held at the last point off the hard rows; one already stopped stays."""
    cfg = ControllerConfig()
    mpc = HmpccMpc(make_dynamics("double_integrator"), cfg, 0.1, *LIMITS, 1.5, 0.1, BOX)
    states = np.zeros((11, 4))
    states[:, 0] = np.linspace(-1.5, 0.0, 11)
    states[:, 2] = 1.5  # moving +x at 1.5 m/s at the plan's end
    free = lambda s: np.ones(len(s), dtype=bool)  # noqa: E731
    tail = safety.brake_tail(mpc.model, states, 15, free)
    steps = 0.1 * np.maximum(1.5 - 0.15 * np.arange(15), 0.0)
    np.testing.assert_allclose(tail[:, 0], np.cumsum(steps), atol=1e-12)
    assert tail[-1, 0] == pytest.approx(0.825) and np.all(tail[:, 1] == 0.0)
    wall = lambda s: s[:, 1, 0] <= 0.5 + 1e-9  # noqa: E731
    held = safety.brake_tail(mpc.model, states, 15, wall)
    assert held[:, 0].max() <= 0.5 and held[-1, 0] == held[2, 0] == pytest.approx(0.405)
    batch = safety.brake_tail(mpc.model, np.stack([states, states]), 15, free)
    np.testing.assert_array_equal(batch[1], tail)
    still = states.copy()
    still[:, 2] = 0.0
    np.testing.assert_array_equal(safety.brake_tail(mpc.model, still, 5, free),
                                  np.zeros((5, 2)))


def test_a_manoeuvre_into_a_neighbours_cell_is_cut_short_where_the_cell_ends():
    """A neighbour 1.2 m to the +x side: the buffered cell ends 0.5 m away. A full-speed
    manoeuvre that way breaks it; cut short it is flown as far as the cell allows, then the
    robot stops (a single integrator at once, at 0.45 m; a double integrator brakes, so it
    is cut earlier: the latest cut whose braking stays inside over the horizon)."""
    cfg = ControllerConfig()
    x_start = {"single_integrator": [0.0, 0.0], "double_integrator": [0.0, 0.0, 0.0, 0.0],
               "unicycle": [0.0, 0.0, 0.0]}
    neighbour = np.array([[1.2, 0.0]])
    for name, x0 in x_start.items():
        mpc = HmpccMpc(make_dynamics(name), cfg, 0.1, *LIMITS, 1.5, 0.1, BOX)
        x0 = np.array(x0)
        u = safety.escape_inputs(name, x0, [[1.0, 0.0]], 10, 0.1, *LIMITS, 1.5)[0]
        states = mpc.model.dynamics.rollout(x0, u, 0.1)

        def feasible(s, model=mpc.model):
            return hard_constraints_ok_batch(model, cfg, s, None, np.zeros((0, 3)), neighbour)

        assert not feasible(states[None])[0]
        (cut_u, cut_x), = escape.cut_short(mpc.model, x0, [(u, states)], feasible)
        assert feasible(cut_x[None])[0], name
        reach = cut_x[:, 0].max()
        assert 0.3 < reach <= 0.5 + 1e-3, (name, reach)
        if mpc.model.has_velocity:  # braking hard at the end
            assert np.all(cut_u[-1] * cut_x[-2, 2:4] <= 0.0) and cut_u[-1, 0] == -1.5
        if name == "single_integrator":
            assert reach == pytest.approx(0.45)
    # a manoeuvre that breaks a row at its very first step has nothing to keep
    mpc = HmpccMpc(make_dynamics("single_integrator"), cfg, 0.1, *LIMITS, 1.5, 0.1, BOX)
    x0 = np.array([0.0, 0.0])
    u = np.tile([1.5, 0.0], (10, 1))
    states = mpc.model.dynamics.rollout(x0, u, 0.1)
    close = np.array([[0.3, 0.0]])  # the cell ends 0.05 m away: the first step breaks it
    assert escape.cut_short(mpc.model, x0, [(u, states)], lambda s: hard_constraints_ok_batch(
        mpc.model, cfg, s, None, np.zeros((0, 3)), close)) == []


def test_a_robot_with_momentum_prefers_the_plan_that_carried_on_stays_clear():
    # two plans equally safe held at their ends: the one that stays clear carried on ranks first
    # (whatever its cost), and the carried-on score never outranks the held one
    outrun = escape.rank(0.13, 0.0, 500.0, carried=0.0)
    brake = escape.rank(0.13, 0.0, 100.0, carried=0.13)
    assert outrun < brake
    assert escape.rank(0.05, 0.0, 900.0, carried=0.3) < outrun
    # without momentum (carried 0) the key orders by the held score, the turned one, then cost
    assert escape.rank(0.13, 0.0, 100.0) < escape.rank(0.13, 0.1, 50.0) < escape.rank(0.2, 0, 1)
