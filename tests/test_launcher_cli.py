"""The launcher package: every module imports, every subcommand and its flags are there, and the
command lines of its children are built as the processes (and the tests finding them) expect."""

from __future__ import annotations

import ast
import contextlib
import importlib
import io
import pkgutil
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

import hmpcc_launch
from hmpcc_launch import children
from hmpcc_launch.cli import make_parser
from hmpcc_launch.endpoints import ZenohFlags

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "hmpcc_launch"
ZENOH = ["--connect", "--listen", "--config", "--secure"]
TOOL = ["--run-id", *ZENOH]
# every subcommand and its optional flags, as the README and the tests use them
FLAGS = {
    "run": ["--controller", "--set", "--seed", "--robots", "--humans", "--duration", "--out",
            "--inprocess", "--record-plans", "--quiet", "--json", "--run-id", "--realtime",
            "--world-only", "--start-timeout", "--step-timeout", "--mcap", "--keep-going",
            *ZENOH],
    "add": [*TOOL, "--at", "--log"],
    "kill": [*TOOL, "--hard"],
    "stop": TOOL,
    "list": TOOL,
    "echo": [*TOOL, "--count", "--timeout", "--full"],
    "hz": [*TOOL, "--window", "--windows"],
    "keys": [*TOOL, "--window"],
    "router": ZENOH,
    "experiment": ["--runs", "--out", "--duration", "--robots", "--controllers", "--set",
                   "--jobs", "--cluster", "--inprocess",
                   "--resume", "--no-figures", "--quiet"],
    "sweep": ["--seeds", "--grid", "--controllers", "--set", "--jobs", "--cluster", "--out",
              "--resume", "--quiet"],
    "plot": ["--out", "--gif"],
    "certs": ["--host", "--days", "--force"],
    "view": ["--port", "--run-id", "--no-browser", "--max-fps", *ZENOH],
    "record": ["--run-id", "--duration", "--wait", *ZENOH],
}
MODULES = {
    "cli", "children", "endpoints", "distributed", "inprocess", "summary", "tools", "certs",
    "salvage", "results_io",
    "experiments", "experiments.catalog", "experiments.planning",
    "experiments.folders", "experiments.stats", "experiments.report", "experiments.driver",
    "batch", "batch.engine", "batch.runner", "batch.grid", "batch.folders", "batch.tables",
    "batch.sweep", "batch.command",
    "plots", "plots.canvas", "plots.rundata", "plots.drawing", "plots.figures", "plots.paper",
    "view", "view.cli", "view.live", "view.mcap_io", "view.palette", "view.record", "view.replay",
    "view.runfolder", "view.scene", "view.schemas", "view.server", "view.stills",
}


def launcher_modules() -> list[str]:
    found = pkgutil.walk_packages(hmpcc_launch.__path__, prefix="hmpcc_launch.")
    return sorted(m.name for m in found)


def test_every_launcher_module_imports():
    names = launcher_modules()
    assert {n.removeprefix("hmpcc_launch.") for n in names} == MODULES
    for name in names:
        assert importlib.import_module(name).__doc__, f"{name} has no docstring"


def test_module_and_function_sizes():
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text()
        assert len(text.splitlines()) <= 500, path
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef):
                length = node.end_lineno - node.lineno + 1
                assert length <= 80, f"{path}:{node.lineno} {node.name}: {length} lines"


def _imports_project(body) -> bool:
    project = ("hmpcc", "world", "agents", "hmpcc_launch")
    for node in ast.walk(ast.Module(body=body, type_ignores=[])):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
            [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
        if any(n.split(".")[0] in project or n == "" for n in names):
            return True
    return False


def test_no_project_module_hides_behind_except_import_error():
    """A typo in one command's module must fail loudly, not make the command vanish."""
    for path in [*PACKAGE.rglob("*.py"), ROOT / "launch.py"]:
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Try):
                continue
            caught = {ast.unparse(h.type) for h in node.handlers if h.type is not None}
            if caught & {"ImportError", "ModuleNotFoundError"}:
                assert not _imports_project(node.body), f"{path}:{node.lineno}"


