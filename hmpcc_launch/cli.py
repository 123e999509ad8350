"""`python launch.py …` (or `hmpcc …`): run, add, kill, stop, list, echo, hz, keys, router,
experiment, sweep, plot, certs, view, record.

argparse lives here and only here: each subcommand's adapter turns the parsed flags into typed
values and calls a function that takes them (as zenoh-python's examples do).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import platform
import re
import sys
import time
import traceback
from importlib import metadata
from math import inf
from pathlib import Path

from hmpcc.contract.scenario import (
    CONTROLLER_KINDS,
    PluginError,
    ScenarioError,
    check_dynamics,
    check_plugins,
    import_reference,
    is_reference,
    load_scenario,
    parse_setting,
    resolve,
    with_overrides,
)
from hmpcc.contract.scenario.plugins import short_name
from hmpcc.transport.zenoh_io import add_zenoh_args
from hmpcc_launch import tools
from hmpcc_launch.batch.command import add_sweep_parser
from hmpcc_launch.batch.engine import ClusterError
from hmpcc_launch.certs import add_certs_parser
from hmpcc_launch.children import experiment_argv
from hmpcc_launch.distributed import DistributedOptions, run_distributed
from hmpcc_launch.endpoints import ZenohFlags
from hmpcc_launch.experiments.catalog import EXPERIMENTS
from hmpcc_launch.experiments.driver import run_experiment
from hmpcc_launch.summary import print_summary
from hmpcc_launch.view.cli import add_mcap_argument, add_view_parsers, finish_mcap

DEFAULT_SCENARIO = "default"


def _zenoh(args: argparse.Namespace) -> ZenohFlags:
    """The flags of `add_zenoh_args` (with --secure), parsed; exit 2 when they do not fit."""
    try:
        flags = ZenohFlags.from_args(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    if flags.config:  # the children start in the repository root, not in this directory
        flags = dataclasses.replace(flags, config=str(Path(flags.config).expanduser().absolute()))
    return flags


# -- run -------------------------------------------------------------------------------------


_UNSAFE = re.compile(r"[^A-Za-z0-9_.+-]+")


def folder_name(text: str) -> str:
    """`text` as one path component: runs of characters other than letters, digits and
    ``_.+-`` become ``_`` (so no separator, no control character), and leading dots go (no
    ``..``, no hidden folder); never empty."""
    return _UNSAFE.sub("_", str(text)).lstrip(".") or "_"


def _default_out(scenario) -> Path:
    """``runs/<stamp>-<name>-<controller>-s<seed>``: one folder right under runs/, whatever the
    scenario's name says (``x/../y`` or ``../../tmp/z`` stay inside, as ``x_.._y``)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    kind = short_name(scenario.controller.kind)  # a user's package.module:Name gives Name
    return Path("runs") / folder_name(f"{stamp}-{scenario.name}-{kind}-s{scenario.seed}")


def _setting(text: str) -> tuple[str, object]:
    """argparse type of ``--set KEY=VALUE``."""
    try:
        return parse_setting(text)
    except ScenarioError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--set ")) from None


def build_scenario(source: str | None, *, seed: int | None = None, robots: int | None = None,
                   humans: int | None = None, duration: float | None = None,
                   controller: str | None = None, settings=()):
    """The resolved scenario `source` (default DEFAULT_SCENARIO) with the ``--set`` `settings`
    ((key, value) pairs) and the overrides that are not None (duration [s]); the user's own
    controller or predictor it names is imported here, so that a bad name fails before
    anything starts.  Raises ScenarioError or PluginError, naming the key."""
    s = load_scenario(source or DEFAULT_SCENARIO)
    s = with_overrides(s, seed=seed, robots=robots, humans=humans, duration=duration,
                       controller=controller, settings=settings)
    check_plugins(s.controller)
    if is_reference(s.controller.kind):  # before anything starts, not in every robot
        check_dynamics(import_reference(s.controller.kind, "controller.kind"),
                       s.controller.kind, s.robots.dynamics)
    return resolve(s)


