"""Scenario loading, validation, resolution and writing (docs/design.md §8, §9)."""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib

import numpy as np
import pytest
import shapely
import tomli_w

from hmpcc.contract.scenario import (
    Circle,
    Component,
    ControllerConfig,
    DensityConfig,
    EnvironmentConfig,
    HumansConfig,
    RobotsConfig,
    Scenario,
    ScenarioError,
    builtin_names,
    controller_from_table,
    dump_scenario,
    load_scenario,
    resolve,
    scenario_from_dict,
    scenario_to_dict,
    with_overrides,
)

TOL = 1e-9  # [m] slack on distance checks (shapely distances are exact up to rounding)


def _walk(v, path="s"):
    """Yield (path, leaf) for every leaf of a dataclass/tuple tree."""
    if dataclasses.is_dataclass(v):
        for f in dataclasses.fields(v):
            yield from _walk(getattr(v, f.name), f"{path}.{f.name}")
    elif isinstance(v, tuple | list):
        for i, x in enumerate(v):
            yield from _walk(x, f"{path}[{i}]")
    else:
        yield path, v


def _base() -> dict:
    """A small valid scenario that exercises every table, with explicit starts."""
    return {
        "name": "base",
        "seed": 3,
        "dt": 0.1,
        "duration": 2.0,
        "environment": {
            "boundary": [[0, 0], [10, 0], [10, 10], [0, 10]],
            "obstacles": [[[4, 0], [4.3, 0], [4.3, 6], [4, 6]]],
            "circles": [{"center": [7, 7], "radius": 0.3}],
        },
        "density": {
            "components": [
                {"weight": 0.6, "mean": [2, 8], "cov": [[1, 0], [0, 1]]},
                {"weight": 0.4, "mean": [8, 2], "cov": [[1.5, 0.2], [0.2, 0.8]]},
            ]
        },
        "robots": {
            "count": 3,
            "dynamics": "unicycle",
            "initial": [[1, 1, 0], [2, 1], [8, 8, 1.0]],
            "u_min": [-1.5, -1.5],
            "u_max": [1.5, 1.5],
        },
        "humans": {"count": 1, "initial": [[6, 3, 0.5]]},
        "controller": {"kind": "hmpcc", "horizon": 10, "alpha": 0.1},
    }


def _set(d: dict, dotted: str, value) -> dict:
    """Set a dotted key (integers index lists) in a deep copy of d."""
    d = copy.deepcopy(d)
    *head, last = dotted.split(".")
    node = d
    for k in head:
        node = node[int(k)] if isinstance(node, list) else node[k]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return d


def _free_geometry(s: Scenario):
    env = s.environment
    boundary = shapely.Polygon(env.boundary)
    pieces = [shapely.Polygon(o) for o in env.obstacles]
    pieces += [shapely.Point(c.center).buffer(c.radius, quad_segs=64) for c in env.circles]
    return boundary, pieces


# -- built-ins -------------------------------------------------------------------------------


