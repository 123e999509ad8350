"""The view's data from a live run: a Zenoh client that keeps only the latest of everything.

Subscriptions: ``world/state`` and ``world/metrics`` (the frame and H, E), every robot's ``cmd``
(plans and predictions), the robots' ``sense`` now and then (the only place the obstacles
travel: the map of ``world/map`` has boundary, density and R but no obstacles, so the viewer
collects the obstacle pieces the robots sense, by their stable ids; see `SenseSampler`), and
the world's liveliness token.
Callbacks only store the payload bytes (one slot per key: newer data overwrites older); one
worker thread decodes the latest at most ``max_fps`` times a second and builds the frame.  So a
slow viewer drops frames and never slows the callbacks, and the world never waits for it
(publications to a slow subscriber are dropped by Zenoh's congestion control, not queued).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque

import numpy as np

from hmpcc.contract import protocol as proto
from hmpcc.transport.zenoh_io import get_one, open_session
from hmpcc_launch.view.scene import (
    Agents,
    EventTracker,
    FrameBuilder,
    Prediction,
    map_json,
    scene_map_from_spec,
)

log = logging.getLogger("hmpcc.view")

OBSTACLE_SCAN = 1.0  # [s] how often the sensed obstacles are looked at
FULL_SCAN = 2.0  # [s] every robot's view is listened to this long once the team is there
ROTATE = 0.5  # [s] then one robot's view at a time, each for this long, in turn
MAX_POINTS = 100_000  # H, E points kept (10 h at 10 Hz... then the oldest go)
MAX_EVENTS = 10_000
STALE_STEPS = 3  # a plan older than this many steps is not drawn


def _dumps(value) -> bytes:
    return json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


def _finite(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


class Latest:
    """The latest payload per key of one subscription, set from Zenoh callbacks (a dict
    assignment: no lock, no waiting), read by the worker."""

    def __init__(self, wake: threading.Event):
        self.wake = wake
        self.data: dict[int, bytes] = {}
        self.count = 0

    def put(self, key: int, payload: bytes) -> None:
        self.data[key] = payload
        self.count += 1
        self.wake.set()


class LiveObstacles:
    """Obstacle pieces (by id) and circles learned from the robots' sensed views."""

    def __init__(self):
        self.pieces: dict[int, np.ndarray] = {}
        self.circles: dict[tuple, np.ndarray] = {}
        self._seen: dict[int, bytes] = {}

    def learn(self, senses: dict[int, bytes]) -> bool:
        """Decode the views not looked at yet; True when something new was found."""
        new = False
        for rid, payload in list(senses.items()):
            if self._seen.get(rid) is payload:
                continue
            self._seen[rid] = payload
            try:
                view = proto.decode_sense(payload)
            except proto.ProtocolError:
                continue
            for pid, xy in zip(view.obstacle_ids.tolist(), view.obstacles, strict=True):
                if pid not in self.pieces:
                    self.pieces[pid] = np.asarray(xy, float)
                    new = True
            for c in np.asarray(view.circles, float).reshape(-1, 3):
                key = tuple(np.round(c, 9))
                if key not in self.circles:
                    self.circles[key] = c
                    new = True
        return new

    def arrays(self) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
        pieces = tuple(self.pieces[k] for k in sorted(self.pieces))
        circles = np.array([self.circles[k] for k in sorted(self.circles)]).reshape(-1, 3)
        return pieces, circles


class SenseSampler:
    """Listens to the sensed views for their obstacles without doubling the world's traffic.

    Every view goes from the world to its robot; a viewer subscribed to all of them makes the
    world send each twice.  So: every robot's view for FULL_SCAN s once the team is there (the
    obstacles near every robot at once), then one robot's view at a time, ROTATE s each, in
    turn: the world sends a view to the viewer once per team size x ROTATE seconds.
    """

    def __init__(self, session, keys, sink: Latest):
        self.session = session
        self.keys = keys
        self.sink = sink
        self._sub = None
        self._robot: int | None = None  # None: every robot
        self._since = 0.0

    def _on(self, sample) -> None:
        rid = proto.parse_robot_id(str(sample.key_expr))
        if rid is not None:
            self.sink.put(rid, sample.payload.to_bytes())

    def _listen(self, robot: int | None) -> None:
        if self._sub is not None:
            self._sub.undeclare()
        key = f"{self.keys.prefix}/robot/*/sense" if robot is None else self.keys.sense(robot)
        self._sub = self.session.declare_subscriber(key, self._on)
        self._robot, self._since = robot, time.monotonic()

    def update(self, robots) -> None:
        """Move on if it is time; ``robots``: the ids in the latest world state."""
        robots = sorted(int(r) for r in robots)
        if not robots:
            return
        now = time.monotonic()
        if self._sub is None:
            self._listen(None)
        elif self._robot is None and now - self._since > FULL_SCAN:
            self._listen(robots[0])
        elif self._robot is not None and now - self._since > ROTATE:
            later = [r for r in robots if r > self._robot]
            self._listen(later[0] if later else robots[0])

    @property
    def scanned(self) -> bool:
        """True once every robot's view has been listened to for FULL_SCAN s."""
        return self._robot is not None

    def close(self) -> None:
        """Stop listening (a later `update` starts over with a full scan)."""
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
            self._robot = None


