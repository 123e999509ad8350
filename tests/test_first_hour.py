"""A researcher's first hour, from outside: the `hmpcc` command run as a subprocess in a
temporary directory (relative paths, a controller module of the user's there), a controller that
raises, the live tools with relative keys, and the API example on every built-in scenario.

The command is this worktree's: ``python -m hmpcc_launch.cli`` with the repository on
PYTHONPATH and the temporary directory as the working directory, as the installed ``hmpcc``
console command runs it (it is ``hmpcc_launch.cli:main``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from hmpcc.contract.protocol import keys
from hmpcc.contract.scenario import builtin_names, dump_scenario, load_scenario, with_overrides
from tests.distributed_util import endpoint, free_port, listening, wait_for_step, wait_until

ROOT = Path(__file__).resolve().parents[1]

# a user's package next to them: a controller that raises at robot 1's step 2, one that halves
# the Lloyd speed, one that handles single integrators only, one whose constructor raises
USER_MODULES = {
    "mylab/__init__.py": "",
    "mylab/ctrl.py": """
        import dataclasses

        from examples.lloyd import LloydController


        class Boom(LloydController):
            def step(self, view):
                if view.robot == 1 and view.step >= 2:
                    raise ValueError("boom on purpose")
                return super().step(view)


        class HalfSpeed(LloydController):
            def step(self, view):
                cmd = super().step(view)
                return dataclasses.replace(cmd, u=0.5 * cmd.u)


        class OnlySingle(LloydController):
            dynamics = ("single_integrator",)


        class BadInit(LloydController):
            def __init__(self, robot, spec):
                raise RuntimeError("no init for you")
        """,
}


def hmpcc(cwd: Path, *args, timeout: float = 180, **kw) -> subprocess.CompletedProcess:
    """The command line run from `cwd` (not the repository)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "hmpcc_launch.cli", *map(str, args)],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout,
                          **kw)


def hmpcc_bg(cwd: Path, *args) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "hmpcc_launch.cli", *map(str, args)],
                            cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


@pytest.fixture
def user_dir(tmp_path) -> Path:
    """A working directory outside the repository with the user's package and a scenario."""
    for name, text in USER_MODULES.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(textwrap.dedent(text))
    s = with_overrides(load_scenario("convex"), robots=2, duration=0.6)
    dump_scenario(s, tmp_path / "mine.toml")
    return tmp_path


def distributed(run_id: str) -> list[str]:
    return ["--listen", endpoint(free_port()), "--run-id", run_id, "--quiet"]


