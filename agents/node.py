"""A robot process over Zenoh: the only Zenoh code of agents/ (besides `hmpcc.transport.zenoh_io`).

join (query) → map in the reply → liveliness token → for every `sense` sample: controller.step →
`cmd`.  It subscribes to its own keys only (`robot/<id>/sense`, `robot/<id>/control`) and watches
the world's liveliness token: when that token goes and does not come back within
`REJOIN_GRACE`, the robot stops and exits.

A view or control that does not fit this robot (another robot's, a state of the wrong size, an
obstacle that is no convex polygon, a step it answered already or one absurdly far ahead) is
dropped and counted, never applied and never fatal.  A controller that raises on a view is a
failure of the run, not of a message: the robot sends the stop input with the exception's text in
``stats.error`` (`agents.controller.error_command`), and the world records it and ends the run
(docs/design.md §7).  The counts travel in the commands' stats (`SolverStats.dropped`), so
the world's summary.json has them.  A robot that was dropped from the run while it still
lives — its link was lost (SIGSTOP, a short partition: the world's token went and came back) or
it missed too many lockstep steps (the world says `dropped`) — joins again as a new member
(docs/design.md §3).

Every command carries the run's instance (from the map) and the membership's ticket (from the
join reply), which the world checks (docs/design.md §2).  A robot with its own certificate
(``--robot-id I``) joins as id I only, on ``world/join/I``, every time.

`RobotNode` is one membership without Zenoh: its handlers of raw payloads (`on_sense`,
`on_control`) and `answer` are what the callbacks and the loop call, and what
tests/test_fuzz.py calls directly.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import signal
import socket
import threading
import time

import numpy as np
import zenoh

from agents.controller import error_command, make_controller
from hmpcc.contract import protocol as proto
from hmpcc.contract.messages import Command, RobotSpec, SensedView
from hmpcc.contract.scenario.limits import MAX_COORD
from hmpcc.model.dynamics import make_dynamics
from hmpcc.model.polygons import is_convex_ring, valid_polygon
from hmpcc.transport.zenoh_io import get_one, wait_alive

log = logging.getLogger("hmpcc.robot")

SILENT_TICKS = 10  # real time: this many ticks without a view is a fault (the world is gone)
MAX_STEP_JUMP = 10_000  # a view this many steps past the last answered one is refused
RESYNC_VIEWS = 2  # consecutive older views, one step apart, that reset the last answered step
MAX_CONTROLLER_FAILURES = 3  # consecutive views the controller fails on before the robot quits
# [m] a neighbour closer than this leaves no bisector to cut the cell with (GEOS fails on the
# sliver; fuzzed); robots are never this close (each is a disk of radius > 0)
MIN_NEIGHBOR_GAP = 1e-6
REJOIN_GRACE = 1.5  # [s] after losing the world's token, how long to wait for it to come back
# [s] how often a robot waiting for a view wakes to look at its events (a signal, silence):
# 0.1 s cost 3.2 ms of CPU per second per idle robot, 0.5 s 1.9 ms (measured once), which 50
# robots on 2 cores feel; events of the run itself (leave, dropped, the world lost) wake it at once
IDLE_WAKE = 0.5


class LatestView:
    """A ring channel of one: the newest view wins (DESIGN STYLE 8)."""

    def __init__(self):
        self._cv = threading.Condition()
        self._view = None

    def put(self, view) -> None:
        """Replace the waiting view by `view` (None wakes the taker)."""
        with self._cv:
            self._view = view
            self._cv.notify()

    def take(self, timeout: float):
        """The newest view, waiting up to `timeout` [s] for one; None if none came."""
        with self._cv:
            if self._view is None:
                self._cv.wait(timeout)
            view, self._view = self._view, None
            return view


class StepGate:
    """Which views a robot answers, by step: each step once, never one far ahead.

    The world's steps only go up, so a view older than the last answered one is stale.  In
    lockstep (`lockstep`) the world publishes every step and waits for the robot, so the only
    view to answer is the one after the last answered; in real time a robot may skip ticks,
    so any later step within `MAX_STEP_JUMP` will do.  A view refused for its step is one
    the world did not send this membership, except when the robot's own sequence broke (a
    forgery got answered, or the robot fell behind by more than a step): then `RESYNC_VIEWS`
    refused views in a row, one step apart, take over (so a forged step can cost a robot a step
    or two, never the run).
    """

    def __init__(self, lockstep: bool = False):
        self.lockstep = lockstep
        self.last: int | None = None  # the last answered step
        self._run: list[int] = []  # the run of refused views seen since, one step apart
        self._lock = threading.Lock()  # refuse runs on Zenoh's thread, answered on the loop's

    def refuse(self, step: int) -> str | None:
        """None to answer a view of `step`, else why not (a drop reason)."""
        with self._lock:
            if self.last is None:
                return None
            if step == self.last:
                return "sense: step already answered"
            if step > self.last:
                if self.lockstep and step != self.last + 1:
                    why = "sense: not the next step (lockstep)"
                elif step - self.last > MAX_STEP_JUMP:
                    why = "sense: step too far ahead"
                else:
                    return None
            else:
                why = "sense: older than the last answered step"
            if self._run and step != self._run[-1] + 1:
                self._run = []
            self._run.append(step)
            if len(self._run) >= RESYNC_VIEWS:
                return None
            return why

    def answered(self, step: int) -> None:
        """Record `step` as the last answered one."""
        with self._lock:
            self.last = step
            self._run = []


class ControllerUnbuilt(RuntimeError):
    """The controller the map names could not be built for this robot (its constructor raised,
    or `make_controller` refused it): the process ends with `proto.EXIT_NO_CONTROLLER`."""


class ControllerBroken(RuntimeError):
    """The controller failed on MAX_CONTROLLER_FAILURES views in a row: a fault, not a message."""


def _pieces_problem(view: SensedView, known: set[bytes]) -> str | None:
    """Why the sensed obstacle pieces are not the convex polygons the world sends, if not.

    `known`: the bytes of pieces already found good (a robot sees the same few again and again).
    """
    for piece in view.obstacles:
        key = piece.tobytes()
        if key in known:
            continue
        closed = np.concatenate([piece, piece[:1]])
        try:
            valid_polygon(piece, "piece")
        except ValueError:
            return "sense.obstacles: not a valid polygon"
        if not is_convex_ring(closed):
            return "sense.obstacles: not a convex polygon"
        if len(known) > 4096:
            known.clear()
        known.add(key)
    return None


class RobotNode:
    """One membership of a robot process in a run: id, controller, channels, counters;
    `ticket`: the membership's secret from the join reply, carried by every command with the
    run's `spec.instance`."""

    def __init__(self, robot: int, spec: RobotSpec, ticket: int = 0):
        self.robot = robot
        self.spec = spec
        self.ticket = ticket
        self.log = logging.getLogger(f"hmpcc.robot.{robot}")
        self.nx = make_dynamics(spec.dynamics).nx
        self.controller = make_controller(robot, spec)
        self.views = LatestView()
        self.gate = StepGate(lockstep=not spec.realtime)
        self.drops = proto.DropCounter(self.log)
        self.leave = threading.Event()  # told to leave, or a signal
        self.dropped = threading.Event()  # the world dropped this membership
        self.world_lost = threading.Event()  # the world's token went (latched)
        self.failures = 0  # consecutive views the controller failed on
        self.controller_errors = 0  # views the controller raised on (each told to the world)
        self._good_pieces: set[bytes] = set()
        self.last_state: np.ndarray | None = None
        self.served = 0

    def on_sense(self, key: str, payload) -> None:
        """Decode and check a sense payload, then hand the view to the loop (else drop it)."""
        view = self.drops.decoded(proto.decode_sense, payload, key)
        if view is None:
            return
        # the step is checked here too, so that a view refused for its step never takes the
        # place of the world's own view waiting in the channel of one
        problem = self._misfit(view) or self.gate.refuse(view.step)
        if problem is not None:
            self.drops.drop(problem, key)
            return
        self.views.put(view)

    def _misfit(self, view: SensedView) -> str | None:
        if view.robot != self.robot:
            return "sense: robot id differs from its key"
        if len(view.state) != self.nx:
            return "sense.state: not the model's state size"
        arrays = (view.state, view.neighbors, view.humans, view.circles, *view.obstacles)
        if max((float(np.abs(a).max()) for a in arrays if a.size), default=0.0) > MAX_COORD:
            return "sense: a value beyond the coordinate limit"
        if len(view.neighbors) and \
                np.hypot(*(view.neighbors - view.state[:2]).T).min() < MIN_NEIGHBOR_GAP:
            return "sense: a neighbour on the robot's own position"
        return _pieces_problem(view, self._good_pieces)

    def on_control(self, key: str, payload) -> None:
        """Act on a control payload for this robot (leave, ...); drop one for another robot."""
        c = self.drops.decoded(proto.decode_control, payload, key)
        if c is None:
            return
        if c.robot is not None and c.robot != self.robot:
            self.drops.drop("control: for another robot", key)
        elif c.op == "leave":
            self.leave.set()
            self.views.put(None)
        elif c.op == "dropped":
            self.dropped.set()
            self.views.put(None)
        elif c.op == "crash":  # `launch.py kill --hard` of a robot on another host
            os.kill(os.getpid(), signal.SIGKILL)
        else:
            self.drops.drop("control: not an op for a robot", key)

    def on_world(self, alive: bool) -> None:
        """The world's liveliness token changed: when it went, wake the loop to end."""
        if not alive:
            self.world_lost.set()
            self.views.put(None)

    def answer(self, view: SensedView) -> bytes | None:
        """The encoded command for a view `on_sense` took, or None when the view is dropped
        (with the reason)."""
        if view.step == self.gate.last:  # a copy taken while the first one was being answered
            self.drops.drop("sense: step already answered")
            return None
        raised = False
        try:
            try:
                cmd = self.controller.step(view)
            except Exception as e:  # noqa: BLE001 - told to the world, which fails the run
                raised = True
                self.controller_errors += 1
                if self.controller_errors == 1:
                    self.log.exception("step %d: the controller raised; telling the world",
                                       view.step)
                cmd = error_command(view, self.spec, e)
            if not (np.isfinite(cmd.u).all() and np.isfinite(cmd.plan).all()):
                raise ValueError("a non-finite input or plan")
            payload = proto.encode(self._with_drops(cmd))
        except Exception as e:  # a command that cannot be sent as it is
            self.gate.answered(view.step)  # its step is over: in lockstep the next one follows
            self.failures += 1
            if self.drops.drop("sense: the controller failed on this view") == 1:
                self.log.exception("step %d: the controller failed", view.step)
            if self.failures >= MAX_CONTROLLER_FAILURES:
                raise ControllerBroken(f"the controller failed on {self.failures} views in a "
                                       f"row, the last with {type(e).__name__}: {e}") from e
            return None
        self.failures = self.failures + 1 if raised else 0
        self.gate.answered(view.step)
        self.last_state = view.state
        self.served += 1
        return payload

    def _with_drops(self, cmd: Command) -> Command:
        """The command with this membership's binding (instance, ticket) and drop counts."""
        counts = self.drops.counts
        stats = dataclasses.replace(cmd.stats, dropped=counts) if counts else cmd.stats
        return dataclasses.replace(cmd, stats=stats, instance=self.spec.instance,
                                   ticket=self.ticket)

    def rejoin_pose(self) -> list[float] | None:
        """Where this robot is, to ask for when it joins again ([x, y, theta] or [x, y])."""
        if self.last_state is None:
            return None
        x = self.last_state
        return [float(x[0]), float(x[1]), float(x[2])] if self.nx == 3 else [float(x[0]),
                                                                                 float(x[1])]


