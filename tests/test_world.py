"""The world's pure simulation: humans, sensing, safety monitor, coverage metrics."""

import numpy as np
import pytest
import shapely

from hmpcc.contract.scenario import Circle, EnvironmentConfig, HumansConfig, load_scenario, resolve
from hmpcc.contract.scenario.model import environment_from
from hmpcc.model.density import Density
from world.humans import HumanCrowd, walkable_space
from world.metrics import CoverageMetrics, SafetyMonitor
from world.sensing import sense
from world.sim import Simulation

MAZE = EnvironmentConfig(
    boundary=((-5.0, -5.0), (5.0, -5.0), (5.0, 5.0), (-5.0, 5.0)),
    obstacles=(((-1.65, -5.0), (-1.35, -5.0), (-1.35, 1.0), (-1.65, 1.0)),
               ((1.35, -1.0), (1.65, -1.0), (1.65, 5.0), (1.35, 5.0))),
    circles=(Circle(center=(3.0, -3.0), radius=0.4),),
)


def test_humans_stay_in_free_space_and_keep_speed():
    env = environment_from(MAZE)
    cfg = HumansConfig(count=9, radius=0.25, speed=1.0, turn_sigma=1.0,
                       initial=tuple((x, y, h) for x, y, h in zip(
                           np.linspace(-4, 4, 9), np.linspace(-3.5, 3.5, 9), np.linspace(0, 6, 9),
                           strict=True)))
    crowd = HumanCrowd(cfg, env, np.random.default_rng(1))
    walkable = walkable_space(env, cfg.radius)  # where a centre of that radius may be
    start_ok = shapely.contains_xy(walkable, crowd.xy[:, 0], crowd.xy[:, 1])
    assert start_ok.all()
    for _ in range(1500):
        prev = crowd.xy.copy()
        crowd.step(0.1)
        step = np.hypot(*(crowd.xy - prev).T)
        # each step moves ν dt, or 0 when cornered
        assert np.all((np.abs(step - 0.1) < 1e-9) | (step < 1e-12))
        assert env.inside_boundary(crowd.xy).all()
        assert (env.obstacle_distance(crowd.xy) >= cfg.radius - 1e-9).all()


def test_human_motion_is_reproducible_from_the_seed():
    env = environment_from(MAZE)
    cfg = HumansConfig(count=2, initial=((0.0, 0.0, 0.0), (3.0, 3.0, 1.0)))
    a = HumanCrowd(cfg, env, np.random.default_rng(7))
    b = HumanCrowd(cfg, env, np.random.default_rng(7))
    for _ in range(50):
        a.step(0.1)
        b.step(0.1)
    assert np.array_equal(a.xy, b.xy)


def test_sensing_returns_only_what_lies_within_range():
    env = environment_from(MAZE)
    ids = np.array([0, 1, 2])
    states = np.array([[-3.0, 0.0], [-3.0, 4.9], [2.1, 0.0]])  # 4.9 m and 5.1 m away
    humans = np.array([[-3.0, 4.0], [2.5, 0.0]])  # 4 m and 5.5 m away
    v = sense(0, 3, 0.3, ids, states, np.array([10, 11]), humans, env, 5.0)
    assert list(v.neighbor_ids) == [1]
    assert list(v.human_ids) == [10]
    p = shapely.Point(-3.0, 0.0)
    assert len(v.obstacles) >= 1
    for piece in v.obstacles:
        assert shapely.Polygon(piece).distance(p) <= 5.0 + 1e-9
    for pid, piece in enumerate(env.all_pieces):
        if shapely.Polygon(piece).distance(p) <= 5.0 - 1e-6:
            assert pid in v.obstacle_ids
    assert v.circles.shape == (0, 3)  # the circle at (3, -3) is 6.7 m away


def test_safety_monitor_flags_contacts_once_and_intrusions():
    env = environment_from(MAZE)
    mon = SafetyMonitor(env, robot_radius=0.1, human_radius=0.25, safety_distance=0.5)
    mon.check(0, [0, 1], [[-3, 0], [3, 3]], [5], [[-3, 2]])
    assert mon.success and mon.safe
    mon.check(1, [0, 1], [[-3, 0], [3, 3]], [5], [[-3, 0.3]])  # 0.3 m: touches (< 0.35)
    mon.check(2, [0, 1], [[-3, 0], [3, 3]], [5], [[-3, 0.3]])  # same contact, not again
    mon.check(3, [0, 1], [[-1.8, 0], [3.05, 3.0]], [5], [[-3, 3]])  # 0.15 m from the wall
    kinds = [(f.step, f.robot, f.kind, f.other) for f in mon.failures]
    assert kinds == [(1, 0, "human", 5)]
    assert not mon.success and not mon.safe
    assert mon.min_robot_human == pytest.approx(0.3)
    assert mon.min_robot_obstacle == pytest.approx(0.15)
    mon.check(4, [0], [[-1.6, 0.0]], [5], [[-3, 3]])  # inside a wall
    assert (4, 0, "obstacle", -1) in [(f.step, f.robot, f.kind, f.other) for f in mon.failures]
    mon.check(5, [0], [[6.0, 0.0]], [], np.zeros((0, 2)))
    assert any(f.kind == "boundary" for f in mon.failures)


def test_coverage_metrics_against_a_grid_reference():
    env = environment_from(MAZE)
    dens = Density.from_arrays([0.6, 0.4], [[-3, 2], [3, -2]],
                               [np.eye(2), [[1.5, 0.2], [0.2, 0.8]]])
    metrics = CoverageMetrics(env, dens, sensing_range=5.0)
    pos = np.array([[-3.0, 1.5], [3.2, -2.0], [0.0, 0.0], [-4.0, -4.0]])
    got = metrics(pos)
    # reference: 2 cm grid over the free space, nearest robot for H, within r for E
    h = 0.02
    g = np.arange(-5 + h / 2, 5, h)
    X, Y = np.meshgrid(g, g)
    q = np.column_stack([X.ravel(), Y.ravel()])
    free = shapely.contains_xy(env.free, q[:, 0], q[:, 1])
    q = q[free]
    phi = dens(q) * h * h
    d2 = ((q[:, None, :] - pos[None]) ** 2).sum(-1)
    nearest = d2.min(1)
    H_ref = -np.sum(nearest * phi)
    # E: points within r of their nearest robot (the limited cells partition the disks' union)
    # — but cells stop at walls only through Q_free, which the grid already respects
    E_ref = np.sum(phi[nearest <= 2.5**2]) / np.sum(phi)
    assert got.H == pytest.approx(H_ref, rel=5e-3)
    assert got.E == pytest.approx(E_ref, abs=5e-3)
    assert got.Hr >= got.H - 1e-9  # min(d², r²) ≤ d²
    assert 0.0 < got.E <= 1.0


def test_simulation_saturates_inputs_and_stops_silent_robots():
    s = resolve(load_scenario("maze"))
    sim = Simulation(s)
    sim.add_robot(0, sim.slot_state(0))
    sim.add_robot(1, sim.slot_state(1))
    x0, x1 = sim.robots[0].copy(), sim.robots[1].copy()
    sim.advance({0: np.array([100.0, 0.0])})  # robot 1 sent nothing
    assert sim.robots[0][0] - x0[0] == pytest.approx(s.robots.u_max[0] * s.dt)
    assert np.array_equal(sim.robots[1], x1)
    assert sim.step == 1
    with pytest.raises(ValueError):
        sim.add_robot(0, x0)
    assert sim.remove_robot(1) and not sim.remove_robot(1)
