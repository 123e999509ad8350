"""`launch.py experiment` and `launch.py plot` (issue 4): small experiments, real runs.

One small in-process experiment of every set (2 seeds, 3 robots, 1.5 s) is shared by most tests;
one tiny set-A experiment runs on the distributed runtime and must reproduce it.
"""

from __future__ import annotations

import csv
import json
import shlex
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hmpcc.contract.scenario import load_scenario
from hmpcc_launch.batch.runner import RunOutcome
from hmpcc_launch.experiments import catalog, driver, planning
from hmpcc_launch.plots import canvas
from hmpcc_launch.plots.figures import plot_run

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = str(ROOT / "launch.py")
REQUIRED = (
    "set",
    "controller",
    "robots",
    "humans",
    "runs",
    "success_rate",
    "safe_rate",
    "E_mean",
    "E_std",
    "H_mean",
    "H_std",
)
RUNS, DURATION, ROBOTS = 2, 1.5, 3  # the small experiment


def launch(*args, timeout=240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, LAUNCH, *map(str, args)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=timeout,
    )


def read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def summaries(folder: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(folder.glob("seed*/summary.json"))]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiment") / "all"
    r = launch(
        "experiment",
        "all",
        "--runs",
        RUNS,
        "--duration",
        DURATION,
        "--robots",
        ROBOTS,
        "--inprocess",
        "--jobs",
        2,
        "--out",
        out,
    )
    assert r.returncode == 0, r.stderr
    return out, r


def test_plan_of_the_paper_sets():
    specs = planning.plan_runs("all", 10)
    by_set = {name: [s for s in specs if s.set == name] for name in catalog.SETS}
    assert len(by_set["convex"]) == 2 * 10  # 6 robots, 2 controllers
    assert len(by_set["maze"]) == 4 * 2 * 10  # 4, 6, 8, 10 robots
    assert len(by_set["crowd"]) == 3 * 3 * 10  # 3, 6, 9 humans, 3 controllers
    assert {s.robots for s in by_set["maze"]} == {4, 6, 8, 10}
    assert {s.humans for s in by_set["crowd"]} == {3, 6, 9}
    assert {s.duration for s in by_set["convex"]} == {10.0}
    assert {s.duration for s in by_set["crowd"]} == {15.0}
    assert [s.path.as_posix() for s in specs if s.record_plans] == ["crowd/h3/hmpcc/seed00"]
    assert len({s.path for s in specs}) == len(specs)  # one folder per run
    with pytest.raises(ValueError, match="unknown experiment 'maize'"):
        planning.plan_runs("maize", 2)


def test_small_experiment_writes_every_output(small):
    out, r = small
    for name in ("results.csv", "results.md", "runs.csv"):
        assert (out / name).stat().st_size > 100
    assert "set C (crowd): runs 18/18" in r.stderr  # the progress display
    manifest = read_rows(out / "runs.csv")
    assert len(manifest) == 4 + 4 + 18
    assert {m["status"] for m in manifest} == {"ok"}


def test_results_are_consistent_with_the_run_folders(small):
    out, _ = small
    rows = read_rows(out / "results.csv")
    assert set(REQUIRED) <= set(rows[0])
    assert [(r["set"], r["config"], r["controller"]) for r in rows[:4]] == [
        ("convex", "n3", "hmpcc"),
        ("convex", "n3", "baseline"),
        ("maze", "n3", "hmpcc"),
        ("maze", "n3", "baseline"),
    ]
    assert len(rows) == 2 + 2 + 9
    for r in rows:
        folder = out / r["set"] / r["config"] / r["controller"]
        sums = summaries(folder)
        assert int(r["runs"]) == len(sums) == RUNS
        assert int(r["robots"]) == ROBOTS and int(r["failed"]) == 0
        for k in ("success_rate", "safe_rate"):
            assert 0.0 <= float(r[k]) <= 1.0
        assert float(r["safe_rate"]) <= float(r["success_rate"])  # safe implies success
        E = np.array([s["final"]["E"] for s in sums])
        H = np.array([s["final"]["H"] for s in sums])
        assert 0.0 <= float(r["E_mean"]) <= 1.0 and float(r["H_mean"]) <= 0.0
        assert float(r["E_std"]) >= 0.0 and float(r["H_std"]) >= 0.0
        assert float(r["E_mean"]) == pytest.approx(E.mean(), rel=1e-12)
        assert float(r["H_std"]) == pytest.approx(np.std(H, ddof=1), rel=1e-12, abs=1e-15)
        assert float(r["success_rate"]) == pytest.approx(np.mean([s["success"] for s in sums]))
        assert {s["steps"] for s in sums} == {15}
        assert {s["controller"] for s in sums} == {catalog.CONTROLLERS[r["controller"]][0]}