def test_builtins_load_resolve_and_match_the_paper():
    assert set(builtin_names()) >= {"convex", "maze", "crowd", "turtlebot", "default"}
    for name in builtin_names():
        s = load_scenario(name)
        r = resolve(s)
        assert r.name == name
        nones = [p for p, x in _walk(r) if x is None]
        # unset sensing.seed is no random part: the sensor draws from the scenario's seed, and
        # stays with it when a sweep gives a resolved file other seeds
        assert nones == ["s.sensing.seed"], nones
        assert len(r.robots.initial) == r.robots.count
        assert all(len(row) == 3 for row in r.robots.initial)
        assert len(r.humans.initial) == r.humans.count
        assert r.robots.start_clearance == pytest.approx(3 * r.controller.safety_distance)
        assert math.isclose(sum(c.weight for c in r.density.components), 1.0, rel_tol=1e-12)

    square = ((-5.0, -5.0), (5.0, -5.0), (5.0, 5.0), (-5.0, 5.0))
    convex = load_scenario("convex")
    assert convex.environment.boundary == square and convex.environment.obstacles == ()
    assert (convex.robots.count, convex.robots.dynamics) == (6, "double_integrator")
    assert (convex.humans.count, convex.duration, convex.steps) == (0, 10.0, 100)
    assert resolve(convex).robots.u_max == (1.5, 1.5)

    maze = load_scenario("maze")
    walls = [shapely.Polygon(o) for o in maze.environment.obstacles]
    assert [w.area for w in walls] == pytest.approx([1.8, 1.8], abs=1e-12)
    assert [w.centroid.x for w in walls] == pytest.approx([-1.5, 1.5], abs=1e-12)
    assert [w.bounds[1] for w in walls] == pytest.approx([-5.0, -1.0], abs=1e-12)
    assert [w.bounds[3] for w in walls] == pytest.approx([1.0, 5.0], abs=1e-12)
    assert (maze.robots.dynamics, maze.humans.count, maze.duration) == ("single_integrator", 0, 15)

    crowd = load_scenario("crowd")
    assert crowd.environment == maze.environment
    assert (crowd.robots.count, crowd.robots.dynamics, crowd.humans.count) == (6, "unicycle", 6)
    assert (crowd.humans.speed, crowd.humans.turn_sigma) == (1.0, 1.0)

    tb = load_scenario("turtlebot")
    assert shapely.Polygon(tb.environment.boundary).area == pytest.approx(400.0)
    assert (tb.robots.u_min, tb.robots.u_max) == ((-0.22, -2.84), (0.22, 2.84))
    assert (tb.robots.count, tb.humans.count, tb.duration) == (3, 3, 60.0)
    for s in (convex, maze, crowd, tb):
        c = s.controller
        assert (s.dt, c.horizon, c.alpha, c.safety_distance) == (0.1, 10, 0.1, 0.5)
        assert s.robots.sensing_range == 5.0
    assert (maze.density.random_components, maze.density.random_cov) == (2, 1.75)


# -- round trip ------------------------------------------------------------------------------


def test_resolved_scenario_round_trips_and_resolve_is_idempotent(tmp_path):
    for name in builtin_names():
        r = resolve(load_scenario(name))
        assert resolve(r) == r
        path = tmp_path / f"{name}.toml"
        dump_scenario(r, path)
        back = load_scenario(path)
        assert back == r
        for (p, a), (_, b) in zip(_walk(r), _walk(back), strict=True):
            if isinstance(a, float):
                assert a.hex() == b.hex(), p


def test_floats_round_trip_bit_identically_through_tomli_w(tmp_path):
    d = _base()
    d["dt"] = 0.1 + 0.2  # 0.30000000000000004
    d["duration"] = 1 / 3 * 10
    d["robots"]["radius"] = 5e-324 * 2**1000  # far from any short decimal
    d["robots"]["initial"] = [[math.pi, math.e, -1e-300], [1 / 7, 2 / 3], [1e-05, 8, 1]]
    s = resolve(scenario_from_dict(d))
    written = scenario_to_dict(s)
    back = scenario_from_dict(tomllib.loads(tomli_w.dumps(written)))
    assert back == s
    dump_scenario(s, tmp_path / "s.toml")  # the compacted layout of the run folders
    assert load_scenario(tmp_path / "s.toml") == s
    assert load_scenario(tmp_path / "s.toml").robots.initial[0][2].hex() == (-1e-300).hex()
    assert back.dt.hex() == (0.1 + 0.2).hex()
    assert back.robots.initial[1][0].hex() == (1 / 7).hex()
    assert back.robots.radius.hex() == s.robots.radius.hex()


def test_to_dict_writes_every_field_with_no_none():
    d = scenario_to_dict(load_scenario("crowd"))

    def check(cls, table):
        assert set(table) == {f.name for f in dataclasses.fields(cls)}, cls

    check(Scenario, d)
    for key, cls in [
        ("environment", EnvironmentConfig),
        ("density", DensityConfig),
        ("robots", RobotsConfig),
        ("humans", HumansConfig),
        ("controller", ControllerConfig),
    ]:
        check(cls, d[key])
    assert d["robots"]["start_clearance"] == 1.5
    assert d["robots"]["u_min"] == [-1.5, -1.5]
    assert len(d["humans"]["initial"]) == 6


CONFIGS = (Circle, Component, EnvironmentConfig, DensityConfig, RobotsConfig, HumansConfig,
           ControllerConfig, Scenario)