def subscriptions(keys: proto.Keys, robot: int) -> dict[str, str]:
    """Every key expression a robot process subscribes to (data and liveliness), by role.

    The node declares exactly these; a test checks they are the robot's own keys.
    """
    return {"sense": keys.sense(robot), "control": keys.robot_control(robot),
            "alive_world": keys.alive_world}


def join(session: zenoh.Session, keys: proto.Keys, at=None, timeout: float = 30.0,
         stop: threading.Event | None = None, as_id: int | None = None):
    """Ask the world for an id (`as_id`: that id only, on ``world/join/<as_id>``); JoinReply,
    or raises ConnectionError / ValueError.

    A refusal for now (``retry``: every slot reserved, too many joins pending) is asked again
    until `timeout` [s] (or until `stop` is set).
    """
    where = keys.join if as_id is None else keys.join_as(as_id)
    req = proto.JoinRequest(at=None if at is None else np.asarray(at, float),
                            host=f"{socket.gethostname()}:{os.getpid()}")
    deadline = time.monotonic() + timeout
    busy = None
    while True:
        payload = get_one(session, where, proto.encode(req), timeout=2.0)
        if payload is not None:
            try:
                reply = proto.decode_join_reply(payload)
            except proto.ProtocolError as e:
                raise ValueError(f"the world's join reply is not valid: {e}") from None
            if isinstance(reply, proto.JoinReply):
                return reply
            if not reply.retry:
                raise ValueError(f"the world refused to let this robot join: {reply.error}")
            busy = reply.error
        if time.monotonic() > deadline or (stop is not None and stop.is_set()):
            if busy is not None:
                raise ConnectionError(f"the world kept refusing for now: {busy}")
            raise ConnectionError(f"no world answered on {where} within {timeout:.0f} s")
        time.sleep(0.2 if busy is None else 0.5)


