"""MCAP recordings of a run (Foxglove opens them; so does any MCAP reader).

One writer, `McapRecorder`, fed step by step, serves both ways in: `write_run_mcap` converts a
run folder (what ``run --mcap`` does once the run is written, in-process or distributed alike),
and `hmpcc_launch.view.record` feeds it from a live run's Zenoh messages.

Why the ``mcap`` package with JSON messages and ``jsonschema`` schemas rather than
``foxglove-sdk``: it is pure Python (the SDK is a compiled extension with its own server and
runtime), it reads as well as writes (the tests read the files back with it), and Foxglove
treats a JSON message whose schema is named ``foxglove.SceneUpdate`` exactly like the SDK's
own.  Floats are written with ``repr`` (JSON), so /states holds the run's values bit for bit.

Channels (log and publish time, and every message's timestamp: the wall-clock time of the step,
the run's start plus its simulated time t, in ns since 1970 as Foxglove expects; the payloads
keep t itself):

  /map          foxglove.SceneUpdate  boundary, obstacles (again when more become known)
  /scene        foxglove.SceneUpdate  per step: robots (disk, heading, limited cell, plan, id,
                                      D_s ring when intruding), humans and their predictions
  /states       hmpcc.WorldState      per step: robots and humans {id, x, y, theta}
  /metrics      hmpcc.Metrics         per step: H, E, Hr, robots, this step's minimum distances
  /plans        hmpcc.Plans           per step: each robot's planned positions p^1..p^T
  /predictions  hmpcc.Predictions     per step: each robot's predicted means and covariances
  /events       foxglove.Log          joins, leaves, contacts (ERROR), D_s intrusions (WARNING)
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from hmpcc_launch.view import schemas
from hmpcc_launch.view.palette import HUMAN, INTRUSION, OBSTACLE, rgba01, robot_color
from hmpcc_launch.view.runfolder import load_run_folder
from hmpcc_launch.view.scene import Agents, EventTracker, FrameBuilder, SceneMap, ellipse_axes

FRAME = "world"
_LOG_LEVEL = {"join": 2, "leave": 2, "intrusion": 3, "contact": 4}


def _mcap_writer():
    try:
        from mcap.writer import Writer
    except ImportError:
        raise ImportError("MCAP files need the 'mcap' package: pip install -e '.[view]' "
                          "(or pip install mcap)") from None
    return Writer


def _ns(t: float) -> int:
    return max(0, int(round(t * 1e9)))


def _stamp(ns: int) -> dict:
    """A foxglove Time of `ns` nanoseconds since 1970."""
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _finite(x) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _pose(x=0.0, y=0.0, z=0.0, yaw=0.0) -> dict:
    return {"position": {"x": float(x), "y": float(y), "z": float(z)},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}}


def _entity(ns: int, eid: str, **primitives) -> dict:
    out = {"timestamp": _stamp(ns), "frame_id": FRAME, "id": eid,
           "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": []}
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                 "models"):
        out[kind] = primitives.get(kind, [])
    return out


def _line(points, color: dict, loop: bool, thickness: float = 0.03) -> dict:
    return {"type": 1 if loop else 0, "pose": _pose(), "thickness": thickness,
            "scale_invariant": False,
            "points": [{"x": float(x), "y": float(y), "z": 0.0} for x, y in points],
            "color": color, "colors": [], "indices": []}


def _disk(x, y, diameter, color: dict, height=0.05, z=0.0, yaw=0.0, minor=None) -> dict:
    return {"pose": _pose(x, y, z, yaw),
            "size": {"x": float(diameter), "y": float(minor if minor is not None else diameter),
                     "z": height},
            "bottom_scale": 1.0, "top_scale": 1.0, "color": color}


def _text(x, y, text: str, color: dict) -> dict:
    return {"pose": _pose(x, y, 0.2), "billboard": True, "font_size": 14.0,
            "scale_invariant": True, "color": color, "text": text}


def _circle(x, y, r, n=48) -> list:
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.column_stack([x + r * np.cos(a), y + r * np.sin(a)]).tolist()


def _step_distances(m: SceneMap, robots: Agents, humans: Agents) -> dict:
    """This step's minimum centre distances [m] (None when nothing to measure)."""
    xy, hxy = robots.xy, humans.xy
    d_rh = np.hypot(*(xy[:, None] - hxy[None]).transpose(2, 0, 1))
    d_rr = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))
    d_rr[np.diag_indices(len(xy))] = np.inf
    d_ro = m.obstacle_distance(xy)
    return {f"min_{name}": _finite(float(d.min())) if d.size else None
            for name, d in (("robot_human", d_rh), ("robot_obstacle", d_ro),
                            ("robot_robot", d_rr))}