def cmd_run(args) -> int:
    unbounded = args.duration is not None and (args.duration == 0 or args.duration == inf)
    if unbounded and args.inprocess:
        raise ScenarioError("--duration: an unbounded run needs the distributed runtime")
    scenario = build_scenario(args.scenario, seed=args.seed, robots=args.robots,
                              humans=args.humans, duration=None if unbounded else args.duration,
                              controller=args.controller, settings=args.set or ())
    out = Path(args.out) if args.out else _default_out(scenario)
    record_plans = args.record_plans or args.mcap  # run.mcap carries the plans too
    if args.inprocess:
        # here, not at the top: the distributed runtime's launcher never loads the simulation
        from hmpcc_launch.inprocess import ControllerFailed, run_inprocess

        try:
            summary = run_inprocess(scenario, out, record_plans=record_plans,
                                    progress=not args.quiet, keep_going=args.keep_going)
        except ControllerFailed as e:
            summary = e.summary
            traceback.print_exception(e.__cause__, file=sys.stderr)
        except OSError as e:  # a full disk: the file it names, what it could write is there
            print(f"error: {e}", file=sys.stderr)
            return 1
    else:
        options = DistributedOptions(
            run_id=args.run_id, zenoh=_zenoh(args), realtime=args.realtime,
            world_only=args.world_only, start_timeout=args.start_timeout,
            step_timeout=args.step_timeout, record_plans=record_plans, unbounded=unbounded,
            quiet=args.quiet, verbose=args.verbose, keep_going=args.keep_going)
        summary = run_distributed(scenario, out, options)
        if summary is None:
            return 1
    finish_mcap(args.mcap, out)
    if args.json:
        print(json.dumps(summary))
    else:
        print_summary(summary, out)
    if summary["solver"].get("controller_errors") and not args.keep_going:
        print(f"error: {summary['error']}; the run stopped there (--keep-going runs on with "
              "the stop input for each failed step)", file=sys.stderr)
        return 1
    return 0


def add_run_parser(sub) -> None:
    p = sub.add_parser("run", help="run a scenario (one OS process per robot, or --inprocess)",
                       description="Run a scenario: the world process and one process per robot "
                                   "over Zenoh (default), or the same loop in one process.")
    p.add_argument("scenario", nargs="?", help="built-in name (default, convex, maze, crowd, "
                                               "turtlebot, hall) or a path to a TOML file")
    p.add_argument("--controller", metavar="NAME",
                   help=f"{' or '.join(CONTROLLER_KINDS)}, or your own package.module:Name "
                        "(a class or function built as Name(robot, spec), docs/api.md)")
    p.add_argument("--set", action="append", type=_setting, metavar="KEY=VALUE",
                   help="set any scenario field, e.g. controller.alpha=0.01 (repeatable; dotted "
                        "TOML keys; the value is read as TOML, else as a string)")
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
    p.add_argument("--keep-going", action="store_true",
                   help="a robot whose controller raises gets the stop input for that step and "
                        "the run goes on (default: the run ends there, exit code 1; either way "
                        "summary.json says success false and why)")
    add_mcap_argument(p)
    p.set_defaults(func=cmd_run)
    # the distributed runtime's flags
    p.add_argument("--run-id", default="default", help="key space hmpcc/<run-id>/ (default "
                                                       "'default', which the tools find)")
    p.add_argument("--realtime", action="store_true", help="tick on the wall clock at dt")
    p.add_argument("--world-only", action="store_true",
                   help="start the world alone; `launch.py add` brings the robots")
    p.add_argument("--start-timeout", type=float, default=120.0,
                   help="[s] how long step 0 waits for the scenario's robots")
    p.add_argument("--step-timeout", type=float, default=60.0,
                   help="[s] lockstep: how long the world waits for a robot's command")
    add_zenoh_args(p)


# -- the live tools --------------------------------------------------------------------------


def _add(args) -> int:
    if args.at is not None and len(args.at) not in (2, 3):
        print(f"error: --at takes X Y or X Y THETA, got {len(args.at)} numbers", file=sys.stderr)
        return 2
    if args.robot_id is not None and not 0 <= args.robot_id <= 999_999:
        print(f"error: --robot-id must be in [0, 999999], got {args.robot_id}", file=sys.stderr)
        return 2
    return tools.add_robot(args.run_id, _zenoh(args), args.at, args.log, args.verbose,
                           args.robot_id)


