"""Imperfect perception (`[sensing]`): occlusion against hand-built lines of sight, the noise and
miss statistics, determinism (whoever asks, in whatever order), ground truth untouched, and bad
input refused with the key and the file."""

import json
from dataclasses import replace

import numpy as np
import pytest
import shapely

from hmpcc.contract import protocol as proto
from hmpcc.contract.scenario import (
    EnvironmentConfig,
    ScenarioError,
    SensingConfig,
    dump_scenario,
    load_scenario,
    resolve,
    with_overrides,
)
from hmpcc.contract.scenario.config import Circle
from hmpcc.contract.scenario.model import environment_from
from hmpcc_launch.inprocess import run_inprocess
from world.perception import Occluders, Perception
from world.sensing import sense, sense_all
from world.sim import Simulation

from .distributed_util import endpoint, free_port, launch

# a 10 x 10 m room, a 0.3 x 6 m wall rising from the bottom edge, a pillar of radius 0.3 m
WALL = ((4.0, 0.0), (4.3, 0.0), (4.3, 6.0), (4.0, 6.0))
ROOM = EnvironmentConfig(boundary=((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)),
                         obstacles=(WALL,), circles=(Circle(center=(7.0, 8.0), radius=0.3),))


@pytest.fixture(scope="module")
def room():
    return environment_from(ROOM)


@pytest.mark.parametrize("eye, person, clear", [
    ((2.0, 3.0), (6.0, 3.0), False),   # the wall between
    ((2.0, 3.0), (2.0, 9.0), True),    # the wall beside, the line parallel to it
    ((2.0, 7.0), (6.0, 7.0), True),    # past the wall's top end
    ((2.0, 4.0), (6.0, 8.0), True),    # through the corner (4, 6) exactly: it only grazes
    ((3.0, 5.5), (6.0, 6.5), False),   # cutting the corner's inside
    ((4.15, 7.0), (4.15, 9.0), True),  # above the wall, along its axis
    ((4.0, 7.0), (4.0, 9.0), True),    # along the line of its face, beyond it
    ((4.0, 6.0), (4.3, 6.0), True),    # along its top edge: on the outline, not through it
    ((5.0, 8.0), (9.0, 8.0), False),   # the pillar between
    ((5.0, 8.31), (9.0, 8.31), True),  # just clear of the pillar
    ((5.0, 8.29), (9.0, 8.29), False),  # just inside the pillar's edge
    ((6.0, 9.0), (6.5, 8.0), True),    # the pillar beyond the person
])
def test_occlusion_on_hand_built_lines_of_sight(room, eye, person, clear):
    assert Occluders(room).clear(np.array([eye]), np.array([person]))[0] == clear


def test_occlusion_agrees_with_shapely_on_random_lines(room):
    """The vectorized test against a reference: a segment is blocked when its intersection with
    a polygon has length, or it passes closer to a circle's centre than its radius."""
    rng = np.random.default_rng(11)
    a = rng.uniform(0, 10, (3000, 2))
    b = rng.uniform(0, 10, (3000, 2))
    wall = shapely.Polygon(WALL)
    pillar = shapely.Point(7.0, 8.0)
    lines = shapely.linestrings(np.stack([a, b], axis=1))
    through_wall = shapely.length(shapely.intersection(lines, wall)) > 1e-9
    through_pillar = shapely.distance(lines, pillar) < 0.3
    assert through_wall.sum() > 300 and through_pillar.sum() > 100  # both cases well sampled
    np.testing.assert_array_equal(Occluders(room).clear(a, b), ~(through_wall | through_pillar))


def _room_sim(sensing: SensingConfig, robots, humans, seed=4):
    s = resolve(with_overrides(load_scenario("convex"), seed=seed, robots=0, humans=0))
    hum = replace(s.humans, count=len(humans), initial=tuple((x, y, 0.0) for x, y in humans))
    s = replace(s, environment=ROOM, humans=hum, sensing=sensing,
                robots=replace(s.robots, count=0, initial=()))
    sim = Simulation(s)
    for rid, xy in enumerate(robots):
        sim.add_robot(rid, sim.dynamics.initial_state(xy))
    return sim


