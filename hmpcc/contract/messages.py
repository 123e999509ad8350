"""Every message of the project, as typed frozen values (docs/design.md §2).

Why here: all the message classes live in this one module, whoever sends them, so that the
pure code (sensing, controllers, metrics) and the transport share one definition, and the pure
code never sees msgpack.  Each field is declared once, with its wire kind from
`hmpcc.contract.wire` (``neighbors: np.ndarray = floats(("neighbor_ids", 2))``): that one
declaration is the field's layout on the wire and the rules a decoder checks, so
`hmpcc.contract.protocol` (key expressions, the msgpack envelope) has no code per message.

Arrays are float64 and ids int64, one row per agent; shapes below use the names of the id
arrays they follow (K neighbours, H humans, ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hmpcc.contract.scenario import ControllerConfig, ScenarioError, controller_from_table
from hmpcc.contract.scenario.limits import MAX_COMPONENTS, MAX_VERTICES
from hmpcc.contract.wire import (
    arrays,
    counts,
    flag,
    floats,
    ids,
    integer,
    nested,
    number,
    numbers,
    records,
    table,
    text,
)

# kill: the world drops `robot`; leave: a robot exits by itself; crash: a robot kills itself
# abruptly; stop: the world ends the run; dropped: the world tells a robot it was dropped (it
# missed too many steps), which joins again as a new member
CONTROL_OPS = ("kill", "leave", "crash", "stop", "dropped")
MAX_INPUTS = 8  # nu, nx of any model are below this
FAILURE_KINDS = ("obstacle", "human", "robot", "boundary")


# -- the rules a field's kind does not say (value, fields decoded before it) -> problem --------


def _radii_positive(circles: np.ndarray, got: dict):
    if circles.size and circles[:, 2].min() <= 0.0:
        return "out of range", "radius <= 0"
    return None


def _non_negative(weights: np.ndarray, got: dict):
    if weights.min() < 0.0:
        return "out of range", "need >= 1 weight, all >= 0"
    return None


def _not_below_u_min(u_max: np.ndarray, got: dict):
    if np.any(got["u_min"] > u_max):
        return "out of range", "need u_min <= u_max, nu >= 1"
    return None


def _position_or_pose(at: np.ndarray | None, got: dict):
    if at is not None and len(at) not in (2, 3):
        return "wrong shape", f"expected [x, y] or [x, y, theta], got {len(at)}"
    return None


def _kill_names_a_robot(robot: int | None, got: dict):
    if got["op"] == "kill" and robot is None:
        return "missing", "kill needs a robot id"
    return None


def _controller(d: dict) -> ControllerConfig:
    """The map's controller table, by the scenario file's rules (every field given)."""
    missing = sorted(set(ControllerConfig.__dataclass_fields__) - set(d))
    if missing:
        raise ScenarioError(f"the map: controller.{missing[0]}: missing")
    return controller_from_table(d, "the map")


# -- world -> robot ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SensedView:
    """What robot `robot` senses at `step` (only what lies within its range R)."""

    robot: int = integer()
    step: int = integer()
    t: float = number(low=0.0)  # [s]
    state: np.ndarray = floats((None,), min_rows=1, max_rows=MAX_INPUTS)  # (nx,) [m, m/s, rad]
    neighbor_ids: np.ndarray = ids()  # (K,)
    neighbors: np.ndarray = floats(("neighbor_ids", 2))  # (K, 2) [m] robots within R
    human_ids: np.ndarray = ids()  # (H,)
    humans: np.ndarray = floats(("human_ids", 2))  # (H, 2) [m] humans within R
    obstacle_ids: np.ndarray = ids()  # (P,) the convex obstacle pieces within R (stable ids)
    # P arrays (V_p, 2) [m], the vertices (CCW) of those convex pieces
    obstacles: tuple[np.ndarray, ...] = arrays((None, 2), count="obstacle_ids", min_rows=3,
                                               max_rows=MAX_VERTICES)
    # (C, 3) [m] rows [cx, cy, radius] of round obstacles within R
    circles: np.ndarray = floats((None, 3), check=_radii_positive)


@dataclass(frozen=True, slots=True, kw_only=True)
class RobotSpec:
    """What a robot may know before it senses anything (the world's map, docs/design.md §2).

    Built from a resolved scenario by the world; the robot's controller is built from this
    alone.  Keyword-only, so that the fields can stand in wire order.
    """

    dt: float = number(positive=True)  # [s]
    boundary: np.ndarray = floats((None, 2), min_rows=3, max_rows=MAX_VERTICES)  # (V, 2) [m]
    density_weights: np.ndarray = floats((None,), min_rows=1, max_rows=MAX_COMPONENTS,
                                         check=_non_negative)  # (K,)
    density_means: np.ndarray = floats(("density_weights", 2))  # (K, 2) [m]
    density_covs: np.ndarray = floats(("density_weights", 2, 2))  # (K, 2, 2) [m^2]
    dynamics: str = text()
    sensing_range: float = number(positive=True)  # R [m]
    radius: float = number(positive=True)  # [m]
    u_min: np.ndarray = floats((None,), min_rows=1, max_rows=MAX_INPUTS)  # (nu,)
    u_max: np.ndarray = floats(("u_min",), check=_not_below_u_min)  # (nu,)
    v_max: float = number(positive=True)  # [m/s]
    # the world ticks on the wall clock (robots then watch for silence)
    realtime: bool = flag(default=False)
    # the scenario's [controller] table, every field resolved
    controller: ControllerConfig = table(_controller)
    # this run of the world, drawn afresh each time it starts (0: none): commands carry it, so
    # a command recorded in another run with the same run id is not this run's
    instance: int = integer(default=0, omit=True)


@dataclass(frozen=True, slots=True)
class JoinRequest:
    """A robot asks the world for an id. ``at``: (2,) [m] or (3,) [m, m, rad], None = any."""

    at: np.ndarray | None = floats((None,), default=None, nullable=True, check=_position_or_pose)
    host: str = text(default="")


@dataclass(frozen=True, slots=True)
class JoinReply:
    """The world's answer: the robot's id, its initial state (nx,), and the map."""

    robot: int = integer()
    state: np.ndarray = floats((None,), min_rows=1)
    spec: RobotSpec = nested(RobotSpec)
    # a secret of this membership (0: none): the world keeps only commands that carry it, and
    # only the querier sees the reply
    ticket: int = integer(default=0, omit=True)


@dataclass(frozen=True, slots=True)
class ErrorReply:
    """A query the world refuses (e.g. no free pose), with a reason for humans."""

    error: str = text()
    # the refusal is for now only (e.g. every slot reserved before step 0): ask again later
    retry: bool = flag(default=False, omit=True)


# -- robot -> world ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SolverStats:
    """How a controller step went, as a robot reports it with its command."""
    status: str = text(default="solved")  # OSQP status of the last solve, or "closed_form"
    iterations: int = integer(default=0)  # SQP iterations (HMPCC), 0 for the baseline
    qp_iterations: int = integer(default=0)  # OSQP iterations summed over the SQP iterations
    solve_ms: float = number(low=0.0, default=0.0)  # [ms] wall time of the controller step
    slack: float = number(low=0.0, default=0.0)  # sum of slack used
    fallback: bool = flag(default=False)  # True when the plan is a fallback (failed solve)
    # where the input came from (summary.json solver.command_sources): "solve" (an OSQP
    # solution of the MPC), "fallback", "manoeuvre"; a user's controller says what it likes
    source: str = text(default="solve", omit=True)
    timings: dict = numbers()  # [ms] per phase: cell, integrals, ...
    # the robot's dropped messages so far in this membership, by reason (docs/design.md §2);
    # left out of the message while there are none
    dropped: dict = counts(omit=True)
    # the controller raised on this view: "ExceptionType: message" (the input is then the
    # dynamics' stop input); the world records it as a failure and ends the run unless told to
    # keep going (docs/design.md §7).  Left out of the message while empty
    error: str = text(default="", omit=True)


@dataclass(frozen=True, slots=True)
class Command:
    """A robot's answer to the view of `step`; `u` (nu,) is the input (its meaning follows the
    dynamics), `plan` (T, 2) [m] the planned positions p^1..p^T (empty for none)."""

    robot: int = integer()
    step: int = integer()
    u: np.ndarray = floats((None,), min_rows=1, max_rows=MAX_INPUTS)
    plan: np.ndarray = floats((None, 2))
    prediction_ids: np.ndarray = ids()  # (H,) humans predicted
    prediction_means: np.ndarray = floats(("prediction_ids", None, 2))  # (H, T, 2) [m]
    # (H, T, 2, 2) [m^2]
    prediction_covs: np.ndarray = floats(("prediction_ids", ("prediction_means", 1), 2, 2))
    stats: SolverStats = nested(SolverStats)
    instance: int = integer(default=0, omit=True)  # the run's (RobotSpec.instance)
    ticket: int = integer(default=0, omit=True)  # the membership's (JoinReply.ticket)


# -- world -> anyone ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class WorldState:
    """Ground truth after step ``step`` (for viewers, recorders, echo)."""

    step: int = integer()
    t: float = number(low=0.0)  # [s]
    robot_ids: np.ndarray = ids()  # (N,)
    robot_states: np.ndarray = floats(("robot_ids", None))  # (N, nx) [m, m/s, rad]
    human_ids: np.ndarray = ids()  # (H,)
    humans: np.ndarray = floats(("human_ids", 2))  # (H, 2) [m]
    human_headings: np.ndarray = floats(("human_ids",))  # (H,) [rad]
    # (N,) [ms] each robot's last controller step, -1: none yet (None is sent as all -1)
    solve_ms: np.ndarray | None = floats(("robot_ids",), fill=-1.0, default=None)


@dataclass(frozen=True, slots=True)
class Failure:
    """A contact that began at ``step``: ``kind`` is one of FAILURE_KINDS."""

    step: int = integer()
    robot: int = integer()
    kind: str = text(FAILURE_KINDS)
    other: int = integer(low=-1, default=-1)  # the human's or robot's id, -1: obstacle, boundary


@dataclass(frozen=True, slots=True)
class Metrics:
    """Coverage at ``step`` and safety so far (docs/design.md §7); distances are running
    minima [m], +inf while there was nothing to measure."""

    step: int = integer()
    t: float = number(low=0.0)  # [s]
    H: float = number()
    E: float = number()
    Hr: float = number(default=0.0)
    min_robot_robot: float = number(low=0.0, allow_inf=True, default=math.inf)  # [m]
    min_robot_human: float = number(low=0.0, allow_inf=True, default=math.inf)  # [m]
    min_robot_obstacle: float = number(low=0.0, allow_inf=True, default=math.inf)  # [m]
    success: bool = flag(default=True)
    safe: bool = flag(default=True)
    failures: tuple[Failure, ...] = records(Failure)  # rows [step, robot, kind, other]


# -- launcher -> world or robot ----------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Control:
    """A launcher request: "kill" (world drops ``robot``), "leave" (a robot exits), "crash" (a
    robot kills itself abruptly, as `kill --hard` across hosts), "stop" (the world ends the run)."""

    op: str = text(CONTROL_OPS)
    robot: int | None = integer(default=None, nullable=True, check=_kill_names_a_robot)