def test_every_dataclass_field_has_a_parser():
    for cls in CONFIGS:
        for f in dataclasses.fields(cls):
            assert callable(f.metadata.get("parse")), f"{cls.__name__}.{f.name}"


def test_controller_table_is_validated_naming_the_key():
    assert controller_from_table({}) == ControllerConfig()
    c = controller_from_table({"kind": "baseline", "horizon": 12, "alpha": 0.2}, "spec")
    assert (c.kind, c.horizon, c.alpha) == ("baseline", 12, 0.2) and type(c.alpha) is float
    full = scenario_to_dict(load_scenario("crowd"))["controller"]
    assert controller_from_table(full) == resolve(load_scenario("crowd")).controller
    for key, value in [("alpha", 1.0), ("horizon", 0), ("predictor", "oracle"), ("history", 1),
                       ("repulsion_range", 0.4), ("colour", "red")]:
        with pytest.raises(ScenarioError, match=rf"^robot spec: controller\.{key}: "):
            controller_from_table({**full, key: value}, "robot spec")


def test_ints_are_accepted_for_floats_and_input_is_not_modified():
    d = _base()
    d["dt"] = 1
    d["duration"] = 3
    before = copy.deepcopy(d)
    s = scenario_from_dict(d)
    assert d == before
    assert type(s.dt) is float and s.dt == 1.0
    assert s.environment.boundary[1] == (10.0, 0.0)
    assert all(type(x) is float for row in s.robots.initial for x in row)
    r = resolve(s)
    assert r.robots.initial[1] == (2.0, 1.0, 0.0)  # a given [x, y] row gets theta 0


# -- random parts ----------------------------------------------------------------------------


def test_same_seed_same_draws_other_seed_other_draws():
    s = load_scenario("crowd")
    a, b = resolve(s), resolve(load_scenario("crowd"))
    assert a == b
    c = resolve(dataclasses.replace(s, seed=s.seed + 1))
    assert c.density.components != a.density.components
    assert c.robots.initial != a.robots.initial
    assert c.humans.initial != a.humans.initial
    mean_shift = np.subtract(c.density.components[0].mean, a.density.components[0].mean)
    assert np.linalg.norm(mean_shift) > 1e-6


def test_explicit_density_or_humans_do_not_move_other_draws():
    s = load_scenario("crowd")
    r = resolve(s)
    # density written out, starts still random
    r2 = resolve(dataclasses.replace(s, density=r.density))
    assert (r2.robots.initial, r2.humans.initial) == (r.robots.initial, r.humans.initial)
    # starts written out, density still random
    r3 = resolve(dataclasses.replace(s, robots=r.robots, humans=r.humans))
    assert r3.density == r.density
    # humans written out, robots still random: the robots' own stream is untouched
    r4 = resolve(dataclasses.replace(s, humans=r.humans))
    assert r4.robots.initial == r.robots.initial


@pytest.mark.parametrize("name", ["crowd", "turtlebot", "maze", "convex"])
def test_drawn_starts_keep_their_clearances(name):
    base = load_scenario(name)
    for seed in range(5):
        s = resolve(dataclasses.replace(base, seed=seed))
        boundary, pieces = _free_geometry(s)
        ring = boundary.exterior
        robots = np.array([row[:2] for row in s.robots.initial])
        humans = np.array([row[:2] for row in s.humans.initial]).reshape(-1, 2)
        clear = s.robots.start_clearance
        rp = shapely.points(robots)
        assert np.all(shapely.contains(boundary, rp))
        assert np.all(shapely.distance(ring, rp) >= s.controller.safety_distance - TOL)
        for piece in pieces:
            assert np.all(shapely.distance(piece, rp) >= clear - TOL)
        if len(humans):
            hp = shapely.points(humans)
            assert np.all(shapely.contains(boundary, hp))
            assert np.all(shapely.distance(ring, hp) >= s.humans.radius - TOL)
            for piece in pieces:
                assert np.all(shapely.distance(piece, hp) >= s.humans.radius - TOL)
            rh = np.linalg.norm(robots[:, None] - humans[None], axis=2)
            assert rh.min() >= clear - TOL
        rr = np.linalg.norm(robots[:, None] - robots[None], axis=2)
        rr[np.diag_indices(len(robots))] = np.inf
        assert rr.min() >= 2 * s.robots.radius - TOL
        if not base.density.components:
            means = shapely.points([c.mean for c in s.density.components])
            assert np.all(shapely.contains(boundary, means))
            for piece in pieces:
                assert not np.any(shapely.contains(piece, means))