def _serve(session: zenoh.Session, keys: proto.Keys, node: RobotNode, realtime: bool,
           stop: threading.Event, announce) -> str:
    """Serve one membership; why it ended: "stop", "leave", "dropped", "world", "silent"."""
    rlog, rid = node.log, node.robot
    subs = subscriptions(keys, rid)

    def on_sense(sample: zenoh.Sample) -> None:
        node.on_sense(str(sample.key_expr), sample.payload.to_bytes())

    def on_control(sample: zenoh.Sample) -> None:
        node.on_control(str(sample.key_expr), sample.payload.to_bytes())

    def on_world(sample: zenoh.Sample) -> None:
        node.on_world(sample.kind == zenoh.SampleKind.PUT)

    with session.declare_subscriber(subs["sense"], on_sense), \
            session.declare_subscriber(subs["control"], on_control), \
            session.liveliness().declare_subscriber(subs["alive_world"], on_world, history=True), \
            session.declare_publisher(keys.cmd(rid)) as publisher, \
            session.liveliness().declare_token(keys.alive_robot(rid)):
        if not wait_alive(session, keys.alive_world, timeout=15.0):
            rlog.error("the world is not alive: stopping")
            return "world"
        if announce is not None:
            announce(rid)
        rlog.info("joined as robot %d", rid)
        last_view_at = time.monotonic()
        silent_after = SILENT_TICKS * node.spec.dt
        while True:
            for why, event in (("stop", stop), ("leave", node.leave), ("dropped", node.dropped),
                               ("world", node.world_lost)):
                if event.is_set():
                    return why
            view = node.views.take(timeout=IDLE_WAKE)
            if view is None:
                # silence counts only once the run has started: step 0 waits for the whole team
                if realtime and node.gate.last is not None \
                        and time.monotonic() - last_view_at > silent_after:
                    rlog.warning("no view for %.1f s: stopping", silent_after)
                    return "silent"
                continue
            last_view_at = time.monotonic()
            payload = node.answer(view)
            if payload is not None:
                publisher.put(payload)