def test_a_person_behind_the_wall_is_not_sensed_and_ground_truth_is_kept():
    people = [(6.0, 3.0), (3.0, 4.0)]  # behind the wall; on the robot's side
    blind = _room_sim(SensingConfig(occlusion=True), [(2.0, 3.0)], people)
    seeing = _room_sim(SensingConfig(), [(2.0, 3.0)], people)
    assert list(blind.sense(0).human_ids) == [1]
    assert list(seeing.sense(0).human_ids) == [0, 1]
    np.testing.assert_array_equal(blind.sense(0).humans, [people[1]])
    np.testing.assert_array_equal(blind.crowd.xy, people)  # the truth is untouched


def _many_views(sensing: SensingConfig, steps=100):
    """One person seen by 50 robots around it for `steps` steps: (steps * 50) reports."""
    angle = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    robots = [(5.0 + 1.5 * np.cos(a), 8.0 + 1.5 * np.sin(a)) for a in angle]
    sim = _room_sim(sensing, robots, [(5.0, 8.5)])
    reports = []
    for step in range(steps):
        sim.step = step  # the draws are keyed by the step; nothing else changes
        for view in sim.sense_all().values():
            reports.append(view.humans[0] if len(view.human_ids) else None)
    return reports


def test_noise_is_unbiased_with_the_stated_sigma_per_axis():
    sigma = 0.05
    reports = _many_views(SensingConfig(noise=sigma))
    err = np.array(reports) - [5.0, 8.5]
    n = len(err)  # 5000 per axis
    # mean: 4 standard errors; std: its standard error is sigma / sqrt(2n) (1 %), 4 of them
    assert np.all(np.abs(err.mean(axis=0)) < 4 * sigma / np.sqrt(n))
    assert np.all(np.abs(err.std(axis=0) / sigma - 1.0) < 4 / np.sqrt(2 * n))
    assert abs(np.corrcoef(err.T)[0, 1]) < 4 / np.sqrt(n)  # the axes independent
    # independent between steps too: one robot's errors at consecutive steps uncorrelated
    first = err.reshape(100, 50, 2)[:, 0, 0]
    assert abs(np.corrcoef(first[:-1], first[1:])[0, 1]) < 4 / np.sqrt(100)


def test_miss_rate_drops_the_stated_share_of_reports_and_no_noise_without_noise():
    p = 0.2
    reports = _many_views(SensingConfig(miss_rate=p))
    missed = np.mean([r is None for r in reports])
    assert abs(missed - p) < 4 * np.sqrt(p * (1 - p) / len(reports))  # 4 sigma of 5000 draws
    assert all(np.array_equal(r, [5.0, 8.5]) for r in reports if r is not None)


def test_views_depend_on_the_step_only_not_on_who_asks_or_in_which_order():
    sensing = SensingConfig(noise=0.1, occlusion=True, miss_rate=0.3)
    sim = Simulation(resolve(with_overrides(load_scenario("hall"), seed=3)))
    perception = Perception(sensing, sim.env, seed=3)
    rng = np.random.default_rng(5)
    xy = rng.uniform(-15, 15, (40, 2))
    states = np.column_stack([xy, np.zeros(40)])
    ids = np.arange(40) * 3
    human_xy = rng.uniform(-15, 15, (60, 2))
    human_ids = np.arange(60) + 100
    args = (ids, states, human_ids, human_xy, sim.env, 5.0, perception)
    batch = sense_all(9, 0.9, *args)
    assert sum(len(v.human_ids) for v in batch.values()) > 50
    for rid in ids[::-1]:  # one by one, in the reverse order, twice
        for _ in range(2):
            assert proto.encode(sense(int(rid), 9, 0.9, *args)) == proto.encode(batch[int(rid)])
    # half the team: what the others are told of the humans does not change
    half = sense_all(9, 0.9, ids[::2], states[::2], *args[2:])
    for r in ids[::2]:
        np.testing.assert_array_equal(half[int(r)].human_ids, batch[int(r)].human_ids)
        np.testing.assert_array_equal(half[int(r)].humans, batch[int(r)].humans)
    # another step, other draws
    assert any(proto.encode(v) != proto.encode(batch[r]) for r, v in
               sense_all(10, 0.9, *args).items())


def test_perfect_sensing_is_the_plain_sensor():
    sim = Simulation(resolve(load_scenario("crowd")))
    assert sim.perception is None  # the default [sensing] costs nothing and changes nothing


