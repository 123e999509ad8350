"""The scenario's stated limits (hmpcc.contract.scenario.limits, docs/design.md §8): every value
that could hang a run, overflow or exhaust memory is refused at loading, naming the key and
the file; so are files that are not UTF-8, too big, or nested too deeply."""

from __future__ import annotations

import math
import os

import pytest
import tomli_w

from hmpcc.contract.scenario import ScenarioError, load_scenario, resolve
from hmpcc.contract.scenario import limits as L

from .test_scenario import _base, _set


def _circle(n: int, r: float = 5.0):
    return [[5 + r * math.cos(2 * math.pi * k / n), 5 + r * math.sin(2 * math.pi * k / n)]
            for k in range(n)]


BEYOND = [
    # (dotted key, value, the key the message names) -- each just past its bound
    ("dt", 1e-300, "dt"),  # measured: ran for ever
    ("dt", L.MAX_DT * 1.5, "dt"),
    ("duration", 0.1 * (L.MAX_STEPS + 10), "duration"),
    ("robots.sensing_range", 1e308, "robots.sensing_range"),  # measured: OverflowError
    ("controller.horizon", 10**6, "controller.horizon"),  # measured: MemoryError after 23 s
    ("controller.horizon", L.MAX_HORIZON + 1, "controller.horizon"),
    ("environment.boundary", _circle(L.MAX_VERTICES + 1), "environment.boundary"),
    ("robots.count", L.MAX_ROBOTS + 1, "robots.count"),
    ("robots.count", 10**9, "robots.count"),
    ("humans.count", L.MAX_HUMANS + 1, "humans.count"),
    ("seed", 2**64, "seed"),
    ("name", "n" * (L.MAX_NAME + 1), "name"),
    ("robots.radius", 1e300, "robots.radius"),
    ("humans.speed", 1e9, "humans.speed"),
    ("robots.u_max", [1e308, 1.5], "robots.u_max"),
    ("controller.slack_weight", 1e300, "controller.slack_weight"),
    ("controller.sqp_iterations", 10**6, "controller.sqp_iterations"),
    ("controller.history", 10**7, "controller.history"),
    ("controller.max_humans", 10**5, "controller.max_humans"),
    ("controller.late_ticks", 2**70, "controller.late_ticks"),
    ("density.random_components", 10**6, "density.random_components"),
    ("density.components.0.weight", 1e300, "density.components[0].weight"),
    ("density.components.0.cov", [[1e300, 0], [0, 1e300]], "density.components[0].cov"),
    ("density.components.0.mean", [1e200, 1], "density.components[0].mean"),
    ("environment.circles.0.radius", 1e300, "environment.circles[0].radius"),
    ("runtime", {"missed_steps": 0}, "runtime.missed_steps"),
    ("runtime", {"missed_steps": L.MAX_TICKS + 1}, "runtime.missed_steps"),
]


@pytest.mark.parametrize(("dotted", "value", "key"), BEYOND,
                         ids=[f"{k}={str(v)[:20]}" for k, v, _ in BEYOND])
def test_a_value_beyond_its_bound_is_refused_naming_key_and_file(tmp_path, dotted, value, key):
    path = tmp_path / "big.toml"
    path.write_text(tomli_w.dumps(_set(_base(), dotted, value)))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert "big.toml" in msg and f"{key}:" in msg, msg


def test_the_bounds_are_not_in_the_way_of_real_scenarios(tmp_path):
    d = _set(_base(), "environment.boundary", _circle(L.MAX_VERTICES))
    d = _set(d, "robots.initial", [[5, 5], [6, 5], [5, 6]])
    d = _set(d, "environment", {**d["environment"], "obstacles": [], "circles": []})
    d["controller"]["horizon"] = L.MAX_HORIZON
    d["runtime"] = {"missed_steps": 5}
    path = tmp_path / "edge.toml"
    path.write_text(tomli_w.dumps(d))
    s = resolve(load_scenario(path))
    assert len(s.environment.boundary) == L.MAX_VERTICES and s.runtime.missed_steps == 5
    assert resolve(load_scenario("crowd")).runtime.missed_steps == 3  # the default


def test_a_file_that_is_not_utf8_is_refused_cleanly(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('name = "café"\n'.encode("latin-1"))
    with pytest.raises(ScenarioError, match=r"latin1\.toml: not UTF-8 text \(byte 11"):
        load_scenario(path)


def test_an_oversized_or_deeply_nested_or_special_file_is_refused(tmp_path):
    big = tmp_path / "big.toml"
    big.write_bytes(b"# " + b"x" * L.MAX_FILE_BYTES + b"\n")
    with pytest.raises(ScenarioError, match=r"big\.toml: \d+ bytes, more than the stated limit"):
        load_scenario(big)
    deep = tmp_path / "deep.toml"
    deep.write_text("name = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(ScenarioError, match=r"deep\.toml: invalid TOML"):
        load_scenario(deep)
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario(tmp_path)
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)  # reading it would never end
    with pytest.raises(ScenarioError, match=r"fifo\.toml: not a regular file"):
        load_scenario(fifo)