def _world_comes_back(session: zenoh.Session, keys: proto.Keys, stop: threading.Event) -> bool:
    """Whether the world's token is (again) alive within REJOIN_GRACE; False at once on `stop`.

    A lost link shows as the token going, then coming back when the session reconnects.
    """
    deadline = time.monotonic() + REJOIN_GRACE
    if stop.wait(0.2):
        return False
    while time.monotonic() < deadline:
        if stop.is_set():
            return False
        if wait_alive(session, keys.alive_world, timeout=0.25):
            return not stop.is_set()
    return False


def run_robot(session: zenoh.Session, run_id: str, *, at=None, realtime: bool = False,
              join_timeout: float = 30.0, announce=None, stop: threading.Event | None = None,
              robot_id: int | None = None) -> int:
    """Join the run and serve it until the world goes or we are told to leave; exit code.

    `robot_id`: join as that id only, every time (a robot with its own certificate).
    `stop`: set by the caller's signal handlers; None installs handlers for SIGINT and SIGTERM
    here.  A membership the world dropped is followed by a new join (a new id), at the pose the
    robot was at if it is free, else at any free pose.  The first join's refusal raises
    (ConnectionError, ValueError); a later one ends the process with code 1.
    """
    keys = proto.keys(run_id)
    if stop is None:
        stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda signum, frame: stop.set())
    first = True
    while True:
        try:
            reply = join(session, keys, at, join_timeout, stop, as_id=robot_id)
        except (ConnectionError, ValueError) as e:
            if first:
                raise
            if isinstance(e, ValueError) and at is not None:
                at = None  # the pose it was at is taken: any free pose will do
                continue
            log.error("could not join again: %s", e)
            return 1
        first = False
        try:
            node = RobotNode(reply.robot, reply.spec, reply.ticket)
        except Exception as e:  # noqa: BLE001 - the user's constructor: say so, end
            log.exception("robot %d: building the controller failed", reply.robot)
            raise ControllerUnbuilt(f"the controller {reply.spec.controller.kind!r} could not be "
                                    f"built: {type(e).__name__}: {e}") from e
        try:
            why = _serve(session, keys, node, realtime or reply.spec.realtime, stop, announce)
        except ControllerBroken as e:
            node.log.error("%s: leaving the run", e)
            return 1
        finally:
            node.log.info("robot %d leaves after %d commands (%d messages dropped)", node.robot,
                          node.served, node.drops.total)
        if why in ("stop", "leave"):
            return 0
        if why != "dropped" and not _world_comes_back(session, keys, stop):
            node.log.info("the world's liveliness token is gone (run over or world down): "
                          "stopping")
            return 0
        node.log.warning("dropped from the run (%s) while the world lives: joining again",
                         "it missed steps" if why == "dropped" else "its link was lost")
        announce = None  # `launch.py add` reads one line: the first join's
        at = node.rejoin_pose()
