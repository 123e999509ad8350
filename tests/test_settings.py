"""`--set KEY=VALUE` on `run` and `experiment`: dotted TOML keys, values read as TOML (else as
strings), validated like the file, recorded in the resolved scenario (docs/design.md §8)."""

from __future__ import annotations

import tomllib

import pytest

from hmpcc.contract.scenario import (
    ScenarioError,
    load_scenario,
    parse_setting,
    setting_text,
    with_overrides,
)
from hmpcc_launch.experiments.planning import make_scenario, plan_runs
from tests.distributed_util import launch


@pytest.mark.parametrize("text, expected", [
    ("controller.alpha=0.01", ("controller.alpha", 0.01)),
    ("controller.horizon=8", ("controller.horizon", 8)),
    ("controller.horizon = 8", ("controller.horizon", 8)),
    ("seed=1e3", ("seed", 1000.0)),  # a float: refused later as the seed
    ("duration=inf", ("duration", float("inf"))),
    ("robots.initial=[[1, 2], [3, 4.5]]", ("robots.initial", [[1, 2], [3, 4.5]])),
    ('name="my run"', ("name", "my run")),
    ("name=my run", ("name", "my run")),  # not TOML: a string
    ("controller.predictor=static", ("controller.predictor", "static")),
    ("controller.kind=examples.lloyd:LloydController",
     ("controller.kind", "examples.lloyd:LloydController")),
    ("environment.circles=[{ center = [1, 1], radius = 0.5 }]",
     ("environment.circles", [{"center": [1, 1], "radius": 0.5}])),
])
def test_values_are_read_as_toml_else_as_strings(text, expected):
    assert parse_setting(text) == expected
    key, value = expected
    assert parse_setting(setting_text(key, value)) == expected  # written back, read again


@pytest.mark.parametrize("text", ["controller.alpha", "=3", ".alpha=1", "a..b=1", "a b=1"])
def test_a_malformed_setting_is_refused(text):
    with pytest.raises(ScenarioError, match="expected KEY=VALUE"):
        parse_setting(text)


def test_the_round_trip_through_the_resolved_scenario(tmp_path):
    """`run … --set` writes the settings into scenario.toml; running that file alone gives the
    same run, byte for byte."""
    out, again = tmp_path / "set", tmp_path / "again"
    r = launch("run", "crowd", "--inprocess", "--duration", 0.5, "--set", "controller.alpha=0.01",
               "--set", "controller.horizon=8", "--set", "robots.count=2",
               "--set", "humans.speed=0.5", "--set", "name=my study", "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    resolved = tomllib.loads((out / "scenario.toml").read_text())
    assert resolved["controller"]["alpha"] == 0.01 and resolved["controller"]["horizon"] == 8
    assert resolved["robots"]["count"] == 2 and len(resolved["robots"]["initial"]) == 2
    assert resolved["humans"]["speed"] == 0.5 and resolved["name"] == "my study"
    r = launch("run", out / "scenario.toml", "--inprocess", "--out", again, "--quiet")
    assert r.returncode == 0, r.stderr
    assert (again / "states.csv").read_bytes() == (out / "states.csv").read_bytes()
    assert (again / "scenario.toml").read_bytes() == (out / "scenario.toml").read_bytes()


@pytest.mark.parametrize("setting, message", [
    ("controller.horizont=8", "controller.horizont: unknown key"),
    ("controller.alpha=2", "controller.alpha: must be a number in (0, 1), got 2"),
    ("humans.speed=-1", "humans.speed: must be a non-negative number"),
    ("controller.alpha.x=1", "controller.alpha is not a table"),
    ("controller=3", "controller: must be a table"),
    ("controller.alpha", "expected KEY=VALUE"),
])
def test_a_bad_setting_exits_2_naming_the_key(tmp_path, setting, message):
    for command in (["run", "convex", "--inprocess"], ["experiment", "convex", "--runs", "1"]):
        out = tmp_path / command[0]
        r = launch(*command, "--set", setting, "--out", out, timeout=60)
        assert r.returncode == 2, (command, r.stderr)
        assert message in r.stderr and "Traceback" not in r.stderr, (command, r.stderr)
        assert not out.exists()


def test_settings_apply_before_the_draw_and_the_named_flags_after():
    base = load_scenario("convex")
    s = with_overrides(base, settings=[("controller.safety_distance", 0.7), ("seed", 5)],
                       seed=2)
    assert s.seed == 2 and s.robots.start_clearance == pytest.approx(2.1)  # 3 D_s, drawn with it
    assert s == with_overrides(load_scenario("convex"), seed=2, settings=[
        parse_setting("controller.safety_distance=0.7")])


def test_the_catalogs_variants_are_settings():
    """hmpcc-static of set C is `--set controller.predictor=static` (with the set's alpha)."""
    for spec in plan_runs("crowd", 2):
        if spec.controller != "hmpcc-static":
            continue
        by_hand = with_overrides(
            load_scenario("crowd"), seed=spec.seed, robots=spec.robots, humans=spec.humans,
            duration=spec.duration, dynamics="unicycle",
            settings=[parse_setting("controller.alpha=0.1"),
                      parse_setting("controller.predictor=static")])
        assert make_scenario(spec) == by_hand
        assert by_hand.controller.predictor == "static"


def test_an_experiment_refuses_a_setting_it_sets_itself(tmp_path):
    r = launch("experiment", "maze", "--set", "robots.count=3", "--out", tmp_path / "e",
               timeout=60)
    assert r.returncode == 2 and "--set robots.count" in r.stderr and "--robots" in r.stderr
    assert not (tmp_path / "e").exists()
