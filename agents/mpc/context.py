"""`SolveContext`: everything fixed during one solve, prepared once from its `Problem`.

Rows that no plan can make active are left out: obstacles, humans and neighbours farther than
the robot can travel in the horizon (plus D_s); the true constraint then holds along any plan,
and its linearized row would only add conservatism.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from agents.mpc.constants import DIRECTION_EPS, PRUNE_PAD
from agents.mpc.humans import ChanceForm, HumanRows, select_humans
from agents.mpc.obstacles import ObstacleSelection, select_obstacles
from agents.mpc.relax import ObstacleStop, free_response, hard_row_bounds, obstacle_stop


@dataclass(frozen=True, slots=True)
class NeighborRows:
    """Buffered Voronoi cell rows n' p~ <= offsets (centred on p_0), padded to max_neighbors:
    normals (N, 2) unit, towards each neighbour; offsets (N,) [m] |p_l - p_0| / 2 - radius
    (+inf in unused slots)."""

    normals: np.ndarray
    offsets: np.ndarray


@dataclass(frozen=True, slots=True)
class SolveContext:
    """What is fixed for one solve.

    p0 (2,) [m]; obstacles, neighbors (or None), humans (or None): the rows of this solve;
    relinearize: whether SQP iterations after the first may change the QP; obstacle_stop:
    the relaxed obstacle rows (or None); bnd_offsets (K,) [m] centred boundary offsets;
    base_a, base_lo, base_hi: A's data and the bounds every SQP iteration starts from.
    Linear model: stop (T, nx) the centred stopped trajectory, free (T, nx) its free response
    (None when no row needs it). Unicycle: u_stop (T nu,) the stopped inputs (None: 0).
    """

    p0: np.ndarray
    obstacles: ObstacleSelection
    neighbors: NeighborRows | None
    humans: HumanRows | None
    relinearize: bool
    obstacle_stop: ObstacleStop | None
    bnd_offsets: np.ndarray
    base_a: np.ndarray
    base_lo: np.ndarray
    base_hi: np.ndarray
    stop: np.ndarray | None
    free: np.ndarray | None
    u_stop: np.ndarray | None


def select_neighbors(p0, neighbors, radius: float, far: float, n_max: int):
    """`NeighborRows` of the nearest neighbours whose cell boundary is within ``far`` [m]."""
    d = neighbors - p0
    dist = np.hypot(d[:, 0], d[:, 1])
    keep = np.argsort(dist, kind="stable")
    near = (dist[keep] > DIRECTION_EPS) & (0.5 * dist[keep] - radius < far)
    keep = keep[near][:n_max]
    if not len(keep):
        return None
    nn = np.zeros((n_max, 2))
    off = np.full(n_max, np.inf)
    nn[: len(keep)] = d[keep] / dist[keep, None]
    off[: len(keep)] = 0.5 * dist[keep] - radius
    return NeighborRows(nn, off)


def _human_rows(model, layout, prob, chance: ChanceForm) -> HumanRows | None:
    """The `HumanRows` of a `Problem`, or None."""
    if not (layout.n_hum and len(prob.means)):
        return None
    reach = model.horizon * model.dt * model.speed_bound(prob.x0)  # [m]
    return select_humans(prob.x0[:2], prob.means, prob.covs, reach, model.horizon,
                         layout.n_hum, chance)


def _relinearize(model, n_obs: int, humans: HumanRows | None) -> bool:
    """Whether the SQP relinearizes: the model, or an obstacle or chance row, moves with it."""
    return not model.linear or n_obs > 0 or humans is not None


def _needs_free(model, humans: HumanRows | None, stop_rows: ObstacleStop | None) -> bool:
    """Whether the solve needs the free response: a linear model's chance or relaxed rows."""
    return model.linear and (humans is not None or stop_rows is not None)


def build_context(model, cfg, layout, values, prob, edges, chance: ChanceForm,
                  like: SolveContext | None = None) -> SolveContext:
    """The `SolveContext` of a `Problem` (edges: the pieces' `EdgeTable`, or None; chance: how
    the chance rows are written, `ChanceForm.of(cfg)` worked out once per robot).

    like: the context of a problem that differs from this one in the predicted means alone
    (the safety stage's escape solves move step T's): its other rows are taken as they are.
    """
    humans = _human_rows(model, layout, prob, chance)
    if like is not None:
        free = None
        if _needs_free(model, humans, like.obstacle_stop):
            free = (like.free if like.free is not None
                    else free_response(values.linear.a, values.linear.a @ prob.x0 - prob.x0))
        return replace(like, humans=humans, free=free,
                       relinearize=_relinearize(model, like.obstacles.count, humans))
    t, x0 = model.horizon, prob.x0
    p0 = x0[:2]
    reach = t * model.dt * model.speed_bound(x0)  # [m]
    min_distance = cfg.safety_distance + cfg.obstacle_margin
    far = reach + cfg.safety_distance + cfg.obstacle_margin + PRUNE_PAD
    obstacles, at_p0, sel_p = select_obstacles(p0, edges, prob.circles, far, layout.n_obs)
    neighbors = None
    if layout.n_nbr and len(prob.neighbors):
        neighbors = select_neighbors(p0, prob.neighbors, model.radius, far, layout.n_nbr)

    n_obs = obstacles.count
    relinearize = _relinearize(model, n_obs, humans)
    if n_obs or model.linear:  # the true stopped trajectory (T+1, nx)
        xs, _ = model.stopped_rollout(x0)
    stop_rows = None
    if n_obs:
        stop_rows = obstacle_stop(obstacles, xs, p0, at_p0, sel_p, min_distance)
    bnd_offsets = model.boundary_offsets - model.boundary_normals @ p0  # centred (K,)
    a = values.a_template.copy()
    if neighbors is not None:
        a[layout.pos_nbr] = neighbors.normals
    lo, hi = values.l0.copy(), values.u0.copy()
    stop = free = u_stop = None
    if model.linear:  # the model, and so every hard row, is fixed for the whole solve
        e_k = values.linear.a @ x0 - x0  # affine terms of the centred model
        lo[layout.dyn] = hi[layout.dyn] = e_k
        stop = xs[1:] - x0  # (T, nx) centred stopped trajectory
        hard_row_bounds(model, layout, x0, stop, lo, hi, bnd_offsets, neighbors)
        if _needs_free(model, humans, stop_rows):
            free = free_response(values.linear.a, e_k)
    else:  # the stopped input of a model without velocity state is constant
        u_s = model.dynamics.stopped_input(x0, model.u_min, model.u_max, model.dt)
        u_stop = None if not u_s.any() else np.tile(u_s, t)  # (T nu,), None: 0
    return SolveContext(
        p0=p0,
        obstacles=obstacles,
        neighbors=neighbors,
        humans=humans,
        relinearize=relinearize,
        obstacle_stop=stop_rows,
        bnd_offsets=bnd_offsets,
        base_a=a,
        base_lo=lo,
        base_hi=hi,
        stop=stop,
        free=free,
        u_stop=u_stop,
    )
