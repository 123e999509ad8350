"""A user's own controller and predictor (``package.module:Name``) in every mode: one process
per robot, in process, and in an experiment beside the built-ins; bad names fail early and
clearly (docs/api.md, docs/design.md §8)."""

from __future__ import annotations

import csv
import json
import sys
import textwrap

import numpy as np
import pytest

from agents.controller import make_controller
from hmpcc.contract.scenario import (
    PluginError,
    ScenarioError,
    load_scenario,
    parse_setting,
    with_overrides,
)
from hmpcc_launch.inprocess import run_inprocess
from tests.distributed_util import (
    endpoint,
    free_port,
    launch,
    robot_pids,
    wait_until,
    world_pids,
)
from world.sim import Simulation

LLOYD = "examples.lloyd:LloydController"
STILL = "examples.still:StillPredictor"


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_the_readme_line_runs_the_lloyd_controller_distributed_on_convex(tmp_path):
    """`python launch.py run convex --controller examples.lloyd:LloydController`, from the
    repository root, one process per robot (the flags after it only keep the test apart from
    other runs); the same states byte for byte as in process."""
    run_id, port = "plugin-lloyd", free_port()
    out, ref = tmp_path / "distributed", tmp_path / "inprocess"
    r = launch("run", "convex", "--controller", LLOYD, "--robots", 3, "--duration", 1.0,
               "--run-id", run_id, "--listen", endpoint(port), "--out", out, "--quiet",
               timeout=240)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == LLOYD and summary["mode"] == "lockstep"
    assert summary["steps"] == 10 and summary["robots"] == 3 and summary["success"]
    assert summary["solver"]["missed_commands"] == 0
    assert set(summary["solver"]["per_robot"]) == {"0", "1", "2"}
    metrics = _rows(out / "metrics.csv")
    assert float(metrics[-1]["E"]) > float(metrics[0]["E"]) + 0.05  # it covers
    assert f'kind = "{LLOYD}"' in (out / "scenario.toml").read_text()
    r = launch("run", out / "scenario.toml", "--inprocess", "--out", ref, "--quiet")
    assert r.returncode == 0, r.stderr
    assert (ref / "states.csv").read_bytes() == (out / "states.csv").read_bytes()
    assert wait_until(lambda: not robot_pids(run_id) and not world_pids(run_id), 10)


def _crowd(**kw):
    return with_overrides(load_scenario("crowd"), seed=1, robots=2, humans=2, duration=1.0, **kw)


def test_a_users_predictor_is_what_hmpcc_plans_with_in_both_modes(tmp_path):
    """`--set controller.predictor=examples.still:StillPredictor`: the predictions recorded are
    the plug-in's (every walker held where it was sensed), and the distributed run equals the
    in-process one."""
    run_id, port = "plugin-still", free_port()
    out, ref = tmp_path / "distributed", tmp_path / "inprocess"
    r = launch("run", "crowd", "--seed", 1, "--robots", 2, "--humans", 2, "--duration", 1.0,
               "--set", f"controller.predictor={STILL}", "--record-plans", "--run-id", run_id,
               "--listen", endpoint(port), "--out", out, "--quiet", timeout=240)
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "summary.json").read_text())["success"]
    run_inprocess(load_scenario(out / "scenario.toml"), ref, record_plans=True, progress=False)
    assert (ref / "states.csv").read_bytes() == (out / "states.csv").read_bytes()
    assert (ref / "predictions.csv").read_bytes() == (out / "predictions.csv").read_bytes()
    predictions = _rows(out / "predictions.csv")
    assert predictions, "the robots saw no human: choose another seed"
    humans = {(int(s["step"]), int(s["id"])): (float(s["x"]), float(s["y"]))
              for s in _rows(out / "states.csv") if s["kind"] == "human"}
    for p in predictions:  # each mean is where the human stood at that step, for every j
        x, y = humans[(int(p["step"]), int(p["human"]))]
        assert abs(float(p["x"]) - x) < 1e-12 and abs(float(p["y"]) - y) < 1e-12
    # and it is not the built-in constant-velocity prediction
    builtin = tmp_path / "builtin"
    run_inprocess(_crowd(), builtin, record_plans=True, progress=False)
    assert (builtin / "predictions.csv").read_bytes() != (out / "predictions.csv").read_bytes()


