"""A robot process over Zenoh: the only Zenoh code of agents/ (besides `hmpcc.transport.zenoh_io`).

join (query) → map in the reply → liveliness token → for every `sense` sample: controller.step →
`cmd`.  It subscribes to its own keys only (`robot/<id>/sense`, `robot/<id>/control`) and watches
the world's liveliness token: when that token goes, the robot stops and exits.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time

import numpy as np
import zenoh

from agents.controller import make_controller
from hmpcc.contract import protocol as proto
from hmpcc.transport.zenoh_io import get_one, wait_alive

log = logging.getLogger("hmpcc.robot")

SILENT_TICKS = 10  # real time: this many ticks without a view is a fault (the world is gone)


class LatestView:
    """A ring channel of one: the newest view wins (DESIGN STYLE 8)."""

    def __init__(self):
        self._cv = threading.Condition()
        self._view = None

    def put(self, view) -> None:
        with self._cv:
            self._view = view
            self._cv.notify()

    def take(self, timeout: float):
        with self._cv:
            if self._view is None:
                self._cv.wait(timeout)
            view, self._view = self._view, None
            return view


def subscriptions(keys: proto.Keys, robot: int) -> dict[str, str]:
    """Every key expression a robot process subscribes to (data and liveliness), by role.

    The node declares exactly these; a test checks they are the robot's own keys.
    """
    return {"sense": keys.sense(robot), "control": keys.robot_control(robot),
            "alive_world": keys.alive_world}


def join(session: zenoh.Session, keys: proto.Keys, at=None, timeout: float = 30.0):
    """Ask the world for an id; JoinReply, or raises ConnectionError / ValueError."""
    req = proto.JoinRequest(at=None if at is None else np.asarray(at, float),
                            host=f"{socket.gethostname()}:{os.getpid()}")
    deadline = time.monotonic() + timeout
    while True:
        payload = get_one(session, keys.join, proto.encode(req), timeout=2.0)
        if payload is not None:
            reply = proto.decode_join_reply(payload)
            if isinstance(reply, proto.ErrorReply):
                raise ValueError(f"the world refused to let this robot join: {reply.error}")
            return reply
        if time.monotonic() > deadline:
            raise ConnectionError(f"no world answered on {keys.join} within {timeout:.0f} s")
        time.sleep(0.2)


def run_robot(session: zenoh.Session, run_id: str, *, at=None, realtime: bool = False,
              join_timeout: float = 30.0, announce=None) -> int:
    """Join the run and serve it until the world goes or we are told to leave; exit code."""
    keys = proto.keys(run_id)
    reply = join(session, keys, at, join_timeout)
    rid, spec = reply.robot, reply.spec
    realtime = realtime or spec.realtime
    rlog = logging.getLogger(f"hmpcc.robot.{rid}")
    controller = make_controller(rid, spec)
    views = LatestView()
    leave = threading.Event()
    world_gone = threading.Event()
    drops = proto.DropCounter(rlog)
    subs = subscriptions(keys, rid)

    def on_sense(sample: zenoh.Sample) -> None:
        try:
            view = proto.decode_sense(sample.payload.to_bytes())
        except proto.ProtocolError as e:
            drops.drop(e, str(sample.key_expr))
            return
        if view.robot != rid:
            drops.drop("sense: robot id differs from its key", str(sample.key_expr))
            return
        views.put(view)

    def on_control(sample: zenoh.Sample) -> None:
        try:
            c = proto.decode_control(sample.payload.to_bytes())
        except proto.ProtocolError as e:
            drops.drop(e, str(sample.key_expr))
            return
        if c.op == "leave":
            leave.set()
            views.put(None)
        elif c.op == "crash":  # `launch.py kill --hard` of a robot on another host
            os.kill(os.getpid(), signal.SIGKILL)

    def on_world(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            world_gone.set()
        else:
            world_gone.clear()

    def stop(signum, frame):
        leave.set()

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    served = 0
    with session.declare_subscriber(subs["sense"], on_sense), \
            session.declare_subscriber(subs["control"], on_control), \
            session.liveliness().declare_subscriber(subs["alive_world"], on_world, history=True), \
            session.declare_publisher(keys.cmd(rid)) as publisher, \
            session.liveliness().declare_token(keys.alive_robot(rid)):
        if not wait_alive(session, keys.alive_world, timeout=5.0):
            rlog.error("the world is not alive: stopping")
            return 1
        if announce is not None:
            announce(rid)
        rlog.info("joined as robot %d", rid)
        last_step = -1
        last_view_at = time.monotonic()
        silent_after = SILENT_TICKS * spec.dt
        while not leave.is_set() and not world_gone.is_set():
            view = views.take(timeout=0.1)
            if view is None:
                # silence counts only once the run has started: step 0 waits for the whole team
                if realtime and last_step >= 0 and time.monotonic() - last_view_at > silent_after:
                    rlog.warning("no view for %.1f s: stopping", silent_after)
                    break
                continue
            last_view_at = time.monotonic()
            if view.step <= last_step:
                continue  # a repeated or stale view
            last_step = view.step
            cmd = controller.step(view)
            publisher.put(proto.encode(cmd))
            served += 1
        if world_gone.is_set():
            rlog.info("the world's liveliness token is gone (run over or world down): stopping")
    rlog.info("robot %d leaves after %d commands (%d messages dropped)", rid, served, drops.total)
    return 0