def test_drawn_means_cover_the_free_space_uniformly():
    # 400 components over the maze: no mean in a wall, and the share left of the first wall
    # matches its share of the free area (binomial std ~ 0.022; tolerance 4 std).
    d = scenario_to_dict(load_scenario("maze"))
    d["density"] = {"random_components": 400}
    del d["robots"]["initial"], d["humans"]["initial"]
    r = resolve(scenario_from_dict(d))
    means = np.array([c.mean for c in r.density.components])
    boundary, pieces = _free_geometry(r)
    free = boundary.difference(shapely.union_all(pieces))
    left = free.intersection(shapely.box(-5, -5, -1.65, 5)).area / free.area
    assert abs(np.mean(means[:, 0] < -1.65) - left) < 4 * math.sqrt(left * (1 - left) / 400)
    for piece in pieces:
        assert not np.any(shapely.contains_xy(piece, means[:, 0], means[:, 1]))


def test_impossible_draw_is_a_clear_error():
    s = load_scenario("crowd")
    s = dataclasses.replace(s, robots=dataclasses.replace(s.robots, start_clearance=50.0))
    with pytest.raises(ScenarioError, match=r"robots\.initial: could not draw 6 points"):
        resolve(s)


# -- overrides -------------------------------------------------------------------------------


def test_overrides():
    s = load_scenario("crowd")
    r = with_overrides(s, robots=9, humans=2, duration=5.0, controller="baseline")
    assert (r.robots.count, len(r.robots.initial), r.humans.count, len(r.humans.initial)) == (
        9,
        9,
        2,
        2,
    )
    assert (r.duration, r.controller.kind) == (5.0, "baseline")
    assert r.density == resolve(s).density  # the density does not depend on counts
    # unresolved: a new seed redraws every random part
    a, b = with_overrides(s, seed=1), resolve(s)
    assert a.seed == 1 and a.robots.initial != b.robots.initial and a.density != b.density
    # resolved: a new seed keeps what is written out; a new count redraws only that group
    c = with_overrides(b, seed=7)
    assert c.seed == 7 and (c.density, c.robots, c.humans) == (b.density, b.robots, b.humans)
    e = with_overrides(b, robots=4)
    assert len(e.robots.initial) == 4
    # redrawn from the same stream: the greedy draw keeps the first positions of the longer draw
    assert [row[:2] for row in e.robots.initial] == [row[:2] for row in b.robots.initial[:4]]
    f = with_overrides(b, robots=4, seed=1)
    assert [row[:2] for row in f.robots.initial] != [row[:2] for row in b.robots.initial[:4]]
    assert e.humans == b.humans
    same = with_overrides(b, robots=6, dynamics="single_integrator")
    assert same.robots.initial == b.robots.initial
    assert same.robots.dynamics == "single_integrator"
    with pytest.raises(ScenarioError, match=r"robots\.count: must be a non-negative integer"):
        with_overrides(s, robots=-1)
    with pytest.raises(ScenarioError, match=r"controller\.kind"):
        with_overrides(s, controller="pid")
    with pytest.raises(ScenarioError, match=r"robots\.dynamics"):
        with_overrides(s, dynamics="tank")


# -- bad inputs ------------------------------------------------------------------------------

BOWTIE = [[0, 0], [10, 10], [10, 0], [0, 10]]