def test_an_experiment_gives_a_users_controller_its_own_rows(tmp_path):
    out = tmp_path / "exp"
    r = launch("experiment", "convex", "--controllers", f"hmpcc,{LLOYD}", "--runs", 1,
               "--robots", 2, "--duration", 0.5, "--set", "controller.horizon=6", "--inprocess",
               "--no-figures", "--quiet", "--out", out, timeout=600)
    assert r.returncode == 0, r.stderr
    rows = {row["controller"]: row for row in _rows(out / "results.csv")}
    assert set(rows) == {"hmpcc", LLOYD}
    for row in rows.values():
        assert (row["runs"], row["failed"], row["robots"]) == ("1", "0", "2")
        assert row["E_std"] == "" and row["H_std"] == ""  # undefined for one run
    folder = out / "convex" / "n2" / LLOYD.replace(":", "-") / "seed00"
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["controller"] == LLOYD
    assert "horizon = 6" in (folder / "scenario.toml").read_text()
    md = (out / "results.md").read_text()
    assert f"| {LLOYD} |" in md and "±" not in md.split("## Set A")[1].split("## Wall")[0]
    assert f"--controllers hmpcc,{LLOYD} --set controller.horizon=6" in md


@pytest.mark.parametrize("args, key", [
    (["--controller", "nowhere.at_all:Thing"], "controller.kind"),
    (["--controller", "examples.lloyd:NoSuchClass"], "controller.kind"),
    (["--controller", "pid"], "controller.kind"),
    (["--set", "controller.predictor=nowhere:Thing"], "controller.predictor"),
    (["--set", "controller.kind=examples.lloyd:GAIN"], "controller.kind"),  # not callable
])
def test_a_bad_name_fails_before_anything_starts_naming_the_key(tmp_path, args, key):
    out = tmp_path / "never"
    r = launch("run", "convex", *args, "--out", out, "--listen", endpoint(free_port()),
               timeout=60)
    assert r.returncode == 2
    assert f"{key}:" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_an_experiment_with_a_bad_name_writes_nothing(tmp_path):
    out = tmp_path / "exp"
    for controllers, key in (("hmpcc,nowhere:Thing", "controller.kind"),
                             ("hmpcc,lloyd", "--controllers")):
        r = launch("experiment", "convex", "--controllers", controllers, "--runs", 1,
                   "--out", out, timeout=60)
        assert r.returncode == 2, r.stderr
        assert key in r.stderr and "Traceback" not in r.stderr
        assert not out.exists()


def _module(tmp_path, monkeypatch, source: str) -> None:
    (tmp_path / "user_plugin.py").write_text(textwrap.dedent(source))
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("user_plugin", None)


def test_what_a_plugin_builds_is_checked(tmp_path, monkeypatch):
    _module(tmp_path, monkeypatch, """
        def no_step(robot, spec):
            return object()

        class BadShapes:
            def __init__(self, controller, dt):
                pass
            def observe(self, step, ids, positions):
                pass
            def predict(self, ids):
                return [[0.0, 0.0]] * len(ids), []
    """)
    sim = Simulation(_crowd(controller="user_plugin:no_step"))
    with pytest.raises(PluginError, match=r"controller\.kind: .*no step\(view\)"):
        make_controller(0, sim.spec())
    sim = Simulation(_crowd(settings=[parse_setting("controller.predictor=user_plugin:BadShapes")]))
    for rid in range(2):
        sim.add_robot(rid, sim.slot_state(rid))
    controllers = [make_controller(rid, sim.spec()) for rid in range(2)]
    with pytest.raises(PluginError, match=r"controller\.predictor: predict\(ids\) gave means"):
        for _ in range(10):  # until a robot senses a human
            for rid, c in enumerate(controllers):
                c.step(sim.sense(rid))
            sim.advance({rid: np.zeros(2) for rid in range(2)})


def test_a_reference_is_checked_for_its_spelling_in_the_scenario():
    for bad in ("examples.lloyd", "examples.lloyd:", ":Name", "a b:C", "1x:Y"):
        with pytest.raises(ScenarioError, match=r"controller\.kind: must be one of"):
            _crowd(controller=bad)
    assert _crowd(controller=LLOYD).controller.kind == LLOYD