def test_controllers_share_map_and_starts(small):
    out, _ = small
    base = out / "crowd" / "h6"
    s = {
        c: load_scenario(base / c / "seed01" / "scenario.toml")
        for c in ("hmpcc", "baseline", "hmpcc-static")
    }
    for c in ("baseline", "hmpcc-static"):
        assert s[c].density == s["hmpcc"].density
        assert s[c].robots.initial == s["hmpcc"].robots.initial
        assert s[c].humans.initial == s["hmpcc"].humans.initial
    assert s["baseline"].controller.kind == "baseline"
    assert s["hmpcc"].controller.predictor == "kalman"  # the crowd scenario's tracker
    assert s["hmpcc-static"].controller == replace(s["hmpcc"].controller, predictor="static")
    assert s["hmpcc"].controller.alpha == 0.1 and s["hmpcc"].humans.count == 6
    other_seed = load_scenario(base / "hmpcc" / "seed00" / "scenario.toml")
    assert other_seed.robots.initial != s["hmpcc"].robots.initial
    assert (
        load_scenario(out / "convex/n3/hmpcc/seed00/scenario.toml").robots.dynamics
        == "double_integrator"
    )
    plans = sorted(p.relative_to(out).as_posix() for p in out.rglob("plans.csv"))
    assert plans == ["crowd/h3/hmpcc/seed00/plans.csv"]


def test_recorded_command_reruns_a_run_alone(small, tmp_path):
    out, _ = small
    meta = json.loads((out / "maze/n3/hmpcc/seed01/experiment.json").read_text())
    assert meta["status"] == "ok" and meta["attempts"] == 1
    argv = shlex.split(meta["command"])
    assert argv[:3] == ["python", "launch.py", "run"]
    argv[argv.index("--out") + 1] = str(tmp_path / "again")
    r = launch(*argv[2:], "--json")
    assert r.returncode == 0, r.stderr
    again = json.loads((tmp_path / "again" / "summary.json").read_text())
    first = json.loads((out / "maze/n3/hmpcc/seed01/summary.json").read_text())
    assert again["final"]["H"] == pytest.approx(first["final"]["H"], abs=1e-12)
    assert again["final"]["E"] == pytest.approx(first["final"]["E"], abs=1e-12)


def test_results_md_has_the_tables(small):
    out, _ = small
    md = (out / "results.md").read_text()
    assert "| set | controller | robots | humans | runs |" in md
    for section in ("## Set A", "## Set B", "## Set C", "Table I", "## Wall time"):
        assert section in md
    for paper in ("0.952", "0.942", "0.875", "-1.110", "-1.613", "-1.993", "60 %", "80 %"):
        assert paper in md
    assert "0.718" in md  # the authors' code measured here
    assert md.count("| C h") == 9


def _check_png(path: Path, kind: str) -> None:
    import matplotlib.image as mpimg

    assert path.stat().st_size > 5000, path
    img = mpimg.imread(path)
    w, h = canvas.FIGSIZE[kind]
    assert img.shape == (round(h * canvas.DPI), round(w * canvas.DPI), 4), path
    assert float(np.ptp(img[..., :3])) > 0.5  # not a blank canvas


def test_experiment_figures(small):
    out, _ = small
    figs = out / "figures"
    expect = {
        "fig2_convex_convergence_n3.png": "convergence",
        "fig3_maze_trajectories.png": "pair",
        "fig4_maze_vs_robots.png": "vs_robots",
        "fig5_crowd_snapshots.png": "snapshots",
        "crowd_convergence_h6.png": "convergence",
    }
    for name, kind in expect.items():
        _check_png(figs / name, kind)


def test_plot_a_run_folder(small, tmp_path):
    from PIL import Image

    out, _ = small
    run = out / "crowd/h3/hmpcc/seed00"
    r = launch("plot", run, "--out", tmp_path / "f", "--gif")
    assert r.returncode == 0, r.stderr
    for name, kind in (
        ("trajectories.png", "trajectories"),
        ("metrics.png", "metrics"),
        ("snapshots.png", "snapshots"),
    ):
        _check_png(tmp_path / "f" / name, kind)
    with Image.open(tmp_path / "f" / "run.gif") as gif:
        assert gif.n_frames == 16  # steps 0..15
        assert gif.size == (1280, 720)  # slide size (the view's animation, with its legend)
    paths = plot_run(out / "convex/n3/baseline/seed00")  # no plans: no snapshots
    made = sorted(p.name for p in (out / "convex/n3/baseline/seed00/figures").iterdir())
    assert made == sorted(p.name for p in paths) == ["metrics.png", "trajectories.png"]
    r = launch("plot", tmp_path)
    assert r.returncode == 2 and "not a run folder" in r.stderr