BAD = [
    # (dotted key to set, value, key the message must name)
    ("speed", 1.0, "speed"),
    ("robots.colour", "red", "robots.colour"),
    ("density.components.0.wieght", 1.0, "density.components[0].wieght"),
    ("robots.count", -1, "robots.count"),
    ("robots.count", True, "robots.count"),
    ("humans.count", 1.5, "humans.count"),
    ("seed", -1, "seed"),
    ("robots.radius", "big", "robots.radius"),
    ("dt", 0, "dt"),
    ("dt", math.nan, "dt"),
    ("duration", -1.0, "duration"),
    ("duration", 0.05, "duration"),  # shorter than dt
    ("density.components.0.cov", [[1, 2], [2, 1]], "density.components[0].cov"),  # not PD
    ("density.components.1.cov", [[1, 0.2], [0.1, 1]], "density.components[1].cov"),  # asym.
    ("density.components.0.weight", 0.0, "density.components[0].weight"),
    ("density.components.0.mean", [1, 2, 3], "density.components[0].mean"),
    ("density", {"components": [], "random_components": 0}, "density.components"),
    ("robots.initial", [[1, 1], [2, 1]], "robots.initial"),
    ("robots.initial.1", [2, 1, 0, 0], "robots.initial[1]"),
    ("robots.initial.2", [4.1, 3.0], "robots.initial[2]"),  # inside the wall
    ("robots.initial.2", [7.1, 7.0], "robots.initial[2]"),  # inside the circle
    ("robots.initial.0", [11.0, 5.0], "robots.initial[0]"),  # outside the boundary
    ("humans.initial.0", [5.0, -1.0, 0.0], "humans.initial[0]"),
    ("humans.initial.0", [5.0, 1.0], "humans.initial[0]"),
    ("robots.dynamics", "tank", "robots.dynamics"),
    ("controller.kind", "pid", "controller.kind"),
    ("controller.coverage_scale", "area", "controller.coverage_scale"),
    ("controller.robot_avoidance", "orca", "controller.robot_avoidance"),
    ("controller.predictor", "oracle", "controller.predictor"),
    ("robots.u_min", [1.5, -1.5], "robots.u_min"),  # u_min >= u_max
    ("robots.u_min", [-1.5, -1.5, -1.5], "robots.u_min"),
    ("robots.u_max", [-2.0, -2.0], "robots.u_min"),  # against the other bound
    ("environment.boundary", BOWTIE, "environment.boundary"),
    ("environment.boundary", [[0, 0], [10, 0], [20, 0]], "environment.boundary"),  # zero area
    ("environment.boundary", [[0, 0], [10, 0]], "environment.boundary"),
    ("environment.obstacles.0", [[4, 4], [5, 5], [5, 4], [4, 5]], "environment.obstacles[0]"),
    ("environment.obstacles.0", [[9, 9], [11, 9], [11, 11], [9, 11]], "environment.obstacles[0]"),
    ("environment.circles.0", {"center": [7, 7]}, "environment.circles[0].radius"),
    ("environment.circles.0", {"center": [9.9, 7], "radius": 0.3}, "environment.circles[0]"),
    ("environment", 3, "environment"),
    ("controller.alpha", 1.0, "controller.alpha"),
    ("controller.horizon", 0, "controller.horizon"),
    ("controller.sqp_iterations", 0, "controller.sqp_iterations"),
    ("controller.history", 1, "controller.history"),
    ("controller.slack_weight", 0.0, "controller.slack_weight"),
    ("controller.repulsion_range", 0.4, "controller.repulsion_range"),
    ("robots.sensing_range", 0, "robots.sensing_range"),
    ("humans.radius", -0.25, "humans.radius"),
]


@pytest.mark.parametrize(("dotted", "value", "key"), BAD, ids=[f"{k}={v!r}" for k, v, _ in BAD])
def test_bad_input_is_refused_naming_key_and_file(tmp_path, dotted, value, key):
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(_set(_base(), dotted, value)))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert isinstance(err.value, ValueError)
    assert "bad.toml" in msg and f"{key}:" in msg, msg


def test_base_scenario_is_valid_so_the_table_tests_one_thing(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(_base()))
    r = resolve(load_scenario(path))
    assert r.robots.initial[2] == (8.0, 8.0, 1.0) and r.humans.initial == ((6.0, 3.0, 0.5),)


def test_unknown_source_and_bad_toml(tmp_path):
    with pytest.raises(ScenarioError, match="nosuch.toml.*built-in name"):
        load_scenario(tmp_path / "nosuch.toml")
    bad = tmp_path / "broken.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match="broken.toml: invalid TOML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match=r"<dict>: robots\.count"):
        scenario_from_dict({"robots": {"count": -1}})
