"""Typed, frozen scenario configuration (DESIGN §8): the contract of the scenario TOML.

Every parameter has exactly one default, here.  Loading, validation, resolution of the random
parts and writing back live below the dataclasses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

Point = tuple[float, float]
Polygon = tuple[Point, ...]

# One random stream per purpose, so that writing one part out explicitly changes no other.
STREAM_DENSITY = 0
STREAM_INITIAL = 1
STREAM_HUMANS = 2
STREAM_NOISE = 3


def rng_for(seed: int, stream: int) -> np.random.Generator:
    """The generator of one purpose (``STREAM_*``) for a scenario seed."""
    return np.random.default_rng([int(seed), int(stream)])


@dataclass(frozen=True, slots=True)
class Circle:
    center: Point
    radius: float  # [m]


@dataclass(frozen=True, slots=True)
class Component:
    weight: float
    mean: Point  # [m]
    cov: tuple[Point, Point]  # [m^2], symmetric positive definite


@dataclass(frozen=True, slots=True)
class EnvironmentConfig:
    boundary: Polygon = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0))  # [m]
    obstacles: tuple[Polygon, ...] = ()  # [m]
    circles: tuple[Circle, ...] = ()


@dataclass(frozen=True, slots=True)
class DensityConfig:
    components: tuple[Component, ...] = ()
    random_components: int = 2  # used when `components` is empty: drawn from the seed
    random_cov: float = 1.75  # [m^2] isotropic covariance of each drawn component


@dataclass(frozen=True, slots=True)
class RobotsConfig:
    count: int = 6
    dynamics: str = "single_integrator"  # single_integrator | double_integrator | unicycle
    sensing_range: float = 5.0  # R [m]; cells have radius R/2
    radius: float = 0.1  # [m]
    initial: tuple[tuple[float, ...], ...] | None = None  # rows [x, y] or [x, y, theta]
    u_min: tuple[float, ...] | None = None  # None: the dynamics' default
    u_max: tuple[float, ...] | None = None
    v_max: float = 1.5  # [m/s] double-integrator speed limit (per axis)
    start_clearance: float | None = None  # [m]; None: 3 * controller.safety_distance


@dataclass(frozen=True, slots=True)
class HumansConfig:
    count: int = 0
    radius: float = 0.25  # [m]
    speed: float = 1.0  # [m/s]
    turn_sigma: float = 1.0  # [rad/s] std of the heading rate
    initial: tuple[tuple[float, float, float], ...] | None = None  # rows [x, y, heading]


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    kind: str = "hmpcc"  # hmpcc | baseline
    horizon: int = 10  # T
    alpha: float = 0.1  # risk level of the human chance constraint
    safety_distance: float = 0.5  # D_s [m]
    # HMPCC
    slack_weight: float = 100.0  # Omega
    input_weight: float = 0.1  # R = input_weight * I
    coverage_scale: str = "mass"  # mass: cost sum_j |p^j - C|^2 ; none: M |p^j - C|^2
    sqp_iterations: int = 3
    sqp_tolerance: float = 1e-3  # [m] stop SQP when the plan moves less than this
    robot_avoidance: str = "bvc"  # bvc | none
    predictor: str = "constant_velocity"  # constant_velocity | static
    history: int = 5  # M, sensed positions used by the predictor
    human_cov0: float = 0.1  # [m^2] isotropic Sigma^0
    human_cov_growth: float = 0.1  # [m^2] isotropic Q added per step
    obstacle_margin: float = 0.01  # [m] added to D_s in the QP, to absorb the solver tolerance
    max_obstacles: int = 12  # reserved obstacle rows per step (nearest pieces first)
    max_humans: int = 8  # reserved human rows per step (nearest first)
    max_neighbors: int = 8  # reserved neighbour rows per step (nearest first)
    # baseline
    gain: float = 0.8  # k
    repulsion_range: float = 2.0  # D_rep [m]
    repulsion_gamma: float = 2.0
    velocity_gain: float = 2.0  # k_v [1/s], double integrator
    # real time
    late_ticks: int = 3


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str = "default"
    seed: int = 0
    dt: float = 0.1  # [s]
    duration: float = 15.0  # [s]
    environment: EnvironmentConfig = field(default_factory=EnvironmentConfig)
    density: DensityConfig = field(default_factory=DensityConfig)
    robots: RobotsConfig = field(default_factory=RobotsConfig)
    humans: HumansConfig = field(default_factory=HumansConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)

    @property
    def steps(self) -> int:
        """Number of simulation steps: duration / dt, rounded."""
        return int(round(self.duration / self.dt))


class ScenarioError(ValueError):
    """A scenario that cannot run; the message names the key and the file."""