def add_tool_parsers(sub) -> None:
    def tool(name, help, func):
        p = sub.add_parser(name, help=help, description=help)
        p.add_argument("--run-id", default="default", help="the run's id (default 'default')")
        add_zenoh_args(p)
        p.set_defaults(func=func)
        return p

    p = tool("add", "start a robot process that joins the live run", _add)
    p.add_argument("--at", type=float, nargs="+", metavar="X Y [THETA]",
                   help="start pose [m, m, rad] (default: the next scenario slot, or a free pose)")
    p.add_argument("--log", help="keep the robot's log in this file (default: none kept; a "
                                 "robot that fails to join has its reason printed)")
    p.add_argument("--robot-id", type=int, default=None, metavar="I",
                   help="join as robot I only; with --secure it shows its own certificate "
                        "DIR/robot-I.pem (`certs DIR --robots N`)")
    p = tool("kill", "make robot ID leave the live run",
             lambda a: tools.kill_robot(a.run_id, _zenoh(a), a.id, a.hard))
    p.add_argument("id", type=int, help="the robot's id (as `launch.py list` shows it)")
    p.add_argument("--hard", action="store_true", help="kill it abruptly (as a crash)")
    tool("stop", "end the live run: the world writes its summary, every process exits",
         lambda a: tools.stop_run(a.run_id, _zenoh(a)))
    tool("list", "the live world and robots, with each robot's last solve time",
         lambda a: tools.list_run(a.run_id, _zenoh(a)))
    p = tool("echo", "print the messages on KEYEXPR decoded, one line each",
             lambda a: tools.echo(a.keyexpr, a.run_id, _zenoh(a), a.count, a.timeout, a.full))
    p.add_argument("keyexpr", help="key expression relative to the run, e.g. 'world/metrics', "
                                   "'robot/0/**' or '**' (a full 'hmpcc/RUN/…' works too)")
    p.add_argument("--count", type=int, default=0, help="stop after N messages")
    p.add_argument("--timeout", type=float, default=0, help="[s] stop after this long")
    p.add_argument("--full", action="store_true", help="do not shorten long messages")
    p = tool("hz", "message rates on KEYEXPR, per key",
             lambda a: tools.hz(a.keyexpr, a.run_id, _zenoh(a), a.window, a.windows))
    p.add_argument("keyexpr", help="key expression relative to the run, e.g. 'robot/*/cmd' "
                                   "(a full 'hmpcc/RUN/…' works too)")
    p.add_argument("--window", type=float, default=1.0, help="[s] averaging window")
    p.add_argument("--windows", type=int, default=0, help="stop after N windows")
    p = tool("keys", "the live keys of the run with their message types and rates "
                     "(as `ros2 topic list -t`)",
             lambda a: tools.list_keys(a.run_id, _zenoh(a), a.window))
    p.add_argument("--window", type=float, default=2.0, help="[s] how long to listen")
    p = sub.add_parser("router", help="a Zenoh router for a fleet over several hosts",
                       description="A Zenoh session in router mode (Zenoh's own routing).")
    add_zenoh_args(p)
    p.set_defaults(func=lambda a: tools.router(_zenoh(a)))


# -- experiment and plot ---------------------------------------------------------------------


def _counts(text: str) -> tuple[int, ...]:
    try:
        out = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected counts like 6 or 4,6,8, got {text!r}") from None
    if not out or min(out) < 1:
        raise argparse.ArgumentTypeError(f"counts must be positive, got {text!r}")
    return out


def _names(text: str) -> tuple[str, ...]:
    """argparse type of a comma-separated list of controller names."""
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"expected names like hmpcc,baseline, got {text!r}")
    return names


