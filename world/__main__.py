"""`python -m world SCENARIO`: the world process of a run (ground truth, sensing, outputs)."""

import signal
import threading

from hmpcc.startup import apply_startup_env

apply_startup_env()  # before numpy loads

# A signal that comes while the process starts (imports, the session) must end it cleanly too:
# the handlers (installed first thing below) only set this event, which the world's loop watches.
STOP = threading.Event()

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402


def main(source: str, out: str | None, run_id: str, realtime: bool, record_plans: bool,
         unbounded: bool, start_timeout: float, step_timeout: float, quiet: bool, zargs,
         keep_going: bool = False) -> int:
    """Run scenario `source` as the world of run `run_id` over Zenoh; the exit status
    (0, 1 for no link or a full disk, 2 for a bad scenario, 3 for a run that never began)."""
    from hmpcc.contract.scenario import ScenarioError, load_scenario, resolve
    from hmpcc.profiling import profiled
    from hmpcc.progress import Progress
    from hmpcc.transport.zenoh_io import config_from_args, open_session
    from world.node import WorldNode

    try:
        scenario = resolve(load_scenario(source))
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    bar = Progress(scenario.steps if not unbounded else 0, enabled=not quiet)

    def say(text: str) -> None:
        print(f"world: {text}", file=sys.stderr, flush=True)

    def progress(step, steps, row):
        if row:  # real time: the latest metrics row (the first may not be computed yet)
            bar.update(step, f"H {row['H']:.3f}  E {row['E']:.3f}  robots {row['robots']}")
        else:
            bar.update(step, "")

    try:
        conf = config_from_args(zargs, "peer", role="world")
        with open_session(conf) as session:
            node = WorldNode(session, scenario, out, run_id, realtime=realtime,
                             record_plans=record_plans, start_timeout=start_timeout,
                             step_timeout=step_timeout, progress=progress, unbounded=unbounded,
                             stop_requested=STOP, status=None if quiet else say,
                             keep_going=keep_going)
            with profiled("world"):
                summary = node.run()
    except (OSError, ValueError) as e:  # OSError: no link, or a full disk (names the file)
        print(f"world: {e}", file=sys.stderr)
        return 1
    bar.close()
    if summary is None:
        return 3
    if out is None:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    for _sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(_sig, lambda signum, frame: STOP.set())
    from hmpcc.transport.zenoh_io import add_zenoh_args

    p = argparse.ArgumentParser(prog="python -m world", description=__doc__)
    p.add_argument("scenario", help="built-in name or path to a (resolved) scenario TOML")
    p.add_argument("--out", help="output folder")
    p.add_argument("--run-id", default="default")
    p.add_argument("--realtime", action="store_true")
    p.add_argument("--record-plans", action="store_true")
    p.add_argument("--unbounded", action="store_true", help="run until stopped (Ctrl-C)")
    p.add_argument("--start-timeout", type=float, default=120.0, help="[s] wait for step 0")
    p.add_argument("--step-timeout", type=float, default=60.0,
                   help="[s] lockstep: wait this long for a robot's command")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--keep-going", action="store_true",
                   help="a robot whose controller raises does not end the run")
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_zenoh_args(p)
    a = p.parse_args()
    logging.basicConfig(level=logging.WARNING - 10 * a.verbose,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    sys.exit(main(a.scenario, a.out, a.run_id, a.realtime, a.record_plans, a.unbounded,
                  a.start_timeout, a.step_timeout, a.quiet, a, a.keep_going))