class LiveSource:
    """A live run as the page sees it (see the module docstring); `start`, then serve."""

    mode = "live"

    def __init__(self, config, run_id: str, max_fps: float = 10.0):
        self.config = config
        self.keys = proto.keys(run_id)
        self.min_interval = 1.0 / max_fps  # [s]
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.state = Latest(self._wake)
        self.metrics = Latest(self._wake)
        self.cmds = Latest(self._wake)
        self.senses = Latest(threading.Event())  # views do not wake the worker
        self.obstacles = LiveObstacles()
        self.world_alive: bool | None = None
        self.epoch = 0  # +1 when a new world appears on the same key space (a new run)
        self._new_world = False
        self.connected = False
        self.spec = None
        self.builder: FrameBuilder | None = None
        self._map: bytes | None = None
        self.map_version = 0
        self.tracker = EventTracker()
        self.points: deque = deque(maxlen=MAX_POINTS)
        self.events: deque = deque(maxlen=MAX_EVENTS)
        self._dropped_points = self._dropped_events = 0
        self._cond = threading.Condition()
        self._seq = 0
        self._frame: bytes | None = None
        self._commands: dict[int, tuple[bytes, proto.Command]] = {}
        self.frames_built = 0
        self._thread = threading.Thread(target=self._run, name="view-live", daemon=True)

    # -- the page's side --------------------------------------------------------------------

    def info(self) -> dict:
        return {"mode": self.mode, "run_id": self.keys.run, "connected": self.connected,
                "world_alive": self.world_alive, "map_version": self.map_version,
                "epoch": self.epoch,
                "states_received": self.state.count, "frames_built": self.frames_built}

    def map_json(self) -> bytes | None:
        return self._map

    def frame_after(self, after: int, timeout: float) -> bytes | None:
        """The latest frame once its sequence number exceeds ``after`` (None after timeout)."""
        with self._cond:
            self._cond.wait_for(lambda: self._seq > after or self._stop.is_set(), timeout)
            return self._frame if self._seq > after else None

    def series(self, points: int = 0, events: int = 0) -> bytes:
        with self._cond:
            p = list(self.points)[max(points - self._dropped_points, 0):]
            e = list(self.events)[max(events - self._dropped_events, 0):]
        return _dumps({"points": p, "events": e, "complete": False})

    # -- the Zenoh side ---------------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(timeout=10.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                session = open_session(self.config)
            except ConnectionError as e:
                log.info("no run to watch yet (%s); retrying", e)
                self._stop.wait(1.0)
                continue
            with session:
                self.connected = True
                self._serve(session)
            self.connected = False

    def _serve(self, session) -> None:
        k = self.keys

        def keep(latest: Latest, robot_key: bool):
            def on_sample(sample):
                rid = proto.parse_robot_id(str(sample.key_expr)) if robot_key else 0
                if rid is not None:
                    latest.put(rid, sample.payload.to_bytes())
            return on_sample

        def on_world(sample):
            alive = str(sample.kind).endswith("PUT")
            if alive and self.world_alive is False:
                self._new_world = True  # the run ended and another began: start afresh
            self.world_alive = alive
            self._wake.set()

        subs = [session.declare_subscriber(k.state, keep(self.state, False)),
                session.declare_subscriber(k.metrics, keep(self.metrics, False)),
                session.declare_subscriber(k.cmd_any, keep(self.cmds, True)),
                session.liveliness().declare_subscriber(k.alive_world, on_world, history=True)]
        self.sampler = SenseSampler(session, k, self.senses)
        try:
            self._work(session)
        finally:
            self.sampler.close()
            for s in subs:
                s.undeclare()

    def _work(self, session) -> None:
        last_frame = last_scan = 0.0
        last_state = None
        while not self._stop.is_set():
            self._wake.wait(0.5)
            self._wake.clear()
            if self._new_world:
                self._reset()
            if self.spec is None and not self._fetch_map(session):
                self._stop.wait(0.5)
                continue
            now = time.monotonic()
            if now - last_scan > OBSTACLE_SCAN:
                last_scan = now
                if self.obstacles.learn(self.senses.data):
                    self._rebuild_map()
            payload = self.state.data.get(0)
            if payload is None or payload is last_state:
                continue
            wait = self.min_interval - (now - last_frame)
            if wait > 0:  # frame rate limit: the newest state is taken after the pause
                self._stop.wait(wait)
                payload = self.state.data.get(0)
            last_state, last_frame = payload, time.monotonic()
            try:
                self._publish(proto.decode_world_state(payload))
            except proto.ProtocolError as e:
                log.warning("dropped a world state: %s", e)

    def _reset(self) -> None:
        """Forget the previous run (map, obstacles, series) when a new world appears."""
        self._new_world = False
        self.spec = None
        self.sampler.close()
        self.obstacles = LiveObstacles()
        for latest in (self.state, self.metrics, self.cmds, self.senses):
            latest.data.clear()
        self._commands.clear()
        self.tracker = EventTracker()
        with self._cond:
            self.points.clear()
            self.events.clear()
            self._dropped_points = self._dropped_events = 0
            self.epoch += 1

    def _fetch_map(self, session) -> bool:
        payload = get_one(session, self.keys.map, timeout=1.0)
        if payload is None:
            return False
        try:
            self.spec = proto.decode_robot_spec(payload)
        except proto.ProtocolError as e:
            log.warning("undecodable map: %s", e)
            return False
        self.obstacles.learn(self.senses.data)
        self._rebuild_map()
        return True

    def _rebuild_map(self) -> None:
        pieces, circles = self.obstacles.arrays()
        kind = self.spec.controller.kind
        m = scene_map_from_spec(self.spec, pieces, circles, title=f"run {self.keys.run} · {kind}")
        self.builder = FrameBuilder(m)
        self.map_version += 1
        data = map_json(m)
        data["version"] = self.map_version
        self._map = _dumps(data)

    def _latest_commands(self) -> dict[int, proto.Command]:
        out = {}
        for rid, payload in list(self.cmds.data.items()):
            cached = self._commands.get(rid)
            if cached is None or cached[0] is not payload:
                try:
                    cached = (payload, proto.decode_command(payload))
                except proto.ProtocolError:
                    continue
                self._commands[rid] = cached
            out[rid] = cached[1]
        return out

    def _publish(self, ws: proto.WorldState) -> None:
        self.sampler.update(ws.robot_ids.tolist())
        robots = Agents(ws.robot_ids, ws.robot_states[:, :2],
                        ws.robot_states[:, 2] if ws.robot_states.shape[1] > 2
                        else np.zeros(len(ws.robot_ids)))
        humans = Agents(ws.human_ids, ws.humans, ws.human_headings)
        present = set(ws.robot_ids.tolist())
        plans, preds = {}, []
        for rid, c in self._latest_commands().items():
            if rid not in present or ws.step - c.step > STALE_STEPS:
                continue
            plans[rid] = c.plan
            preds += [Prediction(rid, int(h), c.prediction_means[i], c.prediction_covs[i])
                      for i, h in enumerate(c.prediction_ids.tolist())]
        frame = self.builder.frame(ws.step, ws.t, robots, humans, plans, preds)
        metrics = None
        if 0 in self.metrics.data:
            try:
                metrics = proto.decode_metrics(self.metrics.data[0])
            except proto.ProtocolError:
                metrics = None
        intr = [r["intr"] for r in frame["robots"]]
        events = self.tracker.update(ws.step, ws.t, robots, intr,
                                     metrics.failures if metrics is not None else ())
        frame["H"] = _finite(metrics.H) if metrics is not None else None
        frame["E"] = _finite(metrics.E) if metrics is not None else None
        frame["map_version"] = self.map_version
        frame["world_alive"] = self.world_alive
        frame["epoch"] = self.epoch
        body_frame = frame
        with self._cond:
            if metrics is not None and (not self.points or self.points[-1][0] < metrics.step):
                if len(self.points) == self.points.maxlen:
                    self._dropped_points += 1
                self.points.append([metrics.step, metrics.t, frame["H"], frame["E"]])
            for e in events:
                if len(self.events) == self.events.maxlen:
                    self._dropped_events += 1
                self.events.append(e)
            self._seq += 1
            self._frame = _dumps({"seq": self._seq, "frame": body_frame})
            self.frames_built += 1
            self._cond.notify_all()
