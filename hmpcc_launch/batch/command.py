"""The ``sweep`` subcommand's flags (`add_sweep_parser`) and its adapter (`cmd_sweep`): the
parsed flags turned into typed values for `sweep.run_sweep`."""

from __future__ import annotations

import argparse
import shlex
import sys
import time
import uuid
from pathlib import Path

from hmpcc.contract.scenario import ScenarioError, parse_setting, setting_text
from hmpcc_launch.batch.engine import ClusterError
from hmpcc_launch.batch.folders import FolderBusy
from hmpcc_launch.batch.grid import Axis, parse_axis, parse_seeds
from hmpcc_launch.batch.sweep import run_sweep
from hmpcc_launch.children import RECORDED


def _setting(text: str) -> tuple[str, object]:
    try:
        return parse_setting(text)
    except ScenarioError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--set ")) from None


def _names(text: str) -> tuple[str, ...]:
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"expected names like hmpcc,baseline, got {text!r}")
    return names


def default_out(scenario: str) -> Path:
    """runs/sweeps/<name>-<time>-<random>: two sweeps started together never share it."""
    name = Path(scenario).stem
    return Path("runs") / "sweeps" / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}-" \
                                     f"{uuid.uuid4().hex[:6]}"


def sweep_command(args, axes: list[Axis], out: Path) -> str:
    """The recorded ``python launch.py sweep …`` that gives the same rows (where it ran and how
    many workers do not change them)."""
    argv = [*RECORDED, "sweep", args.scenario, "--seeds", args.seeds]
    for a in axes:
        argv += ["--grid", f"{a.key}=" + ",".join(setting_text(a.key, v).partition("=")[2]
                                                  for v in a.values)]
    argv += ["--controllers", ",".join(args.controllers)]
    for key, value in args.set or ():
        argv += ["--set", setting_text(key, value)]
    return shlex.join([*argv, "--out", str(out)])


def cmd_sweep(args) -> int:
    try:
        axes = [parse_axis(text) for text in args.grid or ()]
        seeds = parse_seeds(args.seeds)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else default_out(args.scenario)
    try:
        result = run_sweep(args.scenario, out, axes=axes, controllers=args.controllers,
                           seeds=seeds, settings=args.set or (), jobs=args.jobs,
                           cluster=args.cluster, resume=args.resume, progress=not args.quiet,
                           command=sweep_command(args, axes, out))
    except (ValueError, FolderBusy, ClusterError) as e:  # ScenarioError, PluginError included
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(result.table, end="")
    print(f"{result.ran} runs run, {result.failed} failed; tables in {result.runs_csv}, "
          f"{result.cells_csv} and {result.cells_md}", file=sys.stderr)
    return result.code


def add_sweep_parser(sub) -> None:
    """Register the `sweep` subcommand on argparse subparsers `sub`."""
    p = sub.add_parser(
        "sweep", help="a scenario x a parameter grid x controllers x seeds, here or on a cluster",
        description="Run every combination of the grid x controllers x seeds of a scenario, "
                    "each run in-process in a worker process (or on a Dask cluster). Writes "
                    "one run folder per run, runs.csv, cells.csv and cells.md (docs/sweeps.md).")
    p.add_argument("scenario", help="built-in name (crowd, maze, ...) or a path to a TOML file")
    p.add_argument("--seeds", default="10", help="N (seeds 0..N-1) or A-B (default 10)")
    p.add_argument("--grid", action="append", metavar="KEY=V1,V2,...",
                   help="a scenario key and its values, e.g. humans.count=3,6,9 (repeatable; "
                        "dotted keys and TOML values as --set)")
    p.add_argument("--controllers", type=_names, default=("hmpcc",), metavar="LIST",
                   help="hmpcc, baseline, hmpcc-static or your own package.module:Name, "
                        "comma-separated (default hmpcc)")
    p.add_argument("--set", action="append", type=_setting, metavar="KEY=VALUE",
                   help="set a scenario field in every run (repeatable, as for run)")
    p.add_argument("--jobs", type=int, default=2, help="local worker processes (default 2)")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="tcp://HOST:PORT of a Dask scheduler that runs the runs (pip install "
                        "-e '.[cluster]'; workers: dask worker ADDRESS)")
    p.add_argument("--out", help="output folder (default runs/sweeps/<name>-<time>-<random>)")
    p.add_argument("--resume", action="store_true",
                   help="keep the runs of --out that already finished")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=cmd_sweep)
