"""The world as every robot's sensor: what lies within range R of a robot, nothing more."""

from __future__ import annotations

import numpy as np

from hmpcc.contract.messages import SensedView
from hmpcc.model.geometry import Environment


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
) -> SensedView:
    """The view of robot `robot` at `step`.

    robot_ids: (N,) int; robot_states: (N, nx), positions in the first two columns [m];
    human_ids: (H,) int; human_xy: (H, 2) [m]; sensing_range: R [m].  Neighbours and humans at a
    distance <= R are seen, as are the obstacle pieces and circles within R.
    """
    row = int(np.flatnonzero(robot_ids == robot)[0])
    state = robot_states[row].copy()
    p = state[:2]
    others = np.arange(len(robot_ids)) != row
    d_robots = np.hypot(*(robot_states[:, :2] - p).T)
    seen = others & (d_robots <= sensing_range)
    d_humans = np.hypot(*(human_xy - p).T) if len(human_xy) else np.zeros(0)
    seen_h = d_humans <= sensing_range
    piece_ids = env.pieces_within(p, sensing_range)
    circle_ids = env.circles_within(p, sensing_range)
    return SensedView(
        robot=int(robot),
        step=int(step),
        t=float(t),
        state=state,
        neighbor_ids=robot_ids[seen].astype(int),
        neighbors=robot_states[seen, :2].copy(),
        human_ids=human_ids[seen_h].astype(int),
        humans=human_xy[seen_h].copy().reshape(-1, 2),
        obstacle_ids=np.asarray(piece_ids, dtype=int),
        obstacles=tuple(env.all_pieces[i] for i in piece_ids),
        circles=env.circles[np.asarray(circle_ids, dtype=int)].reshape(-1, 3),
    )