def summary_of(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


# -- any directory, relative paths, the user's module ------------------------------------------


def test_a_distributed_run_from_another_directory_takes_relative_paths_and_the_users_module(
        user_dir):
    r = hmpcc(user_dir, "run", "mine.toml", "--out", "runs/rel", "--controller",
              "mylab.ctrl:HalfSpeed", *distributed("fh-rel"))
    assert r.returncode == 0, r.stderr
    summary = summary_of(user_dir / "runs/rel")  # where the user asked, not in the repository
    assert summary["controller"] == "mylab.ctrl:HalfSpeed" and summary["success"] is True
    assert summary["steps"] == 6 and summary["complete"] is True
    assert summary["startup_s"] > 0.0  # the processes' start-up, said apart from wall_s
    assert "more for the processes to start and end" in r.stdout
    assert not (ROOT / "runs/rel").exists()


def test_an_experiment_with_the_users_controller_runs_distributed(user_dir):
    """A run id is made from the controller name (its ':' is not allowed in one)."""
    r = hmpcc(user_dir, "experiment", "convex", "--runs", "1", "--robots", "2", "--duration",
              "0.3", "--controllers", "mylab.ctrl:HalfSpeed", "--jobs", "1", "--no-figures",
              "--quiet", "--out", "exp", timeout=300)
    assert r.returncode == 0, r.stderr
    rows = (user_dir / "exp/results.csv").read_text().splitlines()
    assert len(rows) == 2 and ",mylab.ctrl:HalfSpeed," in rows[1]


def test_safe_run_ids_are_valid_and_distinct():
    from hmpcc_launch.children import safe_run_id

    texts = ["default", "exp-1-2-convex-A-mylab.ctrl:HalfSpeed-0", "a:b", "a-b", "x" * 80,
             "x" * 80 + "y"]
    ids = [safe_run_id(t) for t in texts]
    for i in ids:
        keys(i)  # raises for an invalid run id
    assert ids[0] == "default" and ids[3] == "a-b"
    assert len(set(ids)) == len(ids)
    assert max(map(len, ids)) == 64


# -- a controller that raises -------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_raising_controller_fails_a_distributed_run_and_says_why(user_dir, mode):
    extra = ["--realtime"] if mode == "realtime" else []
    r = hmpcc(user_dir, "run", "mine.toml", "--out", "boom", "--controller", "mylab.ctrl:Boom",
              *extra, *distributed(f"fh-boom-{mode}"))
    assert r.returncode == 1, r.stderr
    assert "error: robot 1's controller raised at step" in r.stderr
    assert "ValueError: boom on purpose" in r.stderr
    summary = summary_of(user_dir / "boom")
    assert summary["success"] is False
    errors = [f for f in summary["failures"] if f["kind"] == "controller_error"]
    assert [e["robot"] for e in errors] == [1]
    assert errors[0]["error"] == "ValueError: boom on purpose"
    assert summary["solver"]["controller_errors"] >= 1
    assert summary["steps"] < 6  # it ended after the failed step, not at the duration
    assert "controller errors" in r.stdout  # in the printed summary too
    if mode == "lockstep":  # the same steps as in process, byte for byte
        assert errors[0]["step"] == 2 and summary["steps"] == 3
        q = hmpcc(user_dir, "run", "mine.toml", "--out", "boom-in", "--controller",
                  "mylab.ctrl:Boom", "--inprocess", "--quiet")
        assert q.returncode == 1 and "ValueError: boom on purpose" in q.stderr
        assert summary_of(user_dir / "boom-in")["failures"] == summary["failures"]
        assert (user_dir / "boom-in/states.csv").read_bytes() == \
            (user_dir / "boom/states.csv").read_bytes()
        pytest.importorskip("mcap")
        from hmpcc_launch.view.mcap_io import write_run_mcap

        assert write_run_mcap(user_dir / "boom").stat().st_size > 0  # the folder still replays


def test_keep_going_runs_on_with_the_stop_input_and_still_fails_the_run(user_dir):
    r = hmpcc(user_dir, "run", "mine.toml", "--out", "on", "--controller", "mylab.ctrl:Boom",
              "--keep-going", *distributed("fh-keep"))
    assert r.returncode == 0, r.stderr
    summary = summary_of(user_dir / "on")
    assert summary["steps"] == 6 and summary["success"] is False
    assert summary["solver"]["controller_errors"] == 4  # robot 1 at steps 2..5
    assert [f["step"] for f in summary["failures"] if f["kind"] == "controller_error"] == [2]


def test_a_controller_that_cannot_be_built_stops_a_distributed_run_before_step_0(user_dir):
    """Not started again and again while step 0 waits for the team (120 s by default)."""
    r = hmpcc(user_dir, "run", "mine.toml", "--out", "bad", "--controller",
              "mylab.ctrl:BadInit", *distributed("fh-badinit"))
    assert r.returncode == 1
    assert "could not be built: RuntimeError: no init for you" in r.stderr
    assert "a robot process could not build its controller" in r.stderr
    assert "not every robot joined in time" not in r.stderr
    assert not (user_dir / "bad").exists()  # nothing ran


def test_a_controller_for_other_dynamics_is_refused_before_anything_starts(user_dir):
    r = hmpcc(user_dir, "run", "default", "--controller", "mylab.ctrl:OnlySingle",
              "--duration", "0.2", "--out", "no", "--quiet")
    assert r.returncode == 2
    assert "handles single_integrator robots only" in r.stderr
    assert "robots.dynamics is 'unicycle'" in r.stderr
    assert not (user_dir / "no").exists()


# -- the live tools -----------------------------------------------------------------------------


def test_echo_hz_and_keys_take_keys_relative_to_a_live_run(tmp_path):
    port, run_id = free_port(), "fh-live"
    tools = ["--connect", endpoint(port), "--run-id", run_id]
    run = hmpcc_bg(tmp_path, "run", "convex", "--robots", "2", "--duration", "30", "--realtime",
                   "--out", "live", "--quiet", "--listen", endpoint(port), "--run-id", run_id)
    try:
        assert wait_until(lambda: listening(port), 60)
        assert wait_for_step(port, run_id, 3, 60)
        r = hmpcc(tmp_path, "echo", "world/metrics", "--count", "1", *tools, timeout=60)
        assert r.returncode == 0, r.stderr
        assert r.stdout.startswith(f"hmpcc/{run_id}/world/metrics metrics {{")
        r = hmpcc(tmp_path, "echo", "robot/0/**", "--count", "2", *tools, timeout=60)
        assert r.returncode == 0 and len(r.stdout.splitlines()) == 2
        assert all(f"hmpcc/{run_id}/robot/0/" in line for line in r.stdout.splitlines())
        r = hmpcc(tmp_path, "echo", f"hmpcc/{run_id}/world/state", "--count", "1", *tools)
        assert r.returncode == 0 and " state {" in r.stdout  # a full key still works
        r = hmpcc(tmp_path, "echo", "world/metric", *tools, timeout=60)
        assert r.returncode != 0 and "matches no key of a run" in r.stderr
        r = hmpcc(tmp_path, "echo", "robot/9/cmd", *tools, timeout=60)
        assert r.returncode == 1 and "nothing on" in r.stderr
        r = hmpcc(tmp_path, "hz", "robot/*/cmd", "--windows", "1", *tools, timeout=60)
        assert r.returncode == 0 and f"hmpcc/{run_id}/robot/1/cmd:" in r.stdout
        r = hmpcc(tmp_path, "keys", *tools, timeout=60)
        assert r.returncode == 0, r.stderr
        rows = {line.split()[0]: line for line in r.stdout.splitlines()[1:]}
        for key, kind in (("world/state", "[WorldState]"), ("world/metrics", "[Metrics]"),
                          ("robot/0/cmd", "[Command]"), ("robot/1/sense", "[SensedView]"),
                          ("world/map", "[RobotSpec]"), ("alive/world", "[liveliness token]")):
            assert kind in rows[key], r.stdout
        hz_world = float(rows["world/state"].split("]")[1].split()[0])
        assert 5.0 < hz_world < 15.0  # real time at dt = 0.1 s
        assert hmpcc(tmp_path, "stop", *tools, timeout=90).returncode == 0
        run.wait(90)
    finally:
        if run.poll() is None:
            run.terminate()
            run.wait(60)


def test_a_tool_with_no_run_says_so_without_rust_paths(tmp_path):
    r = hmpcc(tmp_path, "list", "--connect", endpoint(free_port()), timeout=60)
    assert r.returncode == 1
    assert "nothing answers at tcp/127.0.0.1:" in r.stderr and ".rs:" not in r.stderr


def test_version(tmp_path):
    r = hmpcc(tmp_path, "--version")
    assert r.returncode == 0 and r.stdout.startswith("hmpcc ") and "eclipse-zenoh" in r.stdout


# -- the API example, the figures, MCAP ----------------------------------------------------------


@pytest.mark.parametrize("name", builtin_names())
def test_the_example_controller_runs_on_every_built_in_scenario(name):
    from hmpcc_launch.inprocess import run_inprocess

    s = with_overrides(load_scenario(name), seed=2, robots=2, humans=1, duration=0.5,
                       controller="examples.lloyd:LloydController")
    summary = run_inprocess(s, None, progress=False)
    assert summary["success"] is True and summary["steps"] == 5
    assert summary["solver"]["step_ms_p50"] > 0.0  # it reports its solve time
    assert summary["solver"]["controller_errors"] == 0


def test_two_users_controllers_get_distinct_colours():
    from hmpcc_launch.plots.canvas import CONTROLLER_COLORS, controller_colors

    names = ["hmpcc", "baseline", "mylab.a:A", "mylab.b:B", "hmpcc-static"]
    colors = controller_colors(names)
    assert len(set(colors.values())) == len(names)
    assert colors["hmpcc"] == CONTROLLER_COLORS["hmpcc"]
    assert colors == controller_colors(list(reversed(names)))  # the same in every figure


def test_mcap_log_times_are_wall_clock(tmp_path):
    reader = pytest.importorskip("mcap.reader")
    before = time.time_ns()
    r = hmpcc(tmp_path, "run", "convex", "--robots", "2", "--duration", "0.5", "--inprocess",
              "--mcap", "--out", "m", "--quiet")
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "m/run.mcap", "rb") as f:
        times = [m.log_time for _, _, m in reader.make_reader(f).iter_messages(topics=["/states"])]
    assert len(times) == 6
    assert before - 5e9 < times[0] <= time.time_ns()  # the run's start, not 1970
    assert [b - a for a, b in zip(times, times[1:], strict=False)] == [100_000_000] * 5


