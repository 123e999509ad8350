"""Closed loops in one process: safety, the paper's claims in miniature, convergence."""

import csv
import subprocess
import sys

import numpy as np
import pytest

from agents.cell import CellModel
from hmpcc.contract.scenario import load_scenario, resolve, with_overrides
from hmpcc_launch.inprocess import run_inprocess
from world.sim import Simulation

from .conftest import ROOT

WALL_TOLERANCE = 0.01  # [m] OSQP's tolerance plus the linearization of the wall half-planes


def scenario(name, **over):
    return resolve(with_overrides(load_scenario(name), **over))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_maze_hmpcc_keeps_off_the_walls(seed):
    s = scenario("maze", seed=seed, duration=8.0)
    summary = run_inprocess(s, None, progress=False)
    d = summary["min_distances"]["robot_obstacle"]
    assert d >= s.controller.safety_distance - WALL_TOLERANCE, d
    assert summary["success"]
    assert summary["solver"]["fallbacks"] == 0


def test_maze_hmpcc_beats_the_baseline():
    """Final H averaged over seeds: the baseline gets stuck behind the walls."""
    h = {"hmpcc": [], "baseline": []}
    for seed in range(3):
        for ctrl in h:
            s = scenario("maze", seed=seed, controller=ctrl)
            h[ctrl].append(run_inprocess(s, None, progress=False)["final"]["H"])
    assert np.mean(h["hmpcc"]) > np.mean(h["baseline"]), h


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_crowd_hmpcc_has_no_collision(seed):
    s = scenario("crowd", seed=seed, duration=10.0)
    summary = run_inprocess(s, None, progress=False)
    assert summary["success"], summary["failures"]
    assert summary["min_distances"]["robot_human"] > s.robots.radius + s.humans.radius


@pytest.mark.parametrize("dynamics", ["unicycle", "double_integrator", "single_integrator"])
def test_closed_loop_converges_to_cell_centroids(dynamics):
    s = scenario("convex", seed=3, duration=12.0, robots=3, humans=0, dynamics=dynamics)
    sim = Simulation(s)
    for rid in range(s.robots.count):
        sim.add_robot(rid, sim.slot_state(rid))
    cells = CellModel(sim.spec())

    def gaps():
        return np.array([np.hypot(*(cells.compute(sim.sense(r)).centroid - sim.robots[r][:2]))
                         for r in sorted(sim.robots)])

    from agents.controller import make_controller

    ctrls = {r: make_controller(r, sim.spec()) for r in sim.robots}
    start = gaps()
    for _ in range(s.steps):
        sim.advance({r: ctrls[r].step(sim.sense(r)).u for r in sorted(sim.robots)})
    end = gaps()
    if dynamics == "unicycle":
        # A unicycle keeps a small sideways offset: within the 1 s horizon, turning on the spot
        # costs more input (0.1 ω²) than the offset costs coverage — a property of the paper's
        # cost, not of the solver (standing still is the horizon optimum for offsets < ~0.3 m).
        assert np.all(end < 0.35) and end.sum() < 0.5 * start.sum(), (start, end)
    else:
        assert np.all(end < 0.15) or np.all(end < 0.2 * start), (start, end)


def test_same_seed_gives_byte_identical_states(tmp_path):
    s = scenario("crowd", seed=4, duration=2.0, robots=3, humans=3)
    run_inprocess(s, tmp_path / "a", progress=False)
    run_inprocess(s, tmp_path / "b", progress=False)
    a = (tmp_path / "a" / "states.csv").read_bytes()
    assert a == (tmp_path / "b" / "states.csv").read_bytes()
    # and the resolved scenario reproduces the run
    s2 = resolve(load_scenario(tmp_path / "a" / "scenario.toml"))
    assert s2 == s
    run_inprocess(s2, tmp_path / "c", progress=False)
    assert a == (tmp_path / "c" / "states.csv").read_bytes()


def test_cli_run_inprocess_writes_the_contract_files(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, str(ROOT / "launch.py"), "run", "crowd", "--inprocess",
                        "--seed", "1", "--robots", "3", "--humans", "2", "--duration", "1.0",
                        "--out", str(out), "--record-plans", "--quiet"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "final H" in r.stdout
    import json

    summary = json.loads((out / "summary.json").read_text())
    for key in ["controller", "seed", "steps", "success", "safe", "failures", "final",
                "min_distances", "solver"]:
        assert key in summary
    assert summary["steps"] == 10 and summary["seed"] == 1
    assert set(summary["solver"]) >= {"step_ms_p50", "step_ms_p99", "step_ms_max", "fallbacks"}
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == list(range(11))
    with open(out / "states.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["step", "t", "kind", "id", "x", "y", "theta"]
    assert len(rows) == 11 * (3 + 2)
    assert {r["kind"] for r in rows} == {"robot", "human"}
    with open(out / "plans.csv") as f:
        plans = list(csv.DictReader(f))
    assert len(plans) == 10 * 3 * 10  # steps × robots × horizon
    assert (out / "predictions.csv").exists()


@pytest.mark.parametrize("text, key", [
    ("[robots]\ncount = -1\n", "robots.count"),
    ("[robots]\nbogus = 1\n", "robots.bogus"),
    ("[density]\ncomponents = [{weight = 1.0, mean = [1, 1], cov = [[1, 2], [2, 1]]}]\n",
     "density.components"),
])
def test_cli_refuses_bad_scenarios_naming_key_and_file(tmp_path, text, key):
    path = tmp_path / "bad_scenario.toml"
    path.write_text(text)
    r = subprocess.run([sys.executable, str(ROOT / "launch.py"), "run", str(path), "--inprocess",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode != 0
    assert key in r.stderr and "bad_scenario.toml" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