def cmd_experiment(args) -> int:
    if args.name not in EXPERIMENTS:
        print(
            f"error: unknown experiment {args.name!r}: choose one of {', '.join(EXPERIMENTS)}",
            file=sys.stderr,
        )
        return 2
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else Path("runs") / "experiments" / f"{args.name}-{stamp}"
    command = " ".join(experiment_argv(args.name, args.runs, out, duration=args.duration,
                                       robots=args.robots, inprocess=args.inprocess,
                                       controllers=args.controllers, settings=args.set or ()))
    try:
        result = run_experiment(
            args.name,
            out,
            runs=args.runs,
            duration=args.duration,
            robots=args.robots,
            controllers=args.controllers,
            settings=args.set or (),
            jobs=args.jobs,
            inprocess=args.inprocess,
            resume=args.resume,
            figures=not args.no_figures,
            progress=not args.quiet,
            command=command,
            cluster=args.cluster,
        )
    except (ValueError, ClusterError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for t in result.timings:
        print(f"{t.name}: {t.runs} runs, {t.failed} failed, wall {t.wall_s:.1f} s", file=sys.stderr)
    print(results_line(result.csv_path, result.md_path, result.figures), file=sys.stderr)
    return result.code


def results_line(csv_path: Path, md_path: Path, figures) -> str:
    """Where an experiment wrote its results and how many figures."""
    n = len(figures)
    where = f" in {Path(figures[0]).parent}" if n else ""
    return f"results in {csv_path} and {md_path}" + (
        f", {n} figure{'s' if n != 1 else ''}{where}" if n else "")


def cmd_plot(args) -> int:
    # here, not at the top: the figures' imports only when drawing
    from hmpcc_launch.plots.canvas import PlotError
    from hmpcc_launch.plots.figures import plot_run

    try:
        paths = plot_run(Path(args.run_dir), Path(args.out) if args.out else None, gif=args.gif)
    except PlotError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0


def add_experiment_parsers(sub) -> None:
    """Register the `experiment` and `plot` subcommands on argparse subparsers `sub`."""
    p = sub.add_parser(
        "experiment",
        help="the paper's experiment sets: convex (A), maze (B), crowd (C), all",
        description="Run the paper's experiment sets (docs/design.md §9): convex = A (6 double "
        "integrators, 10 s), maze = B (4, 6, 8, 10 single integrators, 15 s), crowd "
        "= C (6 unicycles, 3, 6, 9 humans, alpha 0.1, 15 s; also hmpcc-static, the "
        "no-prediction ablation), or all; hmpcc and baseline on seeds 0..N-1. "
        "Writes one run folder per run, results.csv, results.md and the figures.",
    )
    p.add_argument("name", help=f"one of {', '.join(EXPERIMENTS)}")
    p.add_argument("--runs", type=int, default=10, help="seeds per configuration (default 10)")
    p.add_argument("--out", help="output folder (default runs/experiments/<NAME>-<time>)")
    p.add_argument("--duration", type=float, help="[s] override every set's duration")
    p.add_argument(
        "--robots", type=_counts, help="robot counts replacing the sets' (e.g. 3, or 4,6)"
    )
    p.add_argument(
        "--controllers",
        type=_names,
        metavar="LIST",
        help="controllers replacing the sets' (e.g. hmpcc,examples.lloyd:LloydController): "
        "hmpcc, baseline, hmpcc-static or your own package.module:Name, each with its rows",
    )
    p.add_argument("--set", action="append", type=_setting, metavar="KEY=VALUE",
                   help="set a scenario field in every run, e.g. controller.horizon=8 "
                        "(repeatable, as for run)")
    p.add_argument("--jobs", type=int, default=2, help="concurrent runs (default 2)")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="tcp://HOST:PORT of a Dask scheduler that runs the runs (docs/sweeps.md)")
    p.add_argument(
        "--inprocess",
        action="store_true",
        help="each run in one process (faster); default: one process per robot",
    )
    p.add_argument(
        "--resume", action="store_true", help="keep the runs of --out that already finished"
    )
    p.add_argument("--no-figures", action="store_true", help="results only, no figures")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=cmd_experiment)

    q = sub.add_parser(
        "plot",
        help="draw one run folder (trajectories, H and E, snapshots)",
        description="Draw a run folder: trajectories over the environment and "
        "density, H and E over time, the snapshots when plans.csv "
        "is present (run --record-plans), and --gif an animation.",
    )
    q.add_argument("run_dir", help="a run folder (with scenario.toml, states.csv, metrics.csv)")
    q.add_argument("--out", help="where to write the figures (default RUN_DIR/figures)")
    q.add_argument("--gif", action="store_true", help="also an animated GIF of the run")
    q.set_defaults(func=cmd_plot)


# -- main ------------------------------------------------------------------------------------


def version_text() -> str:
    """``hmpcc 0.1.0 (eclipse-zenoh 1.x, osqp 1.x, Python 3.x)``, from the installed packages."""
    def installed(name: str) -> str:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "not installed"

    deps = ", ".join(f"{n} {installed(n)}" for n in ("eclipse-zenoh", "osqp"))
    return f"hmpcc {installed('hmpcc')} ({deps}, Python {platform.python_version()})"


def make_parser(prog: str = "launch.py") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog, description="HMPCC: human-aware model predictive coverage control, "
                                      "one process per robot over Eclipse Zenoh.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    parser.add_argument("--version", action="version", version=version_text(),
                        help="the versions of hmpcc, zenoh, OSQP and Python, then exit")
    sub = parser.add_subparsers(dest="command", required=True)
    add_run_parser(sub)
    add_tool_parsers(sub)
    add_experiment_parsers(sub)
    add_sweep_parser(sub)
    add_certs_parser(sub)
    add_view_parsers(sub)
    return parser


def main(argv=None) -> int:
    """The command line (`launch.py`, and the `hmpcc` console command); the exit code."""
    called = Path(sys.argv[0]).name if argv is None else "launch.py"
    args = make_parser("hmpcc" if called == "hmpcc" else "launch.py").parse_args(argv)
    level = logging.WARNING - 10 * args.verbose
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return args.func(args)
    except (ScenarioError, PluginError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # `python -m hmpcc_launch.cli …`, as the `hmpcc` command
    sys.exit(main())
