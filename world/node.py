"""The world process over Zenoh: the only module of `world` that opens a Zenoh session.

It drives the same `Simulation` and `RunRecorder` as the in-process loop; this module only turns
Zenoh samples into calls and back.  Threads: Zenoh callbacks only decode and hand events to the
main loop through a queue (or, for `join`, reserve an id under a lock); the main loop owns the
simulation and time (lockstep or real time, DESIGN §3).
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from hmpcc.contract import protocol as proto
from hmpcc.contract.messages import Command
from hmpcc.contract.scenario import Scenario
from world.recorder import RunRecorder
from world.sim import Simulation

log = logging.getLogger("hmpcc.world")

JOIN_TOKEN_TIMEOUT = 15.0  # [s] a reserved id is released if its liveliness token never shows
# how a robot left (summary.json robots_left): the op it was sent; "lost" when it went unasked
# (its process ended or was killed, or its link dropped)
LEFT_HOW = {"leave": "left", "crash": "killed"}


@dataclass(slots=True)
class _Pending:
    state: np.ndarray
    deadline: float  # time.monotonic()


class WorldNode:
    """Serves one run.  `run()` returns the summary (also written to `out`)."""

    def __init__(self, session: zenoh.Session, scenario: Scenario, out: str | Path | None,
                 run_id: str, *, realtime: bool = False, record_plans: bool = False,
                 start_timeout: float = 120.0, step_timeout: float = 60.0,
                 progress=None, unbounded: bool = False):
        self.session = session
        self.scenario = scenario
        self.keys = proto.keys(run_id)
        self.realtime = realtime
        self.start_timeout = start_timeout
        self.step_timeout = step_timeout
        self.progress = progress
        self.unbounded = unbounded  # run until stopped (Ctrl-C, `stop`), whatever the duration
        self.sim = Simulation(scenario)
        self.spec = dataclasses.replace(self.sim.spec(), realtime=realtime)
        self.spec_bytes = proto.encode(self.spec)
        self.rec = RunRecorder(out, self.sim, record_plans=record_plans)
        self.drops = proto.DropCounter(log)
        self.events: queue.Queue = queue.Queue()
        self.lock = threading.Lock()  # guards the join bookkeeping below
        self.started = False
        self.free_slots = list(range(scenario.robots.count))
        self.pending: dict[int, _Pending] = {}
        self.last_solve_ms: dict[int, float] = {}
        self.left: list[dict] = []
        self.asked: dict[int, str] = {}  # robot -> the last op it was sent ("leave", "crash")
        self.stop_requested = threading.Event()
        self.late = 0
        self.stopped_for_silence = 0

    # -- callbacks (Zenoh threads): decode, hand over -----------------------------------------

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            cmd = proto.decode_command(sample.payload.to_bytes())
        except proto.ProtocolError as e:
            self.drops.drop(e, key)
            return
        if proto.parse_robot_id(key) != cmd.robot:
            self.drops.drop("cmd: robot id differs from its key", key)
            return
        self.events.put(("cmd", cmd))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        rid = proto.parse_robot_id(str(sample.key_expr))
        if rid is None:
            return
        self.events.put(("alive" if sample.kind == zenoh.SampleKind.PUT else "dead", rid))

    def _on_control(self, sample: zenoh.Sample) -> None:
        try:
            c = proto.decode_control(sample.payload.to_bytes())
        except proto.ProtocolError as e:
            self.drops.drop(e, str(sample.key_expr))
            return
        if c.op == "stop":
            self.stop_requested.set()
        self.events.put(("control", c))

    def _on_robot_control(self, sample: zenoh.Sample) -> None:
        """What the tools asked a robot (`launch.py kill`), so robots_left can say how it went."""
        try:
            c = proto.decode_control(sample.payload.to_bytes())
        except proto.ProtocolError:
            return  # the robot itself counts it
        rid = proto.parse_robot_id(str(sample.key_expr))
        if rid is not None and c.op in LEFT_HOW:
            self.events.put(("asked", (rid, c.op)))

    def _on_map(self, query: zenoh.Query) -> None:
        query.reply(self.keys.map, self.spec_bytes)

    def _on_join(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            req = proto.decode_join_request(payload)
        except proto.ProtocolError as e:
            self.drops.drop(e, self.keys.join)
            query.reply(self.keys.join, proto.encode(proto.ErrorReply(f"bad join request: {e}")))
            return
        try:
            rid, state = self._reserve(req)
        except ValueError as e:
            query.reply(self.keys.join, proto.encode(proto.ErrorReply(str(e))))
            return
        reply = proto.JoinReply(robot=rid, state=state, spec=self.spec)
        query.reply(self.keys.join, proto.encode(reply))
        log.info("join: robot %d (host %s) at %s", rid, req.host or "?", np.round(state, 3))

    def _reserve(self, req: proto.JoinRequest) -> tuple[int, np.ndarray]:
        with self.lock:
            now = time.monotonic()
            for rid, p in list(self.pending.items()):  # release reservations never taken up
                if now > p.deadline:
                    del self.pending[rid]
                    if rid < self.scenario.robots.count and not self.started:
                        self.free_slots.insert(0, rid)
            if not self.started and req.at is None and self.free_slots:
                rid = self.free_slots.pop(0)
                state = self.sim.slot_state(rid)
            else:
                state = self.sim.free_pose(req.at)  # ValueError when blocked
                rid = self.sim.new_robot_id()
            self.pending[rid] = _Pending(state, now + JOIN_TOKEN_TIMEOUT)
            return rid, state

    # -- main loop ----------------------------------------------------------------------------

    def _handle(self, event, commands: dict[int, Command] | None) -> None:
        kind, value = event
        if kind == "cmd":
            if value.robot in self.sim.robots:
                self.last_solve_ms[value.robot] = value.stats.solve_ms
                if commands is not None:
                    commands[value.robot] = value
        elif kind == "alive":
            with self.lock:  # join callbacks read sim.robots (free poses) under this lock
                p = self.pending.pop(value, None)
                if p is not None and value not in self.sim.robots:
                    self.sim.add_robot(value, p.state)
        elif kind == "dead":
            with self.lock:
                p = self.pending.pop(value, None)
                removed = self.sim.remove_robot(value)
                if (p is not None or removed) and not self.started \
                        and value < self.scenario.robots.count:
                    self.free_slots.insert(0, value)  # a slot robot gone before step 0: free again
                elif removed:
                    how = LEFT_HOW.get(self.asked.pop(value, ""), "lost")
                    self.left.append({"robot": value, "step": self.sim.step, "how": how})
        elif kind == "asked":
            self.asked[value[0]] = value[1]
        elif kind == "control" and value.op == "kill" and value.robot is not None:
            self.asked[value.robot] = "leave"
            self.session.put(self.keys.robot_control(value.robot),
                             proto.encode(proto.Control(op="leave", robot=value.robot)))

    def _drain(self, commands=None, timeout: float | None = None) -> None:
        """Handle every queued event; wait up to `timeout` [s] for the first one."""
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
        """Step 0 waits until every scenario robot is in (False on timeout or stop)."""
        deadline = time.monotonic() + self.start_timeout
        count = self.scenario.robots.count
        while time.monotonic() < deadline and not self.stop_requested.is_set():
            self._drain(timeout=0.05)
            slots_in = sum(1 for r in range(count) if r in self.sim.robots)
            if slots_in == count:
                with self.lock:
                    self.started = True
                return True
        return False

    def _publish_views(self) -> None:
        for rid in sorted(self.sim.robots):
            self.session.put(self.keys.sense(rid), proto.encode(self.sim.sense(rid)))

    def _publish_state(self, row: dict) -> None:
        ids, states = self.sim.robot_arrays()
        c = self.sim.crowd
        self.session.put(self.keys.state, proto.encode(proto.WorldState(
            step=self.sim.step, t=self.sim.t, robot_ids=ids, robot_states=states,
            human_ids=c.ids, humans=c.xy, human_headings=c.heading,
            solve_ms=np.array([self.last_solve_ms.get(int(r), -1.0) for r in ids]))))
        mon = self.rec.safety
        fails = tuple(proto.FailureRecord(f.step, f.robot, f.kind, f.other) for f in mon.failures)
        self.session.put(self.keys.metrics, proto.encode(proto.Metrics(
            step=self.sim.step, t=self.sim.t, H=row["H"], E=row["E"], Hr=row["Hr"],
            min_robot_robot=mon.min_robot_robot, min_robot_human=mon.min_robot_human,
            min_robot_obstacle=mon.min_robot_obstacle, success=mon.success, safe=mon.safe,
            failures=fails)))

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
                break
            self._drain(commands, timeout=0.05)
            # a command of another step is stale: drop it
            for r in [r for r, c in commands.items() if c.step != step]:
                del commands[r]
        return commands

    def run(self) -> dict | None:
        """Serve the run to its end; the summary, or None if step 0 never came."""
        k = self.keys
        s = self.session
        with s.liveliness().declare_token(k.alive_world), \
                s.declare_queryable(k.map, self._on_map), \
                s.declare_queryable(k.join, self._on_join), \
                s.declare_subscriber(k.cmd_any, self._on_cmd), \
                s.declare_subscriber(k.world_control, self._on_control), \
                s.declare_subscriber(f"{k.prefix}/robot/*/control", self._on_robot_control), \
                s.liveliness().declare_subscriber(k.alive_robot_any, self._on_alive, history=True):
            if not self._wait_for_team():
                log.error("step 0 never came: %d of %d robots joined within %.0f s",
                          len(self.sim.robots), self.scenario.robots.count, self.start_timeout)
                return None
            summary = self._loop()
        return summary

    def _loop(self) -> dict:
        wall0 = time.perf_counter()
        steps = None if self.unbounded else self.scenario.steps
        row = self.rec.record_state()
        self._publish_state(row)
        latest: dict[int, Command] = {}
        tick0 = time.monotonic()
        robot_steps = 0
        while (steps is None or self.sim.step < steps) and not self.stop_requested.is_set():
            if self.realtime:
                commands = self._realtime_inputs(latest, tick0)
            else:
                commands = self._lockstep_step()
            fresh = {r: c for r, c in commands.items() if c.step == self.sim.step}
            self.rec.record_commands(self.sim.step, fresh)
            robot_steps += len(self.sim.robots)
            self.sim.advance({r: c.u for r, c in commands.items() if r in self.sim.robots})
            self._drain()  # joins and deaths take effect between steps
            row = self.rec.record_state()
            self._publish_state(row)
            if self.progress is not None:
                self.progress(self.sim.step, steps, row)
            if self.realtime:
                self._publish_views()
        wall = time.perf_counter() - wall0
        return self.rec.finish({
            "mode": "realtime" if self.realtime else "lockstep",
            "wall_s": wall,
            "wall_ms_per_robot_step": 1e3 * wall / max(robot_steps, 1),
            "robots_left": self.left,
            "late_commands": self.late,
            "stopped_for_silence": self.stopped_for_silence,
            "dropped_messages": self.drops.counts,
            "interrupted": self.stop_requested.is_set(),
        })

    def _realtime_inputs(self, latest: dict[int, Command], tick0: float) -> dict[int, Command]:
        """Real time: sleep to the next tick, then the newest command per robot (DESIGN §3).

        A command answering the current step applies now; an older one is kept for at most
        `late_ticks` ticks, after which the robot is stopped (no command: the world's stop input).
        """
        if self.sim.step == 0 and not latest:
            self._publish_views()
        target = tick0 + (self.sim.step + 1) * self.sim.dt
        while True:
            left = target - time.monotonic()
            if left <= 0:
                break
            pending: dict[int, Command] = {}
            self._drain(pending, timeout=min(left, 0.02))
            for r, c in pending.items():
                if r not in latest or c.step > latest[r].step:
                    latest[r] = c
        step = self.sim.step
        late_ticks = self.scenario.controller.late_ticks
        chosen = {}
        for r in list(self.sim.robots):
            c = latest.get(r)
            if c is None:
                continue
            if c.step < step:
                self.late += 1
            if step - c.step > late_ticks:
                self.stopped_for_silence += 1
                continue
            chosen[r] = c
        for r in [r for r in latest if r not in self.sim.robots]:
            del latest[r]
        return chosen


def install_signal_handlers(node: WorldNode) -> None:
    """Ctrl-C / SIGTERM end the run cleanly: outputs written, token withdrawn."""
    def stop(signum, frame):
        node.stop_requested.set()

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
