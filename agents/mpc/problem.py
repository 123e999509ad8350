"""What the MPC is given: the robot (fixed for its life) and the data of one solve."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from agents.mpc.constants import DIRECTION_EPS
from hmpcc.contract.scenario import ControllerConfig, controller_from_table


@dataclass(frozen=True, slots=True)
class RobotModel:
    """The robot: dynamics, horizon, input and speed limits, radius and boundary.

    boundary_normals (K, 2) unit normals and boundary_offsets (K,) [m]: n' p <= b inside,
    already shrunk by the radius. linear: the model's linearization is fixed (the dynamics'
    own ``linear``); has_velocity: the state holds a velocity (double integrator).
    """

    dynamics: object
    dt: float
    horizon: int
    nx: int
    nu: int
    u_min: np.ndarray
    u_max: np.ndarray
    v_max: float
    radius: float
    boundary_normals: np.ndarray
    boundary_offsets: np.ndarray
    linear: bool
    has_velocity: bool

    def speed_bound(self, x0) -> float:
        """[m/s] an upper bound of the robot's planar speed over the horizon."""
        return self.dynamics.speed_bound(x0, self.u_min, self.u_max, self.v_max)

    def stopped_rollout(self, x0):
        """States (T+1, nx) and inputs (T, nu) of the stopped input from x0."""
        return self.dynamics.stopped_rollout(x0, self.horizon, self.dt, self.u_min, self.u_max)

    def shifted(self, u: np.ndarray, states: np.ndarray) -> np.ndarray:
        """The inputs u^1..u^(T-1) followed by the stopped input at the plan's end."""
        last = self.dynamics.stopped_input(states[-1], self.u_min, self.u_max, self.dt)
        return np.vstack([u[1:], last[None]])


def robot_model(dynamics, config: ControllerConfig, dt, u_min, u_max, v_max, radius, boundary):
    """A checked `RobotModel` (ValueError on bad arguments or config)."""
    nu = int(dynamics.nu)
    dt, u_min = float(dt), np.asarray(u_min, dtype=float).reshape(-1)
    u_max = np.asarray(u_max, dtype=float).reshape(-1)
    v_max, radius = float(v_max), float(radius)
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if int(config.horizon) < 1:
        raise ValueError(f"controller.horizon must be >= 1, got {int(config.horizon)}")
    if u_min.shape != (nu,) or u_max.shape != (nu,):
        raise ValueError(f"u_min and u_max need {nu} values, got {u_min}, {u_max}")
    if not (np.all(np.isfinite(u_min)) and np.all(np.isfinite(u_max))):
        raise ValueError("input bounds must be finite")
    if np.any(u_min > u_max):
        raise ValueError(f"inconsistent input bounds: u_min {u_min} > u_max {u_max}")
    if not v_max > 0.0:
        raise ValueError(f"v_max must be > 0, got {v_max}")
    if not radius >= 0.0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    validate_config(config)
    a, b = boundary
    a = np.asarray(a, dtype=float).reshape(-1, 2)
    b = np.asarray(b, dtype=float).reshape(-1)
    if len(a) != len(b) or len(a) == 0:
        raise ValueError(f"boundary needs K >= 1 half-planes, got A {a.shape}, b {b.shape}")
    norm = np.hypot(a[:, 0], a[:, 1])
    if np.any(norm < DIRECTION_EPS) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("boundary half-planes must be finite with non-zero normals")
    return RobotModel(
        dynamics=dynamics,
        dt=dt,
        horizon=int(config.horizon),
        nx=int(dynamics.nx),
        nu=nu,
        u_min=u_min,
        u_max=u_max,
        v_max=v_max,
        radius=radius,
        boundary_normals=a / norm[:, None],
        boundary_offsets=b / norm - radius,  # [m] shrunk by the robot radius
        linear=bool(dynamics.linear),
        has_velocity=bool(dynamics.has_velocity),
    )


def validate_config(cfg: ControllerConfig) -> None:
    """ScenarioError (a ValueError) unless the settings are valid: the scenario's own rules,
    the one place they are written (a config built in code never passed through them)."""
    controller_from_table(dataclasses.asdict(cfg), "controller")


def coverage_scale(cfg: ControllerConfig, mass: float) -> float:
    """s of the coverage cost s |p - C|^2: 1 ("mass", divided by M) or M ("none")."""
    return 1.0 if cfg.coverage_scale == "mass" else max(float(mass), 0.0)


@dataclass(frozen=True, slots=True)
class Problem:
    """The data of one solve (see ``HmpccMpc.solve``), as float arrays of checked shapes."""

    x0: np.ndarray
    centroid: np.ndarray
    mass: float
    pieces: tuple[np.ndarray, ...]
    circles: np.ndarray
    neighbors: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    finite: bool = dataclasses.field(init=False)  # every number finite (checked once)

    def __post_init__(self):
        data = (self.x0, self.centroid, self.circles, self.neighbors, self.means, self.covs)
        finite = all(np.isfinite(d).all() for d in (*data, *self.pieces)) and bool(
            np.isfinite(self.mass)
        )
        object.__setattr__(self, "finite", finite)

    def key(self) -> tuple:
        """The bytes of everything the per-solve rows depend on (not the centroid or mass):
        the means' first, then the rest (`rest_key`)."""
        return (self.means.tobytes(), *self.rest_key())

    def rest_key(self) -> tuple:
        """`key` without the predicted means: the rows but the chance rows depend on it."""
        data = (self.x0, self.circles, self.neighbors, self.covs, *self.pieces)
        return tuple(v.tobytes() for v in data) + tuple(len(v) for v in self.pieces)


def parse_problem(
    model: RobotModel, x0, centroid, mass, obstacles, circles, neighbors, human_means, human_covs
) -> Problem:
    """The arguments of ``HmpccMpc.solve`` as a `Problem` (ValueError on wrong shapes)."""
    t = model.horizon
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.shape != (model.nx,):
        raise ValueError(f"x0 needs {model.nx} values, got {x0.shape}")
    centroid = np.asarray(centroid, dtype=float).reshape(-1)
    if centroid.shape != (2,):
        raise ValueError(f"centroid needs 2 values, got {centroid.shape}")
    pieces = tuple(np.asarray(v, dtype=float).reshape(-1, 2) for v in obstacles)
    circles = np.zeros((0, 3)) if circles is None else np.asarray(circles, float).reshape(-1, 3)
    neighbors = (
        np.zeros((0, 2)) if neighbors is None else np.asarray(neighbors, float).reshape(-1, 2)
    )
    means = np.zeros((0, t, 2)) if human_means is None else np.asarray(human_means, float)
    covs = np.zeros((0, t, 2, 2)) if human_covs is None else np.asarray(human_covs, float)
    if means.shape[1:] != (t, 2) or covs.shape != (len(means), t, 2, 2):
        raise ValueError(
            f"human predictions must be (H, {t}, 2) and (H, {t}, 2, 2), "
            f"got {means.shape} and {covs.shape}"
        )
    return Problem(x0, centroid, mass, pieces, circles, neighbors, means, covs)
