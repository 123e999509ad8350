"""`launch.py record FILE.mcap`: a live run recorded from outside, as a Zenoh client.

Unlike the viewer, the recorder keeps every sample (states, metrics and commands go through a
queue; each matters), groups them by step, and writes a step once the world is ``LAG`` steps
past it, so that the commands answering it have arrived; the plans of step k are those of the
commands answering step k, as in plans.csv.  Obstacles are learned from the sensed views, as in
the viewer (`live.LiveObstacles`).  It stops when the world's liveliness token goes (the run
ended), after ``duration``, or when ``stop`` is set.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path

import numpy as np

from hmpcc.contract import protocol as proto
from hmpcc.transport.zenoh_io import get_one, open_session
from hmpcc_launch.view.live import Latest, LiveObstacles, SenseSampler
from hmpcc_launch.view.mcap_io import McapRecorder
from hmpcc_launch.view.scene import Agents, Prediction, scene_map_from_spec

log = logging.getLogger("hmpcc.record")

LAG = 2  # steps a step waits for its commands before it is written
SENSE_GRACE = 5.0  # [s] longest wait of the first map for the sensed obstacles


def _connect(config, wait: float, stop: threading.Event):
    deadline = time.monotonic() + wait
    while True:
        try:
            return open_session(config)
        except ConnectionError:
            if time.monotonic() > deadline or stop.is_set():
                raise TimeoutError(f"no run to record within {wait:.0f} s") from None
            stop.wait(0.5)


class _Steps:
    """Samples grouped by step until written."""

    def __init__(self):
        self.pending: dict[int, dict] = {}
        self.newest = -1
        self.robots: list[int] = []  # in the newest state

    def add(self, kind: str, payload: bytes) -> None:
        try:
            if kind == "state":
                msg = proto.decode_world_state(payload)
                if msg.step > self.newest:
                    self.newest, self.robots = msg.step, msg.robot_ids.tolist()
                self.pending.setdefault(msg.step, {"cmds": {}})["state"] = msg
            elif kind == "metrics":
                msg = proto.decode_metrics(payload)
                self.pending.setdefault(msg.step, {"cmds": {}})["metrics"] = msg
            else:
                msg = proto.decode_command(payload)
                self.pending.setdefault(msg.step, {"cmds": {}})["cmds"][msg.robot] = msg
        except proto.ProtocolError as e:
            log.warning("dropped a %s message: %s", kind, e)

    def ready(self, everything: bool = False) -> list[tuple[int, dict]]:
        """The steps old enough to write (all of them with ``everything``), oldest first."""
        limit = np.inf if everything else self.newest - LAG
        done = sorted(s for s in self.pending if s <= limit)
        return [(s, self.pending.pop(s)) for s in done]


def _write(rec: McapRecorder, step: int, entry: dict) -> bool:
    ws = entry.get("state")
    if ws is None:
        return False
    theta = (ws.robot_states[:, 2] if ws.robot_states.shape[1] > 2
             else np.zeros(len(ws.robot_ids)))
    robots = Agents(ws.robot_ids, ws.robot_states[:, :2], theta)
    humans = Agents(ws.human_ids, ws.humans, ws.human_headings)
    m = entry.get("metrics")
    metrics = {"H": m.H, "E": m.E, "Hr": m.Hr} if m is not None else {}
    plans, preds = {}, []
    for rid, c in sorted(entry["cmds"].items()):
        plans[rid] = c.plan
        preds += [Prediction(rid, int(h), c.prediction_means[i], c.prediction_covs[i])
                  for i, h in enumerate(c.prediction_ids.tolist())]
    rec.step(step, ws.t, robots, humans, metrics, plans, preds,
             m.failures if m is not None else ())
    return True


def record_live(path: Path, config, run_id: str, duration: float = 0.0, wait: float = 60.0,
                stop: threading.Event | None = None, announce: bool = False) -> dict:
    """Record the live run ``run_id`` into ``path``; {steps, first, last} written."""
    stop = stop or threading.Event()
    keys = proto.keys(run_id)
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    senses = Latest(threading.Event())
    world = {"seen": False, "gone": threading.Event()}

    def on_world(sample):
        if str(sample.kind).endswith("PUT"):
            world["seen"] = True
        elif world["seen"]:
            world["gone"].set()

    def queued(kind):
        return lambda sample: inbox.put((kind, sample.payload.to_bytes()))

    written = []
    with _connect(config, wait, stop) as session:
        subs = [session.declare_subscriber(keys.state, queued("state")),
                session.declare_subscriber(keys.metrics, queued("metrics")),
                session.declare_subscriber(keys.cmd_any, queued("cmd")),
                session.liveliness().declare_subscriber(keys.alive_world, on_world, history=True)]
        sampler = SenseSampler(session, keys, senses)
        try:
            spec = _wait_for_map(session, keys, wait, stop)
            if announce:
                print(f"recording run {run_id!r} into {path} (Ctrl-C to stop)", flush=True)
            _record(path, spec, run_id, inbox, sampler, world["gone"], stop, duration, written)
        finally:
            sampler.close()
            for s in subs:
                s.undeclare()
    return {"steps": len(written), "first": written[0] if written else None,
            "last": written[-1] if written else None}


def _wait_for_map(session, keys, wait: float, stop: threading.Event):
    deadline = time.monotonic() + wait
    while not stop.is_set():
        payload = get_one(session, keys.map, timeout=1.0)
        if payload is not None:
            return proto.decode_robot_spec(payload)
        if time.monotonic() > deadline:
            break
        stop.wait(0.5)
    raise TimeoutError(f"no world answered {keys.map} within {wait:.0f} s")


def _record(path, spec, run_id, inbox, sampler, world_gone, stop, duration, written) -> None:
    obstacles = LiveObstacles()
    steps = _Steps()
    t_end = time.monotonic() + duration if duration > 0 else np.inf
    meta = {"run_id": run_id, "controller": spec.controller.kind, "dt": spec.dt,
            "source": "launch.py record"}
    last_scan, first_state = time.monotonic(), None
    with McapRecorder(path, meta) as rec:
        while not stop.is_set() and time.monotonic() < t_end:
            ended = world_gone.is_set()
            _drain(inbox, steps, timeout=0.2)
            sampler.update(steps.robots)
            now = time.monotonic()
            if first_state is None and steps.robots:
                first_state = now
            if rec.map is None:  # steps wait (buffered) for the obstacles of the first scan
                if first_state is None or not (
                        sampler.scanned or now - first_state > SENSE_GRACE or ended):
                    continue
                obstacles.learn(sampler.sink.data)
                rec.set_map(scene_map_from_spec(spec, *obstacles.arrays()))
            elif now - last_scan > 1.0:
                last_scan = now
                if obstacles.learn(sampler.sink.data):
                    t_now = max((e["state"].t for e in steps.pending.values() if "state" in e),
                                default=0.0)
                    rec.set_map(scene_map_from_spec(spec, *obstacles.arrays()), t_now)
            for step, entry in steps.ready():
                if _write(rec, step, entry):
                    written.append(step)
            if ended:  # the token went before this drain: everything sent has arrived
                break
        _drain(inbox, steps, timeout=0.5)  # stragglers (the token may overtake the data)
        if rec.map is None:
            obstacles.learn(sampler.sink.data)
            rec.set_map(scene_map_from_spec(spec, *obstacles.arrays()))
        for step, entry in steps.ready(everything=True):
            if _write(rec, step, entry):
                written.append(step)


def _drain(inbox: queue.SimpleQueue, steps: _Steps, timeout: float) -> None:
    try:
        kind, payload = inbox.get(timeout=timeout) if timeout else inbox.get_nowait()
    except queue.Empty:
        return
    steps.add(kind, payload)
    while True:
        try:
            kind, payload = inbox.get_nowait()
        except queue.Empty:
            return
        steps.add(kind, payload)
