"""`python -m agents`: one robot process that joins a live run."""

import signal
import threading

from hmpcc.startup import apply_startup_env

apply_startup_env()  # before numpy loads

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402

# A signal that comes while the process starts must end it cleanly too: the handlers (installed
# first thing below) only set this event, which the robot's loop watches (agents.node).
STOP = threading.Event()
# reconnect soon after a lost link (a short partition, SIGSTOP), within agents.node.REJOIN_GRACE
RECONNECT = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


def main(run_id: str, at, realtime: bool, join_timeout: float, announce: bool, zargs,
         robot_id: int | None = None) -> int:
    """Join run `run_id` over Zenoh and serve it until told to leave; the exit status
    (0, 1 for no link or bad input, `EXIT_NO_CONTROLLER`)."""
    from agents.node import ControllerUnbuilt, run_robot
    from hmpcc.contract.protocol import EXIT_NO_CONTROLLER
    from hmpcc.profiling import profiled
    from hmpcc.transport.secure import robot_role
    from hmpcc.transport.zenoh_io import config_from_args, open_session

    def say_joined(rid: int) -> None:
        if announce:  # one line for `launch.py add`, then stdout is closed
            print(f"joined robot {rid} pid {os.getpid()}", flush=True)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)

    try:
        role = "robot" if robot_id is None else robot_role(robot_id)  # its own certificate
        conf = config_from_args(zargs, "client", role=role, connect_timeout_ms=10000)
        conf.insert_json5("connect/retry", json.dumps(RECONNECT))
        with open_session(conf) as session:
            if STOP.is_set():
                return 0
            with profiled("robot"):
                return run_robot(session, run_id, at=at, realtime=realtime,
                                 join_timeout=join_timeout, announce=say_joined, stop=STOP,
                                 robot_id=robot_id)
    except ControllerUnbuilt as e:
        print(f"robot: {e}", file=sys.stderr)
        return EXIT_NO_CONTROLLER
    except (ConnectionError, ValueError) as e:
        print(f"robot: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    for _sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(_sig, lambda signum, frame: STOP.set())
    from hmpcc.transport.zenoh_io import add_zenoh_args

    p = argparse.ArgumentParser(prog="python -m agents", description=__doc__)
    p.add_argument("--run-id", default="default")
    p.add_argument("--at", type=float, nargs="+", metavar="X Y [THETA]",
                   help="ask to start at this pose (else the next scenario slot or a free pose)")
    p.add_argument("--realtime", action="store_true", help="the world ticks on the wall clock")
    p.add_argument("--join-timeout", type=float, default=30.0, help="[s]")
    p.add_argument("--announce", action="store_true", help="print the id on joining")
    p.add_argument("--robot-id", type=int, default=None, metavar="I",
                   help="join as robot I only (with --secure: its own certificate robot-I.pem)")
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_zenoh_args(p)
    a = p.parse_args()
    if a.at is not None and len(a.at) not in (2, 3):
        p.error("--at takes X Y or X Y THETA")
    logging.basicConfig(level=logging.WARNING - 10 * a.verbose,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if a.robot_id is not None and not 0 <= a.robot_id <= 999_999:
        p.error(f"--robot-id must be in [0, 999999], got {a.robot_id}")
    sys.exit(main(a.run_id, a.at, a.realtime, a.join_timeout, a.announce, a, a.robot_id))
