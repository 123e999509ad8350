"""What the view draws, as plain JSON-ready values, from a live run or a run folder alike.

`SceneMap` is what does not move (boundary, obstacles, density, radii, D_s); `FrameBuilder`
turns one step's robots, humans, plans and predictions into a frame: each robot's limited cell
(computed here, on the viewer's side, with the core geometry: B(p_i, R/2) ∩ Voronoi ∩ Q_free,
docs/design.md §4, §7), its colour, plan and D_s intrusions, and one prediction per human.
Coordinates are rounded to 0.1 mm and cell outlines simplified to 1 cm: a frame of 50 robots
stays near 100 kB of JSON.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field

import numpy as np
import shapely

from hmpcc.contract.scenario import HumansConfig, Scenario
from hmpcc.contract.scenario.model import density_from, environment_from
from hmpcc.model.convex_set import ConvexSet
from hmpcc.model.density import Density
from hmpcc.model.geometry import free_space, limited_voronoi_cells
from hmpcc.model.tolerances import SAFETY_TOLERANCE
from hmpcc_launch.view.palette import robot_color

DIGITS = 4  # decimals of the coordinates sent [m]: 0.1 mm
CELL_SIMPLIFY = 0.01  # [m] tolerance of the cell outlines drawn
DENSITY_GRID = 160  # density samples along the longer side of the boundary's box
OUTSIDE = 255  # density byte of a grid point outside the free space


@dataclass(frozen=True, slots=True, eq=False)
class Agents:
    """Agents of one kind at one step: ids (N,) int, xy (N, 2) [m], theta (N,) [rad]."""

    ids: np.ndarray
    xy: np.ndarray
    theta: np.ndarray

    @classmethod
    def empty(cls) -> Agents:
        return cls(np.zeros(0, int), np.zeros((0, 2)), np.zeros(0))


@dataclass(frozen=True, slots=True)
class Prediction:
    """One robot's prediction of one human: means (T, 2) [m], covs (T, 2, 2) [m^2]."""

    robot: int
    human: int
    means: np.ndarray
    covs: np.ndarray