class McapRecorder:
    """Writes one run into an MCAP file; `set_map` first, then `step` per step, then `close`.

    `start_ns`: the wall-clock time of t = 0 [ns since 1970]; None: now minus the t of the
    first message (a live recording)."""

    def __init__(self, path: str | Path, metadata: dict | None = None,
                 start_ns: int | None = None):
        self.start_ns = start_ns
        writer = _mcap_writer()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._w = writer(self._file)
        self._w.start(profile="", library="hmpcc view (mcap-python)")
        self._channels: dict[str, int] = {}
        schema_ids: dict[str, int] = {}
        for topic in schemas.CHANNELS:
            name, data = schemas.schema_bytes(topic)
            if name not in schema_ids:
                schema_ids[name] = self._w.register_schema(name, "jsonschema", data)
            self._channels[topic] = self._w.register_channel(topic, "json", schema_ids[name])
        if metadata:
            self._w.add_metadata("hmpcc", {str(k): str(v) for k, v in metadata.items()})
        self._seq = 0
        self.map: SceneMap | None = None
        self.builder: FrameBuilder | None = None
        self.tracker = EventTracker()
        self.steps = 0

    def _time(self, t: float) -> int:
        """The wall-clock time of simulated time t [s], in ns since 1970."""
        if self.start_ns is None:
            self.start_ns = max(0, time.time_ns() - _ns(t))
        return self.start_ns + _ns(t)

    def _put(self, topic: str, ns: int, message: dict) -> None:
        self._seq += 1
        data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        self._w.add_message(self._channels[topic], log_time=ns, data=data,
                            publish_time=ns, sequence=self._seq)

    def set_map(self, scene_map: SceneMap, t: float = 0.0) -> None:
        """The fixed scene (/map); again whenever it grows (obstacles sensed later)."""
        self.map = scene_map
        self.builder = FrameBuilder(scene_map)
        ns = self._time(t)
        gray = rgba01(OBSTACLE)
        tris = []
        for piece in scene_map.pieces:  # convex: a fan of triangles
            for k in range(1, len(piece) - 1):
                tris += [piece[0], piece[k], piece[k + 1]]
        entities = [_entity(ns, "boundary", lines=[_line(scene_map.boundary, rgba01("#111111"),
                                                        True, 0.05)])]
        if tris:
            entities.append(_entity(ns, "obstacles", triangles=[{
                "pose": _pose(), "points": [{"x": float(x), "y": float(y), "z": 0.0}
                                            for x, y in tris],
                "color": gray, "colors": [], "indices": []}]))
        if len(scene_map.circles):
            entities.append(_entity(ns, "circles", cylinders=[
                _disk(cx, cy, 2 * r, gray, height=0.3, z=0.15) for cx, cy, r in scene_map.circles]))
        self._put("/map", ns, {"deletions": [{"timestamp": _stamp(ns), "type": 1, "id": ""}],
                               "entities": entities})

    def step(self, step: int, t: float, robots: Agents, humans: Agents, metrics: dict,
             plans: dict | None = None, predictions=(), failures=()) -> None:
        """One step: robots and humans, H/E/Hr of ``metrics``, plans (robot -> (T, 2)),
        predictions (`Prediction`), and every contact so far (``failures``)."""
        if self.map is None:
            raise RuntimeError("set_map before the first step")
        plans = plans or {}
        ns = self._time(t)
        ts = _stamp(ns)
        agents = {kind: [{"id": int(i), "x": float(p[0]), "y": float(p[1]), "theta": float(th)}
                         for i, p, th in zip(a.ids, a.xy, a.theta, strict=True)]
                  for kind, a in (("robots", robots), ("humans", humans))}
        self._put("/states", ns, {"timestamp": ts, "step": int(step), "t": float(t), **agents})
        self._put("/metrics", ns, {
            "timestamp": ts, "step": int(step), "t": float(t),
            **{k: _finite(metrics.get(k)) for k in ("H", "E", "Hr")},
            "robots": len(robots.ids), **_step_distances(self.map, robots, humans)})
        self._put("/plans", ns, {"timestamp": ts, "step": int(step), "plans": [
            {"robot": int(r), "points": [{"x": float(x), "y": float(y)} for x, y in plans[r]]}
            for r in sorted(plans)]})
        self._put("/predictions", ns, {"timestamp": ts, "step": int(step), "predictions": [
            {"robot": p.robot, "human": p.human, "horizon": [
                {"j": j + 1, "x": float(mu[0]), "y": float(mu[1]), "sxx": float(S[0, 0]),
                 "sxy": float(S[0, 1]), "syy": float(S[1, 1])}
                for j, (mu, S) in enumerate(zip(p.means, p.covs, strict=True))]}
            for p in predictions]})
        intr = self.builder.intrusions(robots, humans)
        self._scene(ns, robots, humans, plans, predictions, intr)
        for e in self.tracker.update(step, t, robots, intr, failures):
            where = "" if e["x"] is None else f" at ({e['x']:.2f}, {e['y']:.2f})"
            self._put("/events", ns, {
                "timestamp": ts, "level": _LOG_LEVEL[e["kind"]],
                "message": f"step {step}: robot {e['robot']} {e['kind']} {e['what']}{where}",
                "name": "hmpcc", "file": "", "line": 0})
        self.steps += 1

    def _scene(self, ns: int, robots: Agents, humans: Agents, plans, predictions, intr) -> None:
        m = self.map
        entities = []
        cells = self.builder.cells(robots.xy)
        for k, rid in enumerate(robots.ids.tolist()):
            x, y = robots.xy[k]
            color = rgba01(robot_color(rid))
            lines = [_line(np.asarray(ring.coords)[:-1], rgba01(robot_color(rid), 0.8), True,
                           0.02)
                     for part in _parts(cells[k]) for ring in (part.exterior, *part.interiors)]
            if rid in plans and len(plans[rid]):
                lines.append(_line(np.vstack([[x, y], plans[rid]]), color, False, 0.04))
            if intr[k]:
                lines.append(_line(_circle(x, y, m.safety_distance), rgba01(INTRUSION), True))
            arrows = []
            if m.heading:
                arrows.append({"pose": _pose(x, y, 0.06, float(robots.theta[k])),
                               "shaft_length": 0.25, "shaft_diameter": 0.04, "head_length": 0.1,
                               "head_diameter": 0.1, "color": rgba01("#222222")})
            entities.append(_entity(ns, f"robot/{rid}", lines=lines, arrows=arrows,
                                    cylinders=[_disk(x, y, max(2 * m.robot_radius, 0.15), color,
                                                     z=0.025)],
                                    texts=[_text(x, y, str(rid), color)]))
        purple = rgba01(HUMAN)
        for hid, (x, y) in zip(humans.ids.tolist(), humans.xy, strict=True):
            entities.append(_entity(ns, f"human/{hid}", cylinders=[
                _disk(x, y, 2 * m.human_radius, purple, height=0.1, z=0.05)],
                texts=[_text(x, y, f"h{hid}", purple)]))
        for p in predictions:
            axes = ellipse_axes(p.covs)
            n = max(len(axes) - 1, 1)
            entities.append(_entity(ns, f"prediction/{p.robot}/{p.human}", cylinders=[
                _disk(mu[0], mu[1], 2 * a, rgba01(HUMAN, 0.35 - 0.25 * j / n), height=0.01,
                      yaw=ang, minor=2 * b)
                for j, (mu, (a, b, ang)) in enumerate(zip(p.means, axes, strict=True))]))
        self._put("/scene", ns, {"deletions": [{"timestamp": _stamp(ns), "type": 1, "id": ""}],
                                 "entities": entities})

    def close(self) -> None:
        if self._file.closed:
            return
        self._w.finish()
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _parts(geom) -> list:
    import shapely

    return [p for p in shapely.get_parts(geom) if not p.is_empty and shapely.get_type_id(p) == 3]


def run_start_ns(run_dir: str | Path) -> int:
    """When the run of a folder started [ns since 1970]: its scenario.toml is written as the
    run starts (the time now if it is missing)."""
    try:
        return (Path(run_dir) / "scenario.toml").stat().st_mtime_ns
    except OSError:
        return time.time_ns()


def write_run_mcap(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Convert a run folder into an MCAP file (default RUN_DIR/run.mcap); its path."""
    from hmpcc_launch.view.scene import scene_map_from_scenario

    run = load_run_folder(run_dir)
    out = Path(out) if out is not None else Path(run_dir) / "run.mcap"
    s = run.scenario
    meta = {"scenario": s.name, "controller": s.controller.kind, "seed": s.seed, "dt": s.dt,
            "source": str(run_dir)}
    failures = run.failures()
    with McapRecorder(out, meta, start_ns=run_start_ns(run_dir)) as rec:
        steps = run.steps
        rec.set_map(scene_map_from_scenario(s), run.t(steps[0]))
        for step in steps:
            rec.step(step, run.t(step), run.agents(step, "robot"), run.agents(step, "human"),
                     run.metrics_at(step), run.plans_at(step), run.predictions_at(step), failures)
    return out
