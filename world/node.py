"""The world process over Zenoh: the only module of `world` that opens a Zenoh session.

It drives the same `Simulation` and `RunRecorder` as the in-process loop; this module only turns
Zenoh samples into calls and back.  Threads: Zenoh callbacks only decode, check what a message
can be checked against alone, and hand events to the main loop through a queue (or, for `join`,
reserve an id under a lock); the main loop owns the simulation and time (lockstep or real time,
docs/design.md §3) and checks what needs the run's state (is this robot in the run, is this the
current step).  Every message that does not fit is dropped and counted by reason, never applied
and never fatal (docs/design.md §2, "Validation").

The handlers of raw payloads (`on_cmd`, `on_control`, `on_join`, `on_alive`) are what the Zenoh
callbacks call; tests call them directly with fuzzed payloads (tests/test_fuzz.py).

Commands are bound to the run and the membership: every start of the world draws a fresh
`instance` (in the map, `RobotSpec.instance`) and every join a fresh ticket (in the join reply
only); a command is kept only if it carries both, so a forged command (without the ticket) or
one recorded in an earlier run with the same run id is dropped, and lockstep keeps each
robot's first *valid* command of the current step.  A command over `command_limit` bytes is
dropped from its length alone, before it is decoded.
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import secrets
import signal
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from hmpcc.contract import protocol as proto
from hmpcc.contract.messages import Command
from hmpcc.contract.scenario import Scenario
from hmpcc.contract.scenario.limits import MAX_HORIZON, MAX_HUMANS
from world.membership import Busy, Membership
from world.recorder import RunRecorder, percentile
from world.sim import Simulation

log = logging.getLogger("hmpcc.world")

# how a robot left (summary.json robots_left): the op it was sent; "lost" when it went unasked
# (its process ended or was killed, or its link dropped); "missed_steps" when the world dropped it
LEFT_HOW = {"leave": "left", "crash": "killed"}
# steps a request to leave may come after the robot's token has gone and still say how it left
LATE_REQUEST_STEPS = 10
START_REPORT_EVERY = 2.0  # [s] how often the start wait says who is in
START_GIVE_UP = 3.0  # [s] the start wait ends this long after every robot that had joined is gone


class WorldNode:
    """Serves one run.  `run()` returns the summary (also written to `out`).

    `stop_requested`: an event that ends the run when set (a signal handler installed before
    the node existed may hold one already).  `progress(step, steps, row)` after every step;
    `status(text)` while step 0 waits.
    """

    def __init__(self, session: zenoh.Session, scenario: Scenario, out: str | Path | None,
                 run_id: str, *, realtime: bool = False, record_plans: bool = False,
                 start_timeout: float = 120.0, step_timeout: float = 60.0,
                 progress=None, unbounded: bool = False,
                 stop_requested: threading.Event | None = None, status=None,
                 keep_going: bool = False):
        self.session = session
        self.scenario = scenario
        self.keys = proto.keys(run_id)
        self.realtime = realtime
        self.start_timeout = start_timeout
        self.step_timeout = step_timeout
        self.progress = progress
        self.status = status  # status(text): what the start wait says (None: quiet)
        self.start_failure = ""
        self.unbounded = unbounded  # run until stopped (Ctrl-C, `stop`), whatever the duration
        self.keep_going = keep_going  # a robot's controller error does not end the run
        self.sim = Simulation(scenario)
        self.nu = self.sim.dynamics.nu
        self.instance = secrets.randbits(63) or 1  # this start of the world (0 means none)
        self.spec = dataclasses.replace(self.sim.spec(), realtime=realtime,
                                        instance=self.instance)
        self.cmd_limit = proto.command_limit(scenario.controller.horizon, scenario.humans.count)
        self.spec_bytes = proto.encode(self.spec)
        self.rec = RunRecorder(out, self.sim, record_plans=record_plans,
                               background_metrics=realtime, on_metrics=self._publish_metrics)
        self.drops = proto.DropCounter(log)
        self.events: queue.Queue = queue.Queue()
        self.members = Membership(self.sim, self.drops)
        self.lock = self.members.lock  # guards sim.robots against the join callbacks
        self.last_solve_ms: dict[int, float] = {}
        self.robot_drops: dict[int, dict] = {}  # each robot's own drops, from its commands
        self.left: list[dict] = []
        self.asked: dict[int, str] = {}  # robot -> the last op it was sent ("leave", "crash")
        self.stop_requested = stop_requested if stop_requested is not None else threading.Event()
        self.late = 0
        self.stopped_for_silence = 0
        self.misses: dict[int, int] = {}  # lockstep: consecutive missed steps per robot
        self.latest: dict[int, Command] = {}  # real time: the newest command per robot
        self.tick_ms: list[float] = []  # [ms] the world's own work of each tick (not its waits)

    # -- handlers of raw payloads (Zenoh threads): decode, check, hand over -------------------

    def on_cmd(self, key: str, payload) -> None:
        """Decode and check a robot's command, then queue it for the loop (else drop it)."""
        cmd = self.drops.decoded(self._decode_command, payload, key)
        if cmd is None:
            return
        problem = self._misfit(key, cmd)
        if problem is not None:
            self.drops.drop(problem, key)
            return
        self.events.put(("cmd", cmd))

    def _decode_command(self, payload) -> Command:
        return proto.decode_command(payload, self.cmd_limit)

    def _misfit(self, key: str, cmd: Command) -> str | None:
        """Why a decoded command cannot be a command of this run (a bounded set of reasons)."""
        if proto.parse_robot_id(key) != cmd.robot:
            return "cmd: robot id differs from its key"
        if cmd.instance != self.instance:
            return "cmd: not of this run's instance"
        if len(cmd.u) != self.nu:
            return "cmd.u: not the model's number of inputs"
        if len(cmd.plan) > MAX_HORIZON or cmd.prediction_means.shape[1] > MAX_HORIZON:
            return "cmd: plan or prediction longer than the horizon limit"
        if len(cmd.prediction_ids) > MAX_HUMANS:
            return "cmd: more predicted humans than the limit"
        return None

    def on_control(self, key: str, payload) -> None:
        """Act on a control payload for the world (stop, kill); drop any other op."""
        c = self.drops.decoded(proto.decode_control, payload, key)
        if c is None:
            return
        if c.op == "stop":
            self.stop_requested.set()
        elif c.op == "kill":
            self.events.put(("kill", c.robot))
        else:
            self.drops.drop("control: not an op for the world", key)

    def _robot_control_sample(self, sample: zenoh.Sample) -> None:
        """What the tools asked a robot (`launch.py kill`), so robots_left can say how it went."""
        try:
            c = proto.decode_control(sample.payload.to_bytes())
        except proto.ProtocolError:
            return  # the robot itself counts it
        rid = proto.parse_robot_id(str(sample.key_expr))
        if rid is not None and c.op in LEFT_HOW:
            self.events.put(("asked", (rid, c.op)))

    def on_join(self, payload, as_id: int | None = None) -> bytes:
        """The reply to a `world/join` query (`as_id`: one on ``world/join/<as_id>``)."""
        try:
            req = proto.decode_join_request(payload)
        except proto.ProtocolError as e:
            self.drops.drop(e, self.keys.join)
            return proto.encode(proto.ErrorReply(f"bad join request: {e}"))
        try:
            rid, state, ticket = self.members.reserve(req, as_id)
        except Busy as e:
            return proto.encode(proto.ErrorReply(str(e), retry=True))
        except ValueError as e:
            return proto.encode(proto.ErrorReply(str(e)))
        log.info("join: robot %d (host %.80r) at %s", rid, req.host or "?", np.round(state, 3))
        return proto.encode(proto.JoinReply(robot=rid, state=state, spec=self.spec,
                                            ticket=ticket))

    def on_alive(self, key: str, alive: bool) -> None:
        """Queue a robot's liveliness change (its token appeared or went)."""
        rid = proto.parse_robot_id(key)
        if rid is None:
            self.drops.drop("alive: not a robot id", key)
            return
        self.events.put(("alive" if alive else "dead", rid))

    # -- the Zenoh callbacks ------------------------------------------------------------------

    def _cmd_sample(self, sample: zenoh.Sample) -> None:
        self.on_cmd(str(sample.key_expr), sample.payload.to_bytes())

    def _control_sample(self, sample: zenoh.Sample) -> None:
        self.on_control(str(sample.key_expr), sample.payload.to_bytes())

    def _alive_sample(self, sample: zenoh.Sample) -> None:
        self.on_alive(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    def _map_query(self, query: zenoh.Query) -> None:
        query.reply(self.keys.map, self.spec_bytes)

    def _join_query(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        query.reply(self.keys.join, self.on_join(payload))

    def _join_as_query(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        rid = proto.parse_robot_id(key, self.keys.run)
        if rid is None:  # world/join/* with a wildcard or a non-id: no id to join as
            self.drops.drop("join: not a robot id", key[:80])
            return
        payload = query.payload.to_bytes() if query.payload is not None else b""
        query.reply(key, self.on_join(payload, as_id=rid))

    # -- main loop ----------------------------------------------------------------------------

    def _take_command(self, cmd: Command, commands: dict[int, Command] | None) -> None:
        """Keep a command if it answers what the world asked, else drop it with the reason.

        Lockstep: only the current step's, and the first one wins (a copy or a forgery for any
        other step cannot replace it).  Real time: the newest one that is not ahead of the
        world (a forged far-future step cannot become a robot's newest for the rest of the run).
        """
        r = cmd.robot
        if r not in self.sim.robots:
            self.drops.drop("cmd: robot not in the run")
            return
        if cmd.ticket != self.members.ticket(r):
            self.drops.drop("cmd: without the ticket of the robot's membership")
            return
        if self.realtime:
            if cmd.step > self.sim.step:
                self.drops.drop("cmd: step ahead of the world")
                return
            old = self.latest.get(r)
            if old is not None and cmd.step <= old.step:
                self.drops.drop("cmd: not newer than the robot's last")
                return
            self.latest[r] = cmd
        else:
            if commands is None or cmd.step != self.sim.step:
                self.drops.drop("cmd: not the current step")
                return
            if r in commands:
                self.drops.drop("cmd: a second command for this step")
                return
            commands[r] = cmd
        self.last_solve_ms[r] = cmd.stats.solve_ms
        if cmd.stats.dropped:
            self.robot_drops[r] = cmd.stats.dropped

    def _handle(self, event, commands: dict[int, Command] | None) -> None:
        kind, value = event
        if kind == "cmd":
            self._take_command(value, commands)
        elif kind == "alive":
            if not self.members.arrived(value):
                self._tell_dropped(value)  # a token without a reservation: join again
        elif kind == "dead":
            with self.lock:
                p = self.members.pending.pop(value, None)
                removed = self.sim.remove_robot(value)
                if (p is not None or removed) and not self.members.started \
                        and value < self.scenario.robots.count:
                    self.members.free_slot(value)  # a slot robot gone before step 0: free again
                elif removed:
                    how = LEFT_HOW.get(self.asked.pop(value, ""), "lost")
                    self.left.append({"robot": value, "step": self.sim.step, "how": how})
        elif kind == "asked":
            rid, op = value
            gone = next((e for e in reversed(self.left) if e["robot"] == rid), None)
            if gone is not None and gone["how"] == "lost" \
                    and self.sim.step - gone["step"] <= LATE_REQUEST_STEPS:
                # its token's end overtook the request it left on (separate callbacks)
                gone["how"] = LEFT_HOW[op]
            else:
                self.asked[rid] = op
        elif kind == "kill" and value is not None:
            self.asked[value] = "leave"
            self.session.put(self.keys.robot_control(value),
                             proto.encode(proto.Control(op="leave", robot=value)))

    def _tell_dropped(self, rid: int) -> None:
        self.session.put(self.keys.robot_control(rid),
                         proto.encode(proto.Control(op="dropped", robot=rid)))

    def handle_events(self, commands=None, timeout: float | None = None) -> None:
        """Handle every queued event (commands into `commands`, joins, deaths, kills);
        wait up to `timeout` [s] for the first one.  Public for the fuzz harness, which
        drives the loop's steps itself."""
        self.members.expire()
        try:
            event = self.events.get(timeout=timeout) if timeout else self.events.get_nowait()
        except queue.Empty:
            return
        self._handle(event, commands)
        while True:
            try:
                self._handle(self.events.get_nowait(), commands)
            except queue.Empty:
                return

    def _wait_for_team(self) -> bool:
        """Step 0 waits until every scenario robot is in (False on timeout or stop, or once
        every robot that had joined is gone: the start can no longer complete by itself).

        Every START_REPORT_EVERY s it says (`status`) how many robots it has and expects.
        """
        now = time.monotonic()
        deadline = now + self.start_timeout
        report = now + START_REPORT_EVERY
        gone_since = None
        while now < deadline and not self.stop_requested.is_set():
            self.handle_events(timeout=0.05)
            if self.members.start_if_complete():
                return True
            now = time.monotonic()
            if self.members.all_gone():
                gone_since = now if gone_since is None else gone_since
                if now - gone_since >= START_GIVE_UP:
                    self.start_failure = "every robot that had joined is gone"
                    return False
            else:
                gone_since = None
            if now >= report and self.status is not None:
                self.status(f"waiting for step 0: {self.members.missing_slots()}")
                report = now + START_REPORT_EVERY
        self.start_failure = f"step 0 never came within {self.start_timeout:.0f} s"
        return False

    def _publish_views(self) -> None:
        for rid, view in self.sim.sense_all().items():
            self.session.put(self.keys.sense(rid), proto.encode(view))

    def _publish_state(self) -> None:
        ids, states = self.sim.robot_arrays()
        c = self.sim.crowd
        self.session.put(self.keys.state, proto.encode(proto.WorldState(
            step=self.sim.step, t=self.sim.t, robot_ids=ids, robot_states=states,
            human_ids=c.ids, humans=c.xy, human_headings=c.heading,
            solve_ms=np.array([self.last_solve_ms.get(int(r), -1.0) for r in ids]))))

    def _publish_metrics(self, row: dict, record) -> None:
        """A metrics row, once written (real time: on the recorder's metrics thread)."""
        run = record.safety
        fails = tuple(proto.FailureRecord(f.step, f.robot, f.kind, f.other)
                      for f in run["failures"])
        self.session.put(self.keys.metrics, proto.encode(proto.Metrics(
            step=record.step, t=record.t, H=row["H"], E=row["E"], Hr=row["Hr"],
            min_robot_robot=run["min_robot_robot"], min_robot_human=run["min_robot_human"],
            min_robot_obstacle=run["min_robot_obstacle"], success=run["success"],
            safe=run["safe"], failures=fails)))

    def _lockstep_step(self) -> dict[int, Command]:
        """Publish views of the current step and wait for every live robot's command."""
        step = self.sim.step
        self._publish_views()
        commands: dict[int, Command] = {}
        deadline = time.monotonic() + self.step_timeout
        while not self.stop_requested.is_set():
            waiting = [r for r in self.sim.robots if r not in commands]
            if not waiting:
                break
            if time.monotonic() > deadline:
                log.warning("step %d: no command from robots %s in %.0f s", step, waiting,
                            self.step_timeout)
                self.rec.missed += len(waiting)
                for r in waiting:
                    self.misses[r] = self.misses.get(r, 0) + 1
                break
            self.handle_events(commands, timeout=0.05)
        for r in commands:
            self.misses.pop(r, None)
        return commands

    def drop_silent_robots(self) -> None:
        """Lockstep: drop every robot that missed `runtime.missed_steps` steps in a row, and
        tell it so (it joins again as a new member if it still lives)."""
        limit = self.scenario.runtime.missed_steps
        for r in sorted(r for r, n in self.misses.items() if n >= limit):
            del self.misses[r]
            with self.lock:
                removed = self.sim.remove_robot(r)
            if removed:
                log.warning("robot %d dropped: it missed %d steps in a row", r, limit)
                self.left.append({"robot": r, "step": self.sim.step, "how": "missed_steps"})
                self._tell_dropped(r)

    def run(self) -> dict | None:
        """Serve the run to its end; the summary, or None if step 0 never came."""
        k = self.keys
        s = self.session
        with s.liveliness().declare_token(k.alive_world), \
                s.declare_queryable(k.map, self._map_query), \
                s.declare_queryable(k.join, self._join_query), \
                s.declare_queryable(k.join_as_any, self._join_as_query), \
                s.declare_subscriber(k.cmd_any, self._cmd_sample), \
                s.declare_subscriber(k.world_control, self._control_sample), \
                s.declare_subscriber(f"{k.prefix}/robot/*/control", self._robot_control_sample), \
                s.liveliness().declare_subscriber(k.alive_robot_any, self._alive_sample,
                                                  history=True):
            if not self._wait_for_team():
                if self.stop_requested.is_set():
                    log.warning("stopped before step 0")
                    return self.rec.finish(self.runtime_summary(0.0, 0))
                log.error("%s: %s", self.start_failure, self.members.missing_slots())
                return None
            try:
                summary = self._loop()
            except OSError as e:  # a full disk: one line, and what can still be written
                log.error("the world stopped at step %d: %s", self.sim.step, e)
                self._finish_failed(str(e))
                raise
            except Exception as e:
                log.exception("the world failed at step %d", self.sim.step)
                self._finish_failed(f"{type(e).__name__}: {e}")
                raise
        return summary

    def _finish_failed(self, error: str) -> None:
        """Write what is known with ``complete: false`` (as much as the disk still takes)."""
        try:
            self.rec.finish({**self.runtime_summary(0.0, 0), "error": error}, complete=False)
        except OSError as e:
            log.error("%s", e)

    def runtime_summary(self, wall: float, robot_steps: int) -> dict:
        """The summary keys of the distributed runtime (docs/design.md §8), for a run of
        `wall` [s] and `robot_steps` robot-steps (the `extra` of `RunRecorder.finish`)."""
        return {
            "mode": "realtime" if self.realtime else "lockstep",
            "wall_s": wall,
            "wall_ms_per_robot_step": 1e3 * wall / max(robot_steps, 1),
            "robots_left": self.left,
            "robot_ticks": robot_steps,
            "late_commands": self.late,
            "stopped_for_silence": self.stopped_for_silence,
            "dropped_messages": {"world": self.drops.counts,
                                 "robots": {str(r): dict(d)
                                            for r, d in sorted(self.robot_drops.items())}},
            "interrupted": self.stop_requested.is_set(),
            "world": {"tick_ms_p50": percentile(self.tick_ms, 50),
                      "tick_ms_p99": percentile(self.tick_ms, 99),
                      "tick_ms_max": max(self.tick_ms, default=0.0),
                      "metrics_waits": self.rec.metrics_waits},
        }

    def _loop(self) -> dict:
        wall0 = time.perf_counter()
        steps = None if self.unbounded else self.scenario.steps
        self._publish_state()
        row = self.rec.record_state()
        tick0 = time.monotonic()
        robot_steps = 0
        while (steps is None or self.sim.step < steps) and not self.stop_requested.is_set() \
                and not self._failed():
            if self.realtime:
                commands = self._realtime_inputs(tick0)
            else:
                commands = self._lockstep_step()
            began = time.perf_counter()
            fresh = {r: c for r, c in commands.items() if c.step == self.sim.step}
            self.rec.record_commands(self.sim.step, fresh)
            robot_steps += len(self.sim.robots)
            self.sim.advance({r: c.u for r, c in commands.items() if r in self.sim.robots})
            self.drop_silent_robots()
            self.handle_events()  # joins and deaths take effect between steps
            if self.realtime:
                self._publish_views()  # first: every ms here is a ms less for the robots
            self._publish_state()
            row = self.rec.record_state()
            self.tick_ms.append(1e3 * (time.perf_counter() - began))
            if self.progress is not None:
                self.progress(self.sim.step, steps, row)
        return self.rec.finish(self.runtime_summary(time.perf_counter() - wall0, robot_steps))

    def _failed(self) -> bool:
        """A robot's controller raised (its command said so) and the run is not to go on: it
        ends after the step that recorded it, as the in-process loop does."""
        return bool(self.rec.controller_errors) and not self.keep_going

    def _realtime_inputs(self, tick0: float) -> dict[int, Command]:
        """Real time: sleep to the next tick, then the newest command per robot (DESIGN §3).

        A command answering the current step applies now; an older one is kept for at most
        `late_ticks` ticks, after which the robot is stopped (no command: the world's stop input).
        Every robot-tick without a command of the current step counts as late, and every one
        the robot is stopped for as stopped for silence, from step 0 on: a robot that never
        commands counts at every tick.
        """
        latest = self.latest
        if self.sim.step == 0 and not latest:
            self._publish_views()
        target = tick0 + (self.sim.step + 1) * self.sim.dt
        while True:
            left = target - time.monotonic()
            if left <= 0:
                break
            self.handle_events(None, timeout=min(left, 0.02))
        step = self.sim.step
        late_ticks = self.scenario.controller.late_ticks
        chosen = {}
        for r in list(self.sim.robots):
            c = latest.get(r)  # None: the robot has not commanded yet (it is stopped)
            if c is None or c.step < step:
                self.late += 1
            if c is None or step - c.step > late_ticks:
                self.stopped_for_silence += 1
                continue
            chosen[r] = c
        for r in [r for r in latest if r not in self.sim.robots]:
            del latest[r]
        return chosen


def install_signal_handlers(stop: threading.Event) -> None:
    """Ctrl-C, SIGTERM and SIGHUP end the run cleanly: outputs written, token withdrawn.

    Installed first thing by `python -m world`, so a signal that comes while the process still
    starts (imports, the session) ends it cleanly too.
    """
    def on_signal(signum, frame):
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, on_signal)