def test_unknown_experiment_is_refused(tmp_path):
    r = launch("experiment", "nosuch", "--out", tmp_path / "x")
    assert r.returncode == 2
    assert "unknown experiment 'nosuch'" in r.stderr and "convex, maze, crowd, all" in r.stderr
    assert not (tmp_path / "x").exists()
    r = launch("experiment", "maze", "--robots", "0")
    assert r.returncode == 2 and "--robots" in r.stderr


def test_distributed_experiment_reproduces_inprocess(small, tmp_path):
    out, _ = small
    dist = tmp_path / "dist"
    r = launch(
        "experiment",
        "convex",
        "--runs",
        1,
        "--duration",
        DURATION,
        "--robots",
        ROBOTS,
        "--jobs",
        2,
        "--out",
        dist,
        "--no-figures",
    )
    assert r.returncode == 0, r.stderr
    metas = [json.loads(p.read_text()) for p in sorted(dist.rglob("experiment.json"))]
    assert [(m["controller"], m["mode"], m["status"]) for m in metas] == [
        ("baseline", "distributed", "ok"),
        ("hmpcc", "distributed", "ok"),
    ]
    assert len({m["run_id"] for m in metas}) == 2
    rows = read_rows(dist / "results.csv")
    assert [int(r["runs"]) for r in rows] == [1, 1]
    for ctrl in ("hmpcc", "baseline"):
        a = np.loadtxt(
            dist / f"convex/n3/{ctrl}/seed00/metrics.csv", delimiter=",", skiprows=1, usecols=(2, 3)
        )
        b = np.loadtxt(
            out / f"convex/n3/{ctrl}/seed00/metrics.csv", delimiter=",", skiprows=1, usecols=(2, 3)
        )
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)  # lockstep = in-process


def test_a_run_that_fails_twice_is_reported_not_counted(tmp_path, monkeypatch):
    real = driver.run_task

    def worker(task):
        if "baseline/seed01" in task.run_dir:
            return RunOutcome(False, 1, "boom", 0.0)
        return real(replace(task, inprocess=True))  # threads, in-process: quick

    monkeypatch.setattr(driver, "run_task", worker)
    result = driver.run_experiment(
        "convex", tmp_path, runs=2, duration=0.5, robots=(2,), jobs=2, figures=False, progress=False
    )
    assert result.code == 1 and [f["seed"] for f in result.failed] == [1]
    rows = {r["controller"]: r for r in read_rows(tmp_path / "results.csv")}
    assert (rows["baseline"]["runs"], rows["baseline"]["failed"]) == ("1", "1")
    assert (rows["hmpcc"]["runs"], rows["hmpcc"]["failed"]) == ("2", "0")
    meta = json.loads((tmp_path / "convex/n2/baseline/seed01/experiment.json").read_text())
    assert (meta["status"], meta["attempts"], meta["message"]) == ("failed", 2, "boom")
    md = (tmp_path / "results.md").read_text()
    assert "Failed runs" in md and "baseline/seed01" in md


def test_resume_keeps_finished_runs_of_the_same_scenario(tmp_path, monkeypatch):
    real, calls = driver.run_task, []

    def worker(task):
        calls.append(task.run_dir)
        return real(replace(task, inprocess=True))

    monkeypatch.setattr(driver, "run_task", worker)
    kw = dict(runs=1, robots=(2,), jobs=2, figures=False, progress=False)
    assert driver.run_experiment("convex", tmp_path, duration=0.5, **kw).code == 0
    assert len(calls) == 2
    first = (tmp_path / "results.csv").read_text()
    wall = json.loads((tmp_path / "timing.json").read_text())["convex"]["wall_s"]
    assert driver.run_experiment("convex", tmp_path, duration=0.5, resume=True, **kw).code == 0
    assert len(calls) == 2  # nothing re-run
    assert (tmp_path / "results.csv").read_text() == first
    assert json.loads((tmp_path / "timing.json").read_text())["convex"]["wall_s"] >= wall
    assert driver.run_experiment("convex", tmp_path, duration=0.7, resume=True, **kw).code == 0
    assert len(calls) == 4  # another scenario: run again
    assert {s["steps"] for s in summaries(tmp_path / "convex/n2/hmpcc")} == {7}