@dataclass(frozen=True, slots=True, eq=False)
class SceneMap:
    """The fixed part of a scene.

    boundary: (V, 2) [m]; polygons: obstacle outlines to draw (V_k, 2) [m]; pieces: their
    convex pieces (V_p, 2) [m] for distances; circles: (C, 3) [m] rows [cx, cy, r].
    """

    boundary: np.ndarray
    polygons: tuple[np.ndarray, ...]
    pieces: tuple[np.ndarray, ...]
    circles: np.ndarray
    density: Density
    sensing_range: float  # R [m]
    robot_radius: float  # [m]
    human_radius: float  # [m]
    safety_distance: float  # D_s [m]
    dt: float  # [s]
    title: str = ""
    heading: bool = False  # the robots have a heading (unicycles)
    free: object = field(init=False, repr=False)
    _obstacles: ConvexSet = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "free", free_space(self.boundary, self.pieces, self.circles))
        object.__setattr__(self, "_obstacles", ConvexSet(self.pieces))

    def obstacle_distance(self, xy: np.ndarray) -> np.ndarray:
        """(N,) [m] from points (N, 2) to the nearest obstacle (0 inside, inf with none)."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        out = np.full(len(xy), np.inf)
        if self._obstacles.count:
            out = np.minimum(out, self._obstacles.distance(xy).min(axis=1))
        if len(self.circles) and len(xy):
            c = self.circles
            d = np.hypot(xy[:, None, 0] - c[None, :, 0], xy[:, None, 1] - c[None, :, 1])
            out = np.minimum(out, np.maximum(d - c[None, :, 2], 0.0).min(axis=1))
        return out


def scene_map_from_scenario(s: Scenario) -> SceneMap:
    """The map of a resolved scenario (a run folder's scenario.toml)."""
    env = environment_from(s.environment)
    return SceneMap(
        boundary=env.boundary_xy,
        polygons=tuple(np.asarray(p, float) for p in s.environment.obstacles),
        pieces=env.obstacle_pieces,
        circles=env.circles,
        density=density_from(s.density),
        sensing_range=s.robots.sensing_range,
        robot_radius=s.robots.radius,
        human_radius=s.humans.radius,
        safety_distance=s.controller.safety_distance,
        dt=s.dt,
        title=f"{s.name} · {s.controller.kind} · seed {s.seed}",
        heading=s.robots.dynamics == "unicycle",
    )


def scene_map_from_spec(spec, pieces=(), circles=None, title: str = "") -> SceneMap:
    """The map a live viewer knows: the world's `RobotSpec` (world/map) plus the obstacle
    pieces and circles sensed so far.  Pieces outside the boundary (the pockets of a non-convex
    boundary's hull, which the world senses as obstacles) are left out.  The human radius is not
    in the map: the scenario default is drawn."""
    boundary = np.asarray(spec.boundary, float)
    poly = shapely.Polygon(boundary)
    inside = tuple(p for p in pieces
                   if shapely.contains_xy(poly, *np.asarray(p, float).mean(axis=0)))
    circles = np.zeros((0, 3)) if circles is None else np.asarray(circles, float).reshape(-1, 3)
    return SceneMap(
        boundary=boundary,
        polygons=inside,
        pieces=inside,
        circles=circles,
        density=Density.from_arrays(spec.density_weights, spec.density_means, spec.density_covs),
        sensing_range=float(spec.sensing_range),
        robot_radius=float(spec.radius),
        human_radius=HumansConfig().radius,
        safety_distance=float(spec.controller.safety_distance),
        dt=float(spec.dt),
        title=title,
        heading=spec.dynamics == "unicycle",
    )


def _r(a) -> list:
    return np.round(np.asarray(a, float), DIGITS).tolist()


def density_grid(m: SceneMap, grid: int = DENSITY_GRID) -> tuple[np.ndarray, tuple]:
    """φ sampled over the boundary's box: ((ny, nx) [1/m^2] with row 0 at the top and NaN
    outside the free space, (x0, y0, x1, y1) [m])."""
    x0, y0 = m.boundary.min(axis=0)
    x1, y1 = m.boundary.max(axis=0)
    w, h = x1 - x0, y1 - y0
    nx = max(2, round(grid * w / max(w, h)))
    ny = max(2, round(grid * h / max(w, h)))
    xs = x0 + (np.arange(nx) + 0.5) * w / nx  # cell centres
    ys = y1 - (np.arange(ny) + 0.5) * h / ny  # top row first, as images are stored
    X, Y = np.meshgrid(xs, ys)
    phi = m.density(np.column_stack([X.ravel(), Y.ravel()])).reshape(X.shape)
    phi[~shapely.contains_xy(m.free, X, Y)] = np.nan
    return phi, (float(x0), float(y0), float(x1), float(y1))


def map_json(m: SceneMap) -> dict:
    """The map for the page: outlines, radii, and φ as bytes (0..254 of its maximum, OUTSIDE
    outside the free space), base64, row 0 at the top."""
    phi, bounds = density_grid(m)
    top = np.nanmax(phi) if np.isfinite(phi).any() else 1.0
    level = np.where(np.isnan(phi), OUTSIDE, np.round(254 * np.nan_to_num(phi) / max(top, 1e-300)))
    return {
        "title": m.title,
        "bounds": _r(bounds),
        "boundary": _r(m.boundary),
        "obstacles": [_r(p) for p in m.polygons],
        "circles": _r(m.circles),
        "sensing_range": m.sensing_range,
        "robot_radius": m.robot_radius,
        "human_radius": m.human_radius,
        "safety_distance": m.safety_distance,
        "dt": m.dt,
        "heading": m.heading,
        "density": {"nx": int(phi.shape[1]), "ny": int(phi.shape[0]),
                    "data": base64.b64encode(level.astype(np.uint8).tobytes()).decode()},
    }


def ellipse_axes(covs: np.ndarray) -> np.ndarray:
    """1-σ ellipses of covariances (K, 2, 2) [m^2]: rows [major, minor semi-axis [m], angle of
    the major axis [rad]]."""
    covs = np.asarray(covs, float).reshape(-1, 2, 2)
    w, v = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, 1, 2)))  # ascending eigenvalues
    w = np.maximum(w, 0.0)
    angle = np.arctan2(v[:, 1, 1], v[:, 0, 1])
    return np.column_stack([np.sqrt(w[:, 1]), np.sqrt(w[:, 0]), angle])


def _rings(geom) -> list:
    """Every ring (exterior and holes) of a polygonal geometry, unclosed, rounded."""
    out = []
    for part in shapely.get_parts(geom):
        if part.is_empty or shapely.get_type_id(part) != 3:
            continue
        for ring in (part.exterior, *part.interiors):
            xy = np.asarray(ring.coords)[:-1]
            if len(xy) >= 3:
                out.append(_r(xy))
    return out


def one_prediction_per_human(predictions) -> list[Prediction]:
    """The prediction of each human by the lowest robot id that sees it, by human id."""
    best: dict[int, Prediction] = {}
    for p in predictions:
        if p.human not in best or p.robot < best[p.human].robot:
            best[p.human] = p
    return [best[h] for h in sorted(best)]