def _help(argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as stop:
        make_parser().parse_args(argv)
    assert stop.value.code == 0
    return out.getvalue()


@pytest.mark.parametrize("command", sorted(FLAGS))
def test_every_subcommand_has_its_help_and_flags(command):
    text = _help([command, "--help"])
    assert text.startswith(f"usage: launch.py {command}")
    for flag in FLAGS[command]:
        assert f"{flag} " in text or f"{flag}\n" in text, (command, flag)


def test_launch_py_lists_every_subcommand():
    r = subprocess.run([sys.executable, str(ROOT / "launch.py"), "--help"], capture_output=True,
                       text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr
    listed = r.stdout.split("{", 1)[1].split("}", 1)[0].split(",")
    assert sorted(listed) == sorted(FLAGS)


def test_world_command_line():
    flags = ZenohFlags(connect=("tcp/h:1",), listen=("tcp/0.0.0.0:5", "tcp/x:6"), config="z.json5")
    argv = children.world_argv(Path("o/scenario.toml"), Path("o"), run_id="r", start_timeout=5.0,
                               step_timeout=7.5, zenoh=flags, realtime=True, record_plans=True,
                               unbounded=True, quiet=True, verbose=2)
    assert argv == [
        # absolute: the world starts in the repository root, not in the caller's directory
        sys.executable, "-m", "world", str(Path("o/scenario.toml").absolute()),
        "--out", str(Path("o").absolute()), "--run-id", "r",
        "--start-timeout", "5.0", "--step-timeout", "7.5", "--connect", "tcp/h:1",
        "--listen", "tcp/0.0.0.0:5", "--listen", "tcp/x:6", "--config", "z.json5",
        "--realtime", "--record-plans", "--unbounded", "--quiet", "-v", "-v",
    ]
    plain = children.world_argv(Path("s.toml"), Path("o"), run_id="r", start_timeout=120.0,
                                step_timeout=60.0, zenoh=ZenohFlags(), realtime=False,
                                record_plans=False, unbounded=False, quiet=False, verbose=0)
    # tests/distributed_util.py finds a world by "--run-id <id> --start-timeout"
    assert " --run-id r --start-timeout 120.0 --step-timeout 60.0" in " ".join(plain)
    assert plain[-1] == "60.0"


def test_robot_command_line():
    flags = ZenohFlags(connect=("tcp/a:1", "tcp/b:2"), config="c.json5")
    argv = children.robot_argv("r", flags, realtime=True, at=[1.0, 2.0, 0.5], announce=True,
                               verbose=1)
    assert argv == [
        sys.executable, "-m", "agents", "--run-id", "r", "--connect", "tcp/a:1",
        "--connect", "tcp/b:2", "--config", "c.json5", "--realtime", "--at", "1.0", "2.0", "0.5",
        "--announce", "-v",
    ]
    # tests/distributed_util.py finds a robot by "-m agents --run-id <id> "
    assert " -m agents --run-id r " in " ".join(children.robot_argv("r", flags))


def test_clients_connect_where_the_world_listens():
    assert ZenohFlags().clients_connect() == ["tcp/127.0.0.1:7447"]
    listen = ("tcp/0.0.0.0:5000", "tcp/[::]:5001", "tcp/10.0.0.2:5002")
    assert ZenohFlags(listen=listen).clients_connect() == [
        "tcp/127.0.0.1:5000", "tcp/127.0.0.1:5001", "tcp/10.0.0.2:5002"]
    assert ZenohFlags(connect=("tcp/r:1",), listen=listen).clients_connect() == ["tcp/r:1"]
    assert ZenohFlags().tool_connect() == ["tcp/127.0.0.1:7447"]


def test_recorded_commands_parse_back_to_the_same_values():
    rerun = children.run_argv(Path("d/scenario.toml"), Path("d"), inprocess=True,
                              record_plans=True, recorded=True)
    assert rerun == ["python", "launch.py", "run", "d/scenario.toml", "--out", "d",
                     "--inprocess", "--record-plans"]
    a = make_parser().parse_args(rerun[2:])
    assert (a.scenario, a.out, a.inprocess, a.record_plans) == ("d/scenario.toml", "d", True, True)
    child = children.run_argv(Path("d/scenario.toml"), Path("d"), run_id="x",
                              listen="tcp/127.0.0.1:9", quiet=True, json=True)
    assert child[:2] == [sys.executable, str(ROOT / "launch.py")]
    assert child[2:] == ["run", str(Path("d/scenario.toml").absolute()), "--run-id", "x",
                         "--listen", "tcp/127.0.0.1:9", "--out", str(Path("d").absolute()),
                         "--quiet", "--json"]
    exp = children.experiment_argv("maze", 3, Path("o"), duration=1.5, robots=(4, 6),
                                   inprocess=True)
    assert " ".join(exp) == ("python launch.py experiment maze --runs 3 --out o --duration 1.5 "
                             "--robots 4,6 --inprocess")
    a = make_parser().parse_args(shlex.split(" ".join(exp))[2:])
    assert (a.name, a.runs, a.duration, a.robots, a.inprocess) == ("maze", 3, 1.5, (4, 6), True)
