"""`sense_all` (the world's one-pass sensor, k-d trees and vectorized piece distances) gives every
robot exactly the view `sense` gives it, neighbours and pieces at exactly R included."""

import numpy as np
import pytest

from hmpcc.contract import protocol as proto
from hmpcc.contract.scenario import load_scenario, resolve
from world.sensing import sense, sense_all
from world.sim import Simulation


def _same_views(ids, states, human_ids, humans, env, r):
    batch = sense_all(7, 0.7, ids, states, human_ids, humans, env, r)
    assert sorted(batch) == sorted(int(i) for i in ids)
    for rid in ids:
        one = sense(int(rid), 7, 0.7, ids, states, human_ids, humans, env, r)
        assert proto.encode(batch[int(rid)]) == proto.encode(one)


@pytest.mark.parametrize("name", ["hall", "crowd", "convex"])
def test_sense_all_equals_sense_on_random_teams(name):
    sim = Simulation(resolve(load_scenario(name)))
    rng = np.random.default_rng(3)
    minx, miny, maxx, maxy = sim.env.boundary.bounds
    for n, h in ((1, 0), (2, 1), (12, 5), (60, 25)):
        xy = rng.uniform([minx, miny], [maxx, maxy], size=(n, 2))
        states = np.column_stack([xy, rng.uniform(-3, 3, n)])
        ids = np.sort(rng.choice(1000, size=n, replace=False))
        humans = rng.uniform([minx, miny], [maxx, maxy], size=(h, 2))
        _same_views(ids, states, np.arange(100, 100 + h), humans, sim.env, 5.0)


def test_sense_all_keeps_the_edge_of_the_range():
    """Neighbours and humans at exactly R are seen, a hair beyond R are not, as in `sense`."""
    sim = Simulation(resolve(load_scenario("convex")))
    r = 2.0
    states = np.array([[0.0, 0.0, 0.0], [r, 0.0, 0.0], [0.0, r + 1e-12, 0.0],
                       [-r / np.sqrt(2), -r / np.sqrt(2), 0.0], [0.0, 0.0, 1.0]])
    humans = np.array([[0.0, -r], [r + 1e-12, 0.0]])
    ids = np.arange(len(states))
    _same_views(ids, states, np.array([50, 51]), humans, sim.env, r)
    view = sense_all(0, 0.0, ids, states, np.array([50, 51]), humans, sim.env, r)[0]
    assert list(view.neighbor_ids) == [1, 3, 4]  # robot 4 stands on robot 0's spot
    assert list(view.human_ids) == [50]


def test_simulation_senses_every_robot_at_once():
    sim = Simulation(resolve(load_scenario("crowd")))
    for rid in range(sim.scenario.robots.count):
        sim.add_robot(rid, sim.slot_state(rid))
    views = sim.sense_all()
    assert all(proto.encode(views[r]) == proto.encode(sim.sense(r)) for r in sim.robots)


@pytest.mark.parametrize("name", ["hall", "crowd"])
def test_sense_all_equals_sense_with_imperfect_perception(name):
    """Occlusion, misses and noise on: each robot's view from the one pass is still, byte for
    byte, the view `sense` gives it alone (the draws are keyed by step and robot)."""
    from hmpcc.contract.scenario import SensingConfig
    from world.perception import Perception

    sim = Simulation(resolve(load_scenario(name)))
    perception = Perception(SensingConfig(noise=0.05, occlusion=True, miss_rate=0.2), sim.env,
                            seed=1)
    rng = np.random.default_rng(8)
    minx, miny, maxx, maxy = sim.env.boundary.bounds
    for n, h in ((1, 3), (12, 9), (50, 20)):
        xy = rng.uniform([minx, miny], [maxx, maxy], size=(n, 2))
        states = np.column_stack([xy, rng.uniform(-3, 3, n)])
        ids = np.sort(rng.choice(1000, size=n, replace=False))
        humans = rng.uniform([minx, miny], [maxx, maxy], size=(h, 2))
        human_ids = np.arange(100, 100 + h)
        batch = sense_all(3, 0.3, ids, states, human_ids, humans, sim.env, 5.0, perception)
        for rid in ids:
            one = sense(int(rid), 3, 0.3, ids, states, human_ids, humans, sim.env, 5.0,
                        perception)
            assert proto.encode(batch[int(rid)]) == proto.encode(one)
