"""`launch.py view` and `launch.py record`, and the `--mcap` option of `launch.py run`.

The launcher registers them with `add_view_parsers(sub)`; `run --mcap` calls `add_mcap_argument`
on its parser and `finish_mcap(mcap, out)` once the run folder is written.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import webbrowser
from pathlib import Path

from hmpcc.transport.zenoh_io import add_zenoh_args, config_from_args

DEFAULT_PORT = 8765
NICE = 10


def _stop_on_signal() -> threading.Event:
    """An event set by Ctrl-C or SIGTERM."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *a: stop.set())
    return stop


def _yield_cpu() -> None:
    """A live viewer runs at a lower priority (nice +NICE): on a machine the run saturates,
    the world and the robots get the CPU first and the viewer drops frames instead."""
    try:
        os.nice(NICE)
    except OSError:
        pass


def cmd_view(args) -> int:
    from hmpcc_launch.view.server import ViewServer

    if args.run_dir:
        from hmpcc_launch.view.replay import ReplaySource
        from hmpcc_launch.view.runfolder import RunFolderError

        try:
            source = ReplaySource(args.run_dir)
        except RunFolderError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        what = f"run folder {args.run_dir}"
    else:
        from hmpcc_launch.view.live import LiveSource

        try:
            conf = config_from_args(args, "client")
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        _yield_cpu()
        source = LiveSource(conf, args.run_id, max_fps=args.max_fps)
        source.start()
        endpoints = args.connect or ["the default endpoint"]
        what = f"live run {args.run_id!r} at {', '.join(endpoints)}"
    try:
        server = ViewServer(source, args.port)
    except OSError as e:
        source.close()
        print(f"error: cannot serve on 127.0.0.1:{args.port} ({e}); --port 0 takes a free port",
              file=sys.stderr)
        return 1
    server.start()
    print(f"view of {what}: {server.url}  (Ctrl-C to stop)", flush=True)
    if not args.no_browser:
        try:
            webbrowser.open(server.url)
        except webbrowser.Error:
            pass
    stop = _stop_on_signal()
    try:
        while not stop.wait(0.5):
            pass
    finally:
        server.stop()
        source.close()
    return 0


def cmd_record(args) -> int:
    from hmpcc_launch.view.record import record_live

    try:
        conf = config_from_args(args, "client")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    _yield_cpu()
    try:
        stats = record_live(Path(args.file), conf, args.run_id, duration=args.duration,
                            wait=args.wait, stop=_stop_on_signal(), announce=True)
    except (ImportError, TimeoutError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"recorded {stats['steps']} steps ({stats['first']}..{stats['last']}) of run "
          f"{args.run_id!r} into {args.file}", flush=True)
    return 0


def add_view_parsers(sub) -> None:
    """Register `view` and `record` on the launcher's subparsers."""
    p = sub.add_parser(
        "view", help="a live (or, with RUN_DIR, replayed) view of a run in a local web page",
        description="Serve a view of a run on http://127.0.0.1:PORT/ and print its URL: the live "
                    "run found by --run-id and the Zenoh endpoint (a client session), or the "
                    "run folder RUN_DIR replayed with play, pause, speed and a scrubber.")
    p.add_argument("run_dir", nargs="?", metavar="RUN_DIR", help="a finished run folder")
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"port on 127.0.0.1 (default {DEFAULT_PORT}; 0: any free port)")
    p.add_argument("--run-id", default="default", help="the live run's id (default 'default')")
    p.add_argument("--no-browser", action="store_true", help="only print the URL")
    p.add_argument("--max-fps", type=float, default=10.0,
                   help="live: frames built per second at most (newer states replace older)")
    add_zenoh_args(p)
    p.set_defaults(func=cmd_view)
    r = sub.add_parser(
        "record", help="record a live run into an MCAP file (Foxglove schemas)",
        description="Record a live run from outside, as a Zenoh client, into FILE.mcap: world "
                    "state, metrics, plans and predictions per step (foxglove.SceneUpdate for "
                    "the scene).  Stops when the run ends, after --duration, or on Ctrl-C.")
    r.add_argument("file", metavar="FILE.mcap")
    r.add_argument("--run-id", default="default", help="the live run's id (default 'default')")
    r.add_argument("--duration", type=float, default=0.0,
                   help="[s] stop after this long (default 0: when the run ends)")
    r.add_argument("--wait", type=float, default=60.0,
                   help="[s] how long to wait for the run to appear (default 60)")
    add_zenoh_args(r)
    r.set_defaults(func=cmd_record)


class _McapFlag(argparse.Action):
    """``--mcap``, refused at once (before the run) when the mcap package is missing."""

    def __init__(self, option_strings, dest, **kw):
        super().__init__(option_strings, dest, nargs=0, default=False, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        try:
            import mcap  # noqa: F401
        except ImportError:
            parser.error("--mcap needs the 'mcap' package: pip install -e '.[view]'")
        setattr(namespace, self.dest, True)


def add_mcap_argument(run_parser) -> None:
    """`run --mcap`."""
    run_parser.add_argument(
        "--mcap", action=_McapFlag,
        help="also write run.mcap (Foxglove schemas; records plans and predictions too; "
             "needs the extra 'view': pip install -e '.[view]')")


def finish_mcap(mcap: bool, out) -> Path | None:
    """After `run`: write OUT/run.mcap from the run folder when --mcap was given."""
    if not mcap:
        return None
    from hmpcc_launch.view.mcap_io import write_run_mcap

    return write_run_mcap(Path(out))