def test_bad_sensing_values_name_the_key_and_the_file(tmp_path):
    for text, key in (("noise = -0.1", "sensing.noise"), ("miss_rate = 1.0", "sensing.miss_rate"),
                      ("miss_rate = -0.5", "sensing.miss_rate"),
                      ("occlusion = 1", "sensing.occlusion"), ("blur = 1", "sensing.blur")):
        path = tmp_path / "bad.toml"
        path.write_text(f"[density]\nrandom_components = 1\n\n[sensing]\n{text}\n")
        with pytest.raises(ScenarioError) as err:
            load_scenario(path)
        assert "bad.toml" in str(err.value) and key in str(err.value)


def test_the_resolved_scenario_writes_the_sensing_table(tmp_path):
    s = resolve(with_overrides(load_scenario("crowd"),
                               settings=(("sensing.noise", 0.05), ("sensing.occlusion", True))))
    dump_scenario(s, tmp_path / "s.toml")
    again = load_scenario(tmp_path / "s.toml")
    assert again.sensing == SensingConfig(noise=0.05, occlusion=True, miss_rate=0.0)
    assert "[sensing]" in (tmp_path / "s.toml").read_text()


def test_another_sensing_seed_senses_the_same_episode_through_other_draws():
    base = resolve(with_overrides(load_scenario("crowd"), seed=4, duration=0.5,
                                  settings=(("sensing.noise", 0.05),)))
    assert base.sensing.seed is None  # unset: the scenario's seed, so the run is as it was

    def first_views(s):
        sim = Simulation(s)
        for rid in range(s.robots.count):
            sim.add_robot(rid, sim.slot_state(rid))
        return sim, sim.sense_all()

    sim, views = first_views(base)
    _, same = first_views(replace(base, sensing=replace(base.sensing, seed=4)))
    other_sim, other = first_views(replace(base, sensing=replace(base.sensing, seed=5)))
    sensed = [r for r, v in views.items() if len(v.human_ids)]
    assert sensed
    for r in sensed:
        np.testing.assert_array_equal(same[r].humans, views[r].humans)
        # the same people at the same true positions, told with other noise of the same size
        np.testing.assert_array_equal(other[r].human_ids, views[r].human_ids)
        assert not np.array_equal(other[r].humans, views[r].humans)
        assert np.max(np.abs(other[r].humans - views[r].humans)) < 10 * 0.05
    start = sim.crowd.xy.copy()
    for _ in range(5):  # the people walk on as before: the sensor's seed is the sensor's only
        sim.advance({})
        other_sim.advance({})
    assert np.max(np.abs(sim.crowd.xy - start)) > 0.1  # they did walk
    np.testing.assert_array_equal(other_sim.crowd.xy, sim.crowd.xy)


def test_lockstep_equals_inprocess_with_imperfect_sensing(tmp_path):
    """Real processes over Zenoh, sensing on: the same states.csv, byte for byte; and the
    sensing changed the run (the robots saw something else than with a perfect sensor)."""
    s = resolve(with_overrides(load_scenario("crowd"), seed=7, duration=2.0, robots=3, humans=4,
                               settings=(("sensing.noise", 0.1), ("sensing.occlusion", True),
                                         ("sensing.miss_rate", 0.2))))
    dump_scenario(s, tmp_path / "s.toml")
    run_inprocess(s, tmp_path / "inproc", progress=False)
    r = launch("run", tmp_path / "s.toml", "--run-id", "perception-eq", "--listen",
               endpoint(free_port()), "--out", tmp_path / "dist", "--quiet")
    assert r.returncode == 0, r.stderr
    a = (tmp_path / "inproc" / "states.csv").read_bytes()
    assert a == (tmp_path / "dist" / "states.csv").read_bytes()
    run_inprocess(replace(s, sensing=SensingConfig()), tmp_path / "perfect", progress=False)
    assert a != (tmp_path / "perfect" / "states.csv").read_bytes()
    summary = json.loads((tmp_path / "dist" / "summary.json").read_text())
    assert summary["mode"] == "lockstep" and summary["steps"] == s.steps
    local = json.loads((tmp_path / "inproc" / "summary.json").read_text())
    assert (summary["contacts"], summary["proxemics"]) == (local["contacts"], local["proxemics"])