def test_the_replay_view_says_plans_were_not_recorded_and_its_legend_fits_the_team(tmp_path):
    """A run without --record-plans: the plans and predictions boxes are off with a note; the
    legend shows every robot of a 12-robot team inside the panel."""
    import re

    from tests.browser_util import Browser, find_chromium

    pytest.importorskip("mcap")
    if find_chromium() is None:
        pytest.skip("no chromium (apt-get install chromium)")
    r = hmpcc(tmp_path, "run", "crowd", "--robots", "12", "--duration", "0.3", "--inprocess",
              "--out", "crowd", "--quiet")
    assert r.returncode == 0, r.stderr
    log = tmp_path / "view.log"
    with open(log, "wb") as f:
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        view = subprocess.Popen([sys.executable, "-m", "hmpcc_launch.cli", "view", "crowd",
                                 "--no-browser", "--port", "0"], cwd=tmp_path, env=env,
                                stdout=f, stderr=subprocess.STDOUT)
    try:
        assert wait_until(lambda: re.search(r"http://127\.0\.0\.1:\d+/", log.read_text()), 60)
        url = re.search(r"http://127\.0\.0\.1:\d+/\S*", log.read_text()).group(0)
        with Browser(1280, 720) as b:
            b.goto(url)
            b.wait_for("window.hmpccView && hmpccView.shown()")
            for box in ("t-plans", "t-preds"):
                assert b.evaluate(f"document.getElementById('{box}').disabled") is True
                assert b.evaluate(f"document.getElementById('{box}').checked") is False
            note = b.evaluate("document.getElementById('not-recorded').textContent")
            assert "plans and predictions not recorded" in note and "--record-plans" in note
            b.wait_for("document.querySelectorAll('#robots > div').length === 12")
            inside = b.evaluate("""(() => {
                const box = document.getElementById('robots').getBoundingClientRect();
                return [...document.querySelectorAll('#robots > div')].map((d) => {
                    const r = d.getBoundingClientRect();
                    return r.left >= box.left - 0.5 && r.right <= box.right + 0.5 && r.width > 30;
                });
            })()""")
            assert inside == [True] * 12
    finally:
        view.terminate()
        view.wait(30)
