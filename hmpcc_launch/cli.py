"""`python launch.py …`: run, add, kill, list, echo, hz, router, experiment, plot.

argparse lives here; every subcommand calls a `main`-style function that takes parsed values.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from math import inf
from pathlib import Path

from hmpcc.contract.scenario import ScenarioError, load_scenario, resolve, with_overrides
from hmpcc_launch.view.cli import add_mcap_argument, add_view_parsers, finish_mcap

DEFAULT_SCENARIO = "default"


def _default_out(scenario) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{stamp}-{scenario.name}-{scenario.controller.kind}-s{scenario.seed}"


def build_scenario(args) -> object:
    """The resolved scenario of `run`'s arguments (raises ScenarioError)."""
    s = load_scenario(args.scenario or DEFAULT_SCENARIO)
    s = with_overrides(s, seed=args.seed, robots=args.robots, humans=args.humans,
                       duration=args.duration, controller=args.controller)
    return resolve(s)


def print_summary(summary: dict, out: Path | None, file=sys.stdout) -> None:
    sv = summary["solver"]
    fin = summary["final"]
    md = summary["min_distances"]

    def fmt(x):
        return "-" if x is None else f"{x:.3f}"

    lines = [
        f"{summary['scenario']} · {summary['controller']} · seed {summary['seed']} · "
        f"{summary['steps']} steps · {summary['robots']} robots · {summary['humans']} humans",
        f"success {summary['success']}  safe {summary['safe']}  "
        f"failures {len(summary['failures'])}",
        f"final H {fmt(fin['H'])}  E {fmt(fin['E'])}",
        f"min distance [m]: robot-human {fmt(md['robot_human'])}  robot-obstacle "
        f"{fmt(md['robot_obstacle'])}  robot-robot {fmt(md['robot_robot'])}",
        f"controller step [ms]: p50 {sv['step_ms_p50']:.2f}  p99 {sv['step_ms_p99']:.2f}  "
        f"max {sv['step_ms_max']:.2f}  fallbacks {sv['fallbacks']}",
    ]
    if "wall_s" in summary:
        lines.append(f"wall {summary['wall_s']:.1f} s "
                     f"({summary.get('wall_ms_per_robot_step', 0):.2f} ms per robot-step)")
    if out is not None:
        lines.append(f"outputs in {out}")
    print("\n".join(lines), file=file)


def cmd_run(args) -> int:
    args.unbounded = args.duration is not None and (args.duration == 0 or args.duration == inf)
    if args.unbounded:
        if args.inprocess:
            raise ScenarioError("--duration: an unbounded run needs the distributed runtime")
        args.duration = None
    scenario = build_scenario(args)
    out = Path(args.out) if args.out else _default_out(scenario)
    args.record_plans = args.record_plans or args.mcap
    if args.inprocess:
        from hmpcc_launch.inprocess import run_inprocess

        summary = run_inprocess(scenario, out, record_plans=args.record_plans,
                                progress=not args.quiet)
    else:
        from hmpcc_launch.distributed import run_distributed

        summary = run_distributed(scenario, out, args)
        if summary is None:
            return 1
    finish_mcap(args, out)
    if args.json:
        print(json.dumps(summary))
    else:
        print_summary(summary, out)
    return 0


def add_run_parser(sub) -> None:
    p = sub.add_parser("run", help="run a scenario (one OS process per robot, or --inprocess)",
                       description="Run a scenario: the world process and one process per robot "
                                   "over Zenoh (default), or the same loop in one process.")
    p.add_argument("scenario", nargs="?", help="built-in name (default, convex, maze, crowd, "
                                               "turtlebot) or a path to a TOML file")
    p.add_argument("--controller", choices=["hmpcc", "baseline"])
    p.add_argument("--seed", type=int)
    p.add_argument("--robots", type=int, help="number of robots")
    p.add_argument("--humans", type=int, help="number of humans")
    p.add_argument("--duration", type=float, help="[s]; 0 or inf: unbounded (live sessions)")
    p.add_argument("--out", help="output folder (default runs/<time>-<name>-<controller>-s<seed>)")
    p.add_argument("--inprocess", action="store_true", help="the closed loop in this process")
    p.add_argument("--record-plans", action="store_true",
                   help="also write plans.csv and predictions.csv")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_mcap_argument(p)
    p.set_defaults(func=cmd_run)
    try:
        from hmpcc_launch.distributed import add_distributed_run_args
    except ImportError:
        return
    add_distributed_run_args(p)


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="launch.py", description="HMPCC: human-aware model predictive coverage control, "
                                      "one process per robot over Eclipse Zenoh.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", required=True)
    add_run_parser(sub)
    try:
        from hmpcc_launch.tools import add_tool_parsers
    except ImportError:
        pass
    else:
        add_tool_parsers(sub)
    try:
        from hmpcc_launch.experiments import add_experiment_parsers
    except ImportError:
        pass
    else:
        add_experiment_parsers(sub)
    add_view_parsers(sub)
    return parser


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    level = logging.WARNING - 10 * args.verbose
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return args.func(args)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
