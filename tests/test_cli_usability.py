"""A command line that never leaves you guessing (issue 11): `stop`, explained numbers, honest
progress, `--world-only` and `add` that say what to do, a port in use, the `hmpcc` command."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from hmpcc.contract.scenario import dump_scenario, load_scenario, with_overrides
from hmpcc_launch.cli import results_line
from tests.distributed_util import (
    LAUNCH,
    ROOT,
    endpoint,
    free_port,
    kill_all,
    launch,
    robot_pids,
    wait_for_step,
    wait_until,
    world_pids,
)


class Run:
    """A `launch.py run` in the background; its stdout and stderr in files opened for
    appending, so that reading them while it runs never moves its writes."""

    def __init__(self, tmp_path: Path, *args):
        self.out_file, self.err_file = tmp_path / "run.out", tmp_path / "run.err"
        with open(self.out_file, "ab") as out, open(self.err_file, "ab") as err:
            self.proc = subprocess.Popen([sys.executable, LAUNCH, "run", *map(str, args)],
                                         cwd=ROOT, stdout=out, stderr=err)

    def stderr(self) -> str:
        return self.err_file.read_text(errors="replace")

    def wait(self, timeout: float) -> tuple[int, str, str]:
        code = self.proc.wait(timeout)
        return code, self.out_file.read_text(errors="replace"), self.stderr()


def _scenario_file(tmp_path: Path, robots: int) -> Path:
    s = with_overrides(load_scenario("convex"), robots=robots, duration=1.0)
    path = tmp_path / "s.toml"
    dump_scenario(s, path)
    return path


def test_stop_ends_a_live_run_with_its_summary_and_every_process_exits(tmp_path):
    """An unbounded live run: two robots added, one told to leave, one killed hard, then
    `launch.py stop`; the world writes the summary, which counts who took part and how each
    robot left, and every process is gone."""
    run_id, port, out = "usability-stop", free_port(), tmp_path / "run"
    ep = endpoint(port)
    tool = ("--run-id", run_id, "--connect", ep)
    run = Run(tmp_path, _scenario_file(tmp_path, 2), "--duration", 0, "--realtime",
              "--run-id", run_id, "--listen", ep, "--out", out)
    try:
        assert wait_for_step(port, run_id, 5, 90), run.stderr()
        for _ in range(2):
            r = launch("add", *tool, timeout=60)
            assert r.returncode == 0 and r.stdout.startswith("joined robot"), r.stderr
        r = launch("kill", 2, *tool, timeout=60)
        assert r.returncode == 0, r.stderr
        r = launch("kill", 3, "--hard", *tool, timeout=60)
        assert r.returncode == 0, r.stderr
        stop = launch("stop", *tool, timeout=120)
        code, stdout, stderr = run.wait(60)
    finally:
        kill_all(robot_pids(run_id) + world_pids(run_id), signal.SIGKILL)
        if run.proc.poll() is None:
            run.proc.kill()
    assert stop.returncode == 0 and f"run {run_id!r} stopped at step" in stop.stdout, stop.stderr
    assert code == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and summary["steps"] > 10  # beyond the file's 10 steps
    assert summary["robots"] == 4 and summary["scenario_robots"] == 2
    assert {e["robot"]: e["how"] for e in summary["robots_left"]} == {2: "left", 3: "killed"}
    assert f"stopped at step {summary['steps']}" in stdout
    assert "4 robots (2 in the scenario)" in stdout
    assert "2 at step" in stdout and "(left)" in stdout and "(killed)" in stdout
    progress = [line for line in stderr.splitlines() if line.startswith("step ")]
    assert progress and not any("%" in line or "left" in line for line in progress)
    assert wait_until(lambda: not robot_pids(run_id) and not world_pids(run_id), 15)


def test_stop_without_a_run_says_so():
    r = launch("stop", "--run-id", "none", "--connect", endpoint(free_port()), timeout=60)
    assert r.returncode != 0 and "error" in r.stderr
    assert "no world alive" in r.stderr or "is a run live" in r.stderr
    assert "Traceback" not in r.stderr


def _temp_logs() -> set[str]:
    # not the batch runner's scratch folders ("hmpcc-run-"): another test may run one meanwhile
    return {p for p in os.listdir(tempfile.gettempdir())
            if p.startswith("hmpcc-") and not p.startswith("hmpcc-run-")}


def test_world_only_says_what_it_waits_for_and_a_failed_add_says_why(tmp_path):
    run_id, port, out = "usability-world-only", free_port(), tmp_path / "run"
    ep = endpoint(port)
    tool = ("--run-id", run_id, "--connect", ep)
    logs = _temp_logs()
    run = Run(tmp_path, "convex", "--robots", 1, "--duration", 0.5, "--world-only",
              "--run-id", run_id, "--listen", ep, "--out", out)
    try:
        assert wait_until(lambda: "waits for" in run.stderr(), 60), run.stderr()
        said = run.stderr()
        assert f"world of run {run_id!r} waits for 1 robot " in said
        assert f"`python launch.py add --connect {ep} --run-id {run_id}`" in said
        r = launch("add", "--at", 9, 9, 0, *tool, timeout=60)  # outside the boundary
        assert r.returncode == 1 and "is not free" in r.stderr, r.stderr
        assert "pose [9.0, 9.0, 0.0]" in r.stderr and "Traceback" not in r.stderr
        r = launch("add", "--at", 1, *tool, timeout=60)
        assert r.returncode == 2 and "--at takes X Y or X Y THETA" in r.stderr
        r = launch("add", *tool, timeout=60)
        assert r.returncode == 0 and r.stdout.startswith("joined robot 0"), r.stderr
        code, _, stderr = run.wait(120)
    finally:
        kill_all(robot_pids(run_id) + world_pids(run_id), signal.SIGKILL)
    assert code == 0, stderr
    assert json.loads((out / "summary.json").read_text())["steps"] == 5
    assert _temp_logs() <= logs  # no log left behind by any add


def test_a_port_in_use_says_what_to_do_and_writes_nothing(tmp_path):
    port = free_port()
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", port))
        holder.listen()
        r = launch("run", "convex", "--listen", endpoint(port), "--out", tmp_path / "x",
                   timeout=60)
    assert r.returncode == 1
    for hint in (f"{endpoint(port)} is already in use", "launch.py list", "launch.py stop",
                 "--listen tcp/127.0.0.1:PORT --run-id NAME"):
        assert hint in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "x").exists()


def test_a_run_that_never_starts_leaves_no_folder(tmp_path):
    run_id, port, out = "usability-no-start", free_port(), tmp_path / "run"
    r = launch("run", "convex", "--robots", 1, "--world-only", "--start-timeout", 1,
               "--run-id", run_id, "--listen", endpoint(port), "--out", out, timeout=120)
    assert r.returncode == 1 and "before step 0" in r.stderr, r.stderr
    assert not out.exists()


def test_the_summary_explains_its_numbers(tmp_path):
    r = launch("run", "convex", "--inprocess", "--robots", 2, "--duration", 0.3, "--quiet",
               "--out", tmp_path / "run")
    assert r.returncode == 0, r.stderr
    lines = {line.split()[0] if not line.startswith(" ") else line.split()[0]: line
             for line in r.stdout.splitlines()}
    assert "[m²]" in lines["final"] and "≤ 0, closer to 0 is better" in lines["final"]
    assert "R/2" in lines["H^r"] and "closer to 0 is better" in lines["H^r"]
    assert "share of the density inside the robots' cells, 0..1, higher is better" in lines["E"]
    assert "success: no contact" in lines["success"]
    assert "2 robots · 0 humans" in r.stdout


def test_a_run_without_robots_claims_nothing(tmp_path):
    r = launch("run", "convex", "--inprocess", "--robots", 0, "--duration", 0.3, "--quiet",
               "--out", tmp_path / "run")
    assert r.returncode == 0, r.stderr
    assert "no robot took part" in r.stdout
    assert "success True" not in r.stdout and "per robot-step" not in r.stdout
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["robots"] == 0 and summary["wall_ms_per_robot_step"] is None


def test_an_experiment_counts_its_figures_in_words():
    one = results_line(Path("r.csv"), Path("r.md"), [Path("e/figures/a.png")])
    assert one == "results in r.csv and r.md, 1 figure in e/figures"
    assert results_line(Path("r.csv"), Path("r.md"), []) == "results in r.csv and r.md"
    assert ", 2 figures in" in results_line(Path("r"), Path("m"), [Path("a"), Path("b")])


@pytest.mark.parametrize("command, argument, words", [
    ("kill", "id", "the robot's id"),
    ("hz", "keyexpr", "key expression relative to the run"),
    ("echo", "keyexpr", "key expression relative to the run"),
])
def test_positional_arguments_have_help(command, argument, words):
    r = launch(command, "--help", timeout=60)
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    assert f"{argument} {words}" in text, r.stdout


def test_the_hmpcc_console_command_works_installed(tmp_path):
    """The venv's `hmpcc` (pyproject [project.scripts]) is launch.py, from any directory."""
    hmpcc = Path(sys.executable).parent / "hmpcc"
    assert hmpcc.exists(), "pip install -e . installs the hmpcc command"
    r = subprocess.run([str(hmpcc), "--help"], capture_output=True, text=True, timeout=60,
                       cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.startswith("usage: hmpcc ")
    assert "stop" in r.stdout and "experiment" in r.stdout
    r = subprocess.run([str(hmpcc), "run", "convex", "--inprocess", "--robots", "1",
                        "--duration", "0.2", "--quiet", "--out", "here"], capture_output=True,
                       text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "here" / "summary.json").read_text())["steps"] == 2