class FrameBuilder:
    """Builds the frames of one map (keeps its prepared free space)."""

    def __init__(self, scene_map: SceneMap):
        self.map = scene_map

    def cells(self, xy: np.ndarray) -> list:
        """Limited cells of robots at xy (N, 2) [m] in the known free space, simplified."""
        if not len(xy):
            return []
        cells = limited_voronoi_cells(xy, 0.5 * self.map.sensing_range, self.map.free)
        return [shapely.simplify(c, CELL_SIMPLIFY) for c in cells]

    def intrusions(self, robots: Agents, humans: Agents) -> list[list]:
        """Per robot: the D_s intrusions at this step, ["human", id] and ["obstacle", -1]."""
        limit = self.map.safety_distance - SAFETY_TOLERANCE
        out: list[list] = [[] for _ in robots.ids]
        if not len(robots.ids):
            return out
        if len(humans.ids):
            d = np.hypot(*(robots.xy[:, None] - humans.xy[None]).transpose(2, 0, 1))
            for i, j in zip(*np.nonzero(d < limit), strict=True):
                out[i].append(["human", int(humans.ids[j])])
        for i in np.flatnonzero(self.map.obstacle_distance(robots.xy) < limit):
            out[i].append(["obstacle", -1])
        return out

    def frame(self, step: int, t: float, robots: Agents, humans: Agents,
              plans: dict | None = None, predictions=()) -> dict:
        """One step as the page draws it.  plans: robot id -> (T, 2) [m]."""
        plans = plans or {}
        cells = self.cells(robots.xy)
        intr = self.intrusions(robots, humans)
        rows = []
        for k, rid in enumerate(robots.ids.tolist()):
            x, y = robots.xy[k]
            plan = plans.get(rid)
            rows.append({
                "id": rid, "x": round(float(x), DIGITS), "y": round(float(y), DIGITS),
                "th": round(float(robots.theta[k]), DIGITS), "c": robot_color(rid),
                "cell": _rings(cells[k]),
                "plan": _r(plan) if plan is not None and len(plan) else [],
                "intr": intr[k],
            })
        people = [{"id": int(h), "x": round(float(p[0]), DIGITS), "y": round(float(p[1]), DIGITS),
                   "th": round(float(th), DIGITS)}
                  for h, p, th in zip(humans.ids, humans.xy, humans.theta, strict=True)]
        preds = [{"h": p.human, "r": p.robot, "m": _r(p.means), "e": _r(ellipse_axes(p.covs))}
                 for p in one_prediction_per_human(predictions)]
        return {"step": int(step), "t": round(float(t), 6), "robots": rows, "humans": people,
                "preds": preds}


def membership_events(before: set[int], after: set[int], step: int, t: float) -> list[dict]:
    """Robots that joined or left between two steps, as events."""
    return ([{"step": step, "t": t, "kind": "join", "robot": r} for r in sorted(after - before)]
            + [{"step": step, "t": t, "kind": "leave", "robot": r} for r in sorted(before - after)])


class EventTracker:
    """Turns steps into events when something begins: a robot joins or leaves, a contact
    (a failure of the world's metrics, docs/design.md §7) or a D_s intrusion starts.

    Each event: {step, t, kind: join | leave | contact | intrusion, robot, what, x, y}, with
    the robot's position at that step (its last one for a leave).
    """

    def __init__(self):
        self.robots: dict[int, tuple[float, float]] = {}
        self.intruding: set[tuple[int, str, int]] = set()
        self.failures_seen: set[tuple] = set()
        self.started = False

    def update(self, step: int, t: float, robots: Agents, intrusions: list[list],
               failures=()) -> list[dict]:
        """The events of one step.  intrusions: per robot, as `FrameBuilder.intrusions`;
        failures: every contact so far ({step, robot, kind, other} or FailureRecord)."""
        where = {int(r): (round(float(p[0]), DIGITS), round(float(p[1]), DIGITS))
                 for r, p in zip(robots.ids, robots.xy, strict=True)}
        out = []

        def event(kind, robot, what, xy):
            out.append({"step": int(step), "t": round(float(t), 6), "kind": kind,
                        "robot": int(robot), "what": what, "x": xy[0], "y": xy[1]})

        if self.started:
            for r in sorted(set(where) - set(self.robots)):
                event("join", r, "", where[r])
            for r in sorted(set(self.robots) - set(where)):
                event("leave", r, "", self.robots[r])
        self.started = True
        now = {(int(r), kind, int(other)) for r, row in zip(robots.ids, intrusions, strict=True)
               for kind, other in row}
        for r, kind, other in sorted(now - self.intruding):
            event("intrusion", r, kind if other < 0 else f"{kind} {other}", where[r])
        self.intruding = now
        for f in failures:
            f = f if isinstance(f, dict) else {"step": f.step, "robot": f.robot,
                                                "kind": f.kind, "other": f.other}
            key = (f["step"], f["robot"], f["kind"], f["other"])
            if key in self.failures_seen or f["step"] > step:
                continue
            self.failures_seen.add(key)
            what = f["kind"] if f["other"] < 0 else f"{f['kind']} {f['other']}"
            event("contact", f["robot"], what, where.get(f["robot"], self.robots.get(
                f["robot"], (None, None))))
        self.robots = where
        return out
