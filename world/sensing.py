"""The world as every robot's sensor: what lies within range R of a robot, nothing more.

`Perception` (the scenario's ``[sensing]``, docs/design.md §5) then makes the humans of a view
imperfect: hidden behind obstacles, missed, or reported with noise.  Ground truth is untouched.

`sense_all` builds the views of the whole team in one pass, for the cost of a tick at scale
(docs/design.md §3, "Scale"): a k-d tree over robots and one over humans give each robot's
candidates, the obstacle pieces' distances come from one vectorized call for all robots, and
each candidate is then kept by the same exact test as `sense` (``distance <= R``, computed the
same way), so a view is the same bytes whichever function built it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from hmpcc.contract.messages import SensedView
from hmpcc.model.geometry import Environment
from world.perception import Perception

# a k-d tree's candidates reach a little beyond R, so that the exact test alone decides the edge
CANDIDATE_MARGIN = 1e-6  # [m]
PIECE_CHUNK = 100_000  # (robots x piece edges) per vectorized distance call: bounded memory


def sense(
    robot: int,
    step: int,
    t: float,
    robot_ids: np.ndarray,
    robot_states: np.ndarray,
    human_ids: np.ndarray,
    human_xy: np.ndarray,
    env: Environment,
    sensing_range: float,
    perception: Perception | None = None,
) -> SensedView:
    """The view of robot `robot` at `step`.

    robot_ids: (N,) int; robot_states: (N, nx), positions in the first two columns [m];
    human_ids: (H,) int; human_xy: (H, 2) [m]; sensing_range: R [m].  Neighbours and humans at a
    distance <= R are seen, as are the obstacle pieces and circles within R; `perception`
    (None: perfect) then hides, misses or blurs the humans.
    """
    row = int(np.flatnonzero(robot_ids == robot)[0])
    p = robot_states[row, :2]
    others = np.arange(len(robot_ids)) != row
    d_robots = np.hypot(*(robot_states[:, :2] - p).T)
    seen = np.flatnonzero(others & (d_robots <= sensing_range))
    d_humans = np.hypot(*(human_xy - p).T) if len(human_xy) else np.zeros(0)
    seen_h = np.flatnonzero(d_humans <= sensing_range)
    piece_ids = env.pieces_within(p, sensing_range)
    circle_ids = env.circles_within(p, sensing_range)
    humans = human_xy[seen_h]
    if perception is not None:
        [(seen_h, humans)] = perception.apply(step, robot_ids[row:row + 1], p[None], [seen_h],
                                               human_ids, human_xy)
    return _view(robot, step, t, robot_states[row], robot_ids, robot_states, seen, human_ids,
                 humans, seen_h, env, piece_ids, circle_ids)


def sense_all(
    step: int,
    t: float,
    robot_ids: np.ndarray,
    robot_states: np.ndarray,
    human_ids: np.ndarray,
    human_xy: np.ndarray,
    env: Environment,
    sensing_range: float,
    perception: Perception | None = None,
) -> dict[int, SensedView]:
    """The view of every robot at `step`, by id: each equal to `sense` of that robot (the
    perception of all the robots' humans is worked out in one vectorized call)."""
    n = len(robot_ids)
    if n == 0:
        return {}
    xy = robot_states[:, :2]
    human_xy = np.asarray(human_xy, float).reshape(-1, 2)
    reach = sensing_range + CANDIDATE_MARGIN
    near_robots = cKDTree(xy).query_ball_point(xy, reach)
    near_humans = (cKDTree(human_xy).query_ball_point(xy, reach) if len(human_xy)
                   else [[] for _ in range(n)])
    piece_d = _piece_distances(env, xy)
    seen_humans = []
    for row in range(n):
        cand_h = np.array(sorted(near_humans[row]), dtype=int)
        seen_humans.append(cand_h[np.hypot(*(human_xy[cand_h] - xy[row]).T) <= sensing_range]
                           if len(cand_h) else cand_h)
    if perception is None:
        sensed = [(seen_h, human_xy[seen_h]) for seen_h in seen_humans]
    else:
        sensed = perception.apply(step, robot_ids, xy, seen_humans, human_ids, human_xy)
    views = {}
    for row in range(n):
        p = xy[row]
        cand = np.array(sorted(near_robots[row]), dtype=int)
        cand = cand[cand != row]
        seen = cand[np.hypot(*(xy[cand] - p).T) <= sensing_range] if len(cand) else cand
        piece_ids = np.flatnonzero(piece_d[row] <= sensing_range)
        circle_ids = env.circles_within(p, sensing_range)
        rid = int(robot_ids[row])
        seen_h, humans = sensed[row]
        views[rid] = _view(rid, step, t, robot_states[row], robot_ids, robot_states, seen,
                           human_ids, humans, seen_h, env, piece_ids, circle_ids)
    return views


def _piece_distances(env: Environment, xy: np.ndarray) -> np.ndarray:
    """(N, P) [m] distance of every robot to every piece of `env.all_pieces`, in chunks."""
    edges = max(1, sum(len(piece) for piece in env.all_pieces))
    chunk = max(1, PIECE_CHUNK // edges)
    if not env.all_pieces:
        return np.zeros((len(xy), 0))
    return np.concatenate([env.pieces_distance(xy[i:i + chunk])
                           for i in range(0, len(xy), chunk)])


def _view(robot, step, t, state, robot_ids, robot_states, seen, human_ids, humans, seen_h,
          env, piece_ids, circle_ids) -> SensedView:
    """humans: (len(seen_h), 2) [m] the reported positions of the humans human_ids[seen_h]."""
    return SensedView(
        robot=int(robot),
        step=int(step),
        t=float(t),
        state=np.array(state, float),
        neighbor_ids=robot_ids[seen].astype(int),
        neighbors=robot_states[seen, :2].copy(),
        human_ids=human_ids[seen_h].astype(int),
        humans=np.array(humans, float).reshape(-1, 2),
        obstacle_ids=np.asarray(piece_ids, dtype=int),
        obstacles=tuple(env.all_pieces[i] for i in piece_ids),
        circles=env.circles[np.asarray(circle_ids, dtype=int)].reshape(-1, 3),
    )
