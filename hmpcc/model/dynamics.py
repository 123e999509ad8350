"""Robot motion models shared by the world (which integrates them) and the robots (which plan).

All three are forward-Euler discretizations of x' = f(x) + g(x) u (docs/design.md §4):

- ``single_integrator``: x = [px, py], u = [vx, vy] [m/s]; p+ = p + u dt
- ``double_integrator``: x = [px, py, vx, vy], u = [ax, ay] [m/s^2];
  p+ = p + v dt, v+ = v + u dt
- ``unicycle``: x = [px, py, theta], u = [v, omega] [m/s, rad/s];
  p+ = p + v [cos theta, sin theta] dt, theta+ = theta + omega dt (theta is not wrapped)

Every method accepts one state ``(nx,)`` or a batch ``(..., nx)`` (one row per robot, or one row
per horizon step), with inputs broadcast the same way.

Each model answers the questions a planner asks of it, so that no caller checks a model's name:
``has_velocity`` (the state holds a velocity: the robot cannot stop at once), ``linear`` (its
linearization is fixed), ``has_heading``, ``speed_bound`` (how fast it can move over a plan),
``braking_rollout`` (where it comes to rest braking as hard as it may, from a batch of states),
``direction_inputs`` (inputs that drive it along given directions: tracking a direction) and
``velocity_input`` (the input that tracks a planar velocity: the baseline's law).

>>> import numpy as np
>>> dyn = make_dynamics("double_integrator")
>>> dyn.step(np.array([0.0, 0.0, 1.0, 0.0]), np.array([0.0, 1.0]), 0.1)
array([0.1, 0. , 1. , 0.1])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

# [input units] symmetric default bound of every input component: the authors' +-1.5 (velocity
# [m/s], acceleration [m/s^2], or v [m/s] and omega [rad/s])
DEFAULT_INPUT_BOUND = 1.5
TURN_FIRST = 0.35  # [rad] a unicycle's turn-first direction inputs drive only once this lined up


def _bounds(nu: int, u_min, u_max) -> tuple[np.ndarray, np.ndarray]:
    lo = np.full(nu, -DEFAULT_INPUT_BOUND) if u_min is None else np.asarray(u_min, dtype=float)
    hi = np.full(nu, DEFAULT_INPUT_BOUND) if u_max is None else np.asarray(u_max, dtype=float)
    return lo, hi


def _row(row) -> np.ndarray:
    r = np.asarray(row, dtype=float).ravel()
    if r.size not in (2, 3):
        raise ValueError(f"an initial row is [x, y] or [x, y, theta], got {r.size} values")
    return r


def _with_start(x0: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """x0 (n,) as row 0 before the rows rest (..., T, n): (..., T+1, n)."""
    out = np.empty((*rest.shape[:-2], rest.shape[-2] + 1, rest.shape[-1]))
    out[..., 0, :] = x0
    out[..., 1:, :] = rest
    return out


def _hold(states, steps: int) -> np.ndarray:
    """Positions (..., steps, 2) of robots that stop at once: their own, repeated."""
    p = np.asarray(states, dtype=float)[..., :2]
    return np.repeat(p[..., None, :], max(int(steps), 0), axis=-2)


def condensed(a_k, b_k, e_k) -> tuple[np.ndarray, np.ndarray]:
    """Input-to-state map and free response of a time-varying linear model.

    For x^(j+1) = A_j x^j + B_j u^j + e_j from x^0 = 0, with a_k (T, nx, nx), b_k (T, nx, nu)
    and e_k (T, nx): x^(j+1) = sum_k G[j, :, k] u^k + free[j]. Returns ``G (T, nx, T, nu)`` and
    ``free (T, nx)``.
    """
    t, nx, nu = b_k.shape
    g = np.zeros((t, nx, t * nu))
    free = np.empty((t, nx))
    free[0] = e_k[0]
    g[0, :, 0:nu] = b_k[0]
    for j in range(1, t):
        g[j] = a_k[j] @ g[j - 1]
        g[j, :, j * nu : (j + 1) * nu] = b_k[j]
        free[j] = a_k[j] @ free[j - 1] + e_k[j]
    return g.reshape(t, nx, t, nu), free


@dataclass(frozen=True, slots=True)
class SingleIntegrator:
    """p+ = p + u dt; state [px, py] [m], input [vx, vy] [m/s]."""

    name: ClassVar[str] = "single_integrator"
    nx: ClassVar[int] = 2  # state size
    nu: ClassVar[int] = 2  # input size
    has_velocity: ClassVar[bool] = False  # the input is the velocity: it stops at once
    linear: ClassVar[bool] = True  # x+ = A x + B u with A, B fixed: nothing to relinearize
    has_heading: ClassVar[bool] = False  # the state holds no heading

    def step(self, x, u, dt: float) -> np.ndarray:
        """Next state(s): x (..., 2) [m], u (..., 2) [m/s], dt [s] -> (..., 2) [m]."""
        return np.asarray(x, dtype=float) + np.asarray(u, dtype=float) * dt

    def rollout(self, x0, us, dt: float) -> np.ndarray:
        """States (..., T+1, 2) from x0 (2,) under inputs us (..., T, 2) [m/s] (a batch of
        input sequences: one rollout each, the same numbers as one by one); row 0 is x0."""
        x0 = np.asarray(x0, dtype=float)
        steps = np.cumsum(np.asarray(us, dtype=float) * dt, axis=-2)
        return _with_start(x0, x0 + steps)

    def stopped_rollout(self, x0, steps: int, dt: float, u_min=None, u_max=None):
        """States (T+1, 2) and inputs (T, 2) of the stopped input held for ``steps`` steps."""
        us = np.broadcast_to(self.stopped_input(np.asarray(x0, float), u_min, u_max), (steps, 2))
        return self.rollout(x0, us, dt), us.copy()

    def braking_rollout(self, states, steps: int, dt: float, u_min=None, u_max=None):
        """Positions (..., steps, 2) [m] after braking from states (..., 2): it stops at once."""
        return _hold(states, steps)

    def direction_inputs(self, x0, directions, shares, horizon: int, dt: float, u_min, u_max,
                         v_max: float) -> np.ndarray:
        """Inputs (D, T, 2): the velocity along each unit direction (D, 2) at its share (D,)
        of the slowest input bound, held for the horizon."""
        lo, hi = np.asarray(u_min, dtype=float), np.asarray(u_max, dtype=float)
        speed = np.asarray(shares, dtype=float) * float(np.min(np.abs(np.concatenate([lo, hi]))))
        u = np.clip(np.asarray(directions, dtype=float) * speed[:, None], lo, hi)
        return np.repeat(u[:, None, :], horizon, axis=1)

    def linearize(self, x, u, dt: float):
        """Discrete model x+ = A x + B u + c around (x, u) (exact: the model is linear).

        Returns ``A (..., 2, 2)``, ``B (..., 2, 2)``, ``c (..., 2)``.
        """
        shape = np.broadcast_shapes(np.shape(x)[:-1], np.shape(u)[:-1])
        a = np.broadcast_to(np.eye(2), (*shape, 2, 2)).copy()
        b = np.broadcast_to(dt * np.eye(2), (*shape, 2, 2)).copy()
        return a, b, np.zeros((*shape, 2))

    def default_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(u_min, u_max), each (2,) [m/s]: +-DEFAULT_INPUT_BOUND on each axis."""
        return _bounds(self.nu, None, None)

    def stopped_input(self, x, u_min=None, u_max=None, dt: float | None = None) -> np.ndarray:
        """The safe input (..., 2): zero velocity, clipped into the bounds (default bounds)."""
        lo, hi = _bounds(self.nu, u_min, u_max)
        shape = np.shape(x)[:-1]
        return np.clip(np.zeros((*shape, self.nu)), lo, hi)

    def speed_bound(self, x0, u_min, u_max, v_max: float) -> float:
        """[m/s] an upper bound of the planar speed from x0 under inputs within the bounds."""
        return float(np.hypot(*np.maximum(np.abs(u_min), np.abs(u_max))))

    def velocity_input(self, x, v, gain: float, lookahead: float) -> np.ndarray:
        """The input (2,) that moves the robot at the planar velocity v (2,) [m/s]: v itself
        (gain, lookahead: the other models' tracking parameters, unused)."""
        return np.asarray(v, dtype=float)

    def initial_state(self, row) -> np.ndarray:
        """State (2,) from a scenario row [x, y] or [x, y, theta] (theta unused)."""
        return _row(row)[:2].copy()

    def saturate_state(self, x, v_max: float) -> np.ndarray:
        """No velocity in the state: returns a copy of x."""
        return np.array(x, dtype=float)


@dataclass(frozen=True, slots=True)
class DoubleIntegrator:
    """p+ = p + v dt, v+ = v + u dt; state [px, py, vx, vy] [m, m/s], input [ax, ay] [m/s^2]."""

    name: ClassVar[str] = "double_integrator"
    nx: ClassVar[int] = 4  # state size
    nu: ClassVar[int] = 2  # input size
    has_velocity: ClassVar[bool] = True  # momentum: it needs room to stop
    linear: ClassVar[bool] = True  # x+ = A x + B u with A, B fixed: nothing to relinearize
    has_heading: ClassVar[bool] = False  # the state holds no heading

    def step(self, x, u, dt: float) -> np.ndarray:
        """Next state(s): x (..., 4), u (..., 2) [m/s^2], dt [s] -> (..., 4)."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        p, v = x[..., :2], x[..., 2:4]
        return np.concatenate([p + v * dt, v + u * dt], axis=-1)

    def rollout(self, x0, us, dt: float) -> np.ndarray:
        """States (..., T+1, 4) from x0 (4,) under accelerations us (..., T, 2) (a batch: one
        rollout each, the same numbers as one by one); row 0 is x0."""
        x0 = np.asarray(x0, dtype=float)
        us = np.asarray(us, dtype=float)
        v = _with_start(x0[2:4], x0[2:4] + np.cumsum(us * dt, axis=-2))
        p = _with_start(x0[:2], x0[:2] + np.cumsum(v[..., :-1, :] * dt, axis=-2))
        return np.concatenate([p, v], axis=-1)

    def stopped_rollout(self, x0, steps: int, dt: float, u_min=None, u_max=None):
        """States (T+1, 4) and accelerations (T, 2) of braking toward v = 0 for ``steps`` steps."""
        x0 = np.asarray(x0, dtype=float)
        us = self.braking_inputs(x0, steps, dt, u_min, u_max)
        return self.rollout(x0, us, dt), us

    def braking_inputs(self, states, steps: int, dt: float, u_min=None, u_max=None):
        """Accelerations (..., steps, 2) that brake states (..., 4) toward v = 0 as hard as the
        bounds allow, step by step (``stopped_input`` with dt: never overshooting 0)."""
        lo, hi = _bounds(self.nu, u_min, u_max)
        v = np.array(np.asarray(states, dtype=float)[..., 2:4])
        us = np.empty((*v.shape[:-1], max(int(steps), 0), 2))
        for k in range(us.shape[-2]):  # the braking input depends on the velocity reached
            us[..., k, :] = np.minimum(np.maximum(-v / dt, lo), hi)
            v = v + us[..., k, :] * dt
        return us

    def braking_rollout(self, states, steps: int, dt: float, u_min=None, u_max=None):
        """Positions (..., steps, 2) [m] after 1..steps steps of braking from states (..., 4):
        from 1.5 m/s at 1.5 m/s^2 the robot comes to rest 0.75 m further on."""
        states = np.asarray(states, dtype=float)
        us = self.braking_inputs(states, steps, dt, u_min, u_max)
        return self.rollout_batch(states, us, dt)[..., 1:, :2]

    def rollout_batch(self, x0s, us, dt: float) -> np.ndarray:
        """States (..., T+1, 4) from one start per row x0s (..., 4) under us (..., T, 2)."""
        x0s = np.asarray(x0s, dtype=float)
        v = _with_start(x0s[..., 2:4], x0s[..., None, 2:4] + np.cumsum(us * dt, axis=-2))
        p = _with_start(x0s[..., :2],
                        x0s[..., None, :2] + np.cumsum(v[..., :-1, :] * dt, axis=-2))
        return np.concatenate([p, v], axis=-1)

    def direction_inputs(self, x0, directions, shares, horizon: int, dt: float, u_min, u_max,
                         v_max: float) -> np.ndarray:
        """Accelerations (D, T, 2) toward the velocity along each unit direction (D, 2) at its
        share (D,) of the per-axis speed limit v_max [m/s], from x0's velocity."""
        lo, hi = np.asarray(u_min, dtype=float), np.asarray(u_max, dtype=float)
        dirs = np.asarray(directions, dtype=float)
        target = dirs * (np.asarray(shares, dtype=float) * v_max)[:, None]
        vel = np.broadcast_to(np.asarray(x0, dtype=float)[2:4], (len(dirs), 2)).copy()
        out = np.empty((len(dirs), horizon, 2))
        for k in range(horizon):
            out[:, k] = np.clip((target - vel) / dt, lo, hi)
            vel = vel + out[:, k] * dt
        return out

    def linearize(self, x, u, dt: float):
        """Discrete model x+ = A x + B u + c (exact: the model is linear).

        Returns ``A (..., 4, 4)``, ``B (..., 4, 2)``, ``c (..., 4)``.
        """
        shape = np.broadcast_shapes(np.shape(x)[:-1], np.shape(u)[:-1])
        a0 = np.eye(4)
        a0[0, 2] = a0[1, 3] = dt
        b0 = np.zeros((4, 2))
        b0[2, 0] = b0[3, 1] = dt
        a = np.broadcast_to(a0, (*shape, 4, 4)).copy()
        b = np.broadcast_to(b0, (*shape, 4, 2)).copy()
        return a, b, np.zeros((*shape, 4))

    def default_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(u_min, u_max), each (2,) [m/s^2]: +-DEFAULT_INPUT_BOUND on each axis."""
        return _bounds(self.nu, None, None)

    def stopped_input(self, x, u_min=None, u_max=None, dt: float | None = None) -> np.ndarray:
        """The braking acceleration (..., 2) toward v = 0, within the bounds.

        With ``dt`` [s] it is ``clip(-v / dt, u_min, u_max)`` (stops exactly when the bounds
        allow, never overshoots); without it, the full braking bound against each velocity
        component (zero where that component is zero).
        """
        lo, hi = _bounds(self.nu, u_min, u_max)
        v = np.asarray(x, dtype=float)[..., 2:4]
        if dt is None:
            brake = np.where(v > 0.0, lo, np.where(v < 0.0, hi, 0.0))
        else:
            brake = -v / dt
        return np.clip(brake, lo, hi)

    def speed_bound(self, x0, u_min, u_max, v_max: float) -> float:
        """[m/s] an upper bound of the planar speed from x0: each axis at v_max, or faster
        where x0 already is (braking is bounded)."""
        return float(np.hypot(*np.maximum(v_max, np.abs(np.asarray(x0, dtype=float)[2:4]))))

    def velocity_input(self, x, v, gain: float, lookahead: float) -> np.ndarray:
        """The acceleration (2,) that tracks the planar velocity v (2,) [m/s]: gain [1/s] times
        the velocity error (lookahead unused)."""
        return gain * (np.asarray(v, dtype=float) - np.asarray(x, dtype=float)[2:4])

    def initial_state(self, row) -> np.ndarray:
        """State (4,) at rest from a scenario row [x, y] or [x, y, theta] (theta unused)."""
        r = _row(row)
        return np.array([r[0], r[1], 0.0, 0.0])

    def saturate_state(self, x, v_max: float) -> np.ndarray:
        """Copy of x (..., 4) with each velocity component clamped to [-v_max, v_max] [m/s]."""
        out = np.array(x, dtype=float)
        out[..., 2:4] = np.clip(out[..., 2:4], -v_max, v_max)
        return out


@dataclass(frozen=True, slots=True)
class Unicycle:
    """p+ = p + v [cos th, sin th] dt, th+ = th + w dt; x = [px, py, th], u = [v, w]."""

    name: ClassVar[str] = "unicycle"
    nx: ClassVar[int] = 3  # state size
    nu: ClassVar[int] = 2  # input size
    has_velocity: ClassVar[bool] = False  # v is an input: it stops at once
    linear: ClassVar[bool] = False  # relinearized about each iterate (SQP)
    has_heading: ClassVar[bool] = True  # x[2] is the heading theta [rad]

    def step(self, x, u, dt: float) -> np.ndarray:
        """Next state(s): x (..., 3) [m, m, rad], u (..., 2) [m/s, rad/s], dt [s]."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        th, v, w = x[..., 2], u[..., 0], u[..., 1]
        return np.stack(
            [x[..., 0] + v * np.cos(th) * dt, x[..., 1] + v * np.sin(th) * dt, th + w * dt],
            axis=-1,
        )

    def rollout(self, x0, us, dt: float) -> np.ndarray:
        """States (..., T+1, 3) from x0 (3,) under inputs us (..., T, 2) [m/s, rad/s] (a batch:
        one rollout each, the same numbers as one by one); row 0 is x0."""
        x0 = np.asarray(x0, dtype=float)
        us = np.asarray(us, dtype=float)
        out = np.empty((*us.shape[:-2], us.shape[-2] + 1, 3))
        out[..., 0, :] = x0
        out[..., 1:, 2] = x0[2] + np.cumsum(us[..., 1] * dt, axis=-1)
        th = out[..., :-1, 2]  # the heading each input acts at
        v = us[..., 0]
        out[..., 1:, 0] = x0[0] + np.cumsum(v * np.cos(th) * dt, axis=-1)
        out[..., 1:, 1] = x0[1] + np.cumsum(v * np.sin(th) * dt, axis=-1)
        return out

    def stopped_rollout(self, x0, steps: int, dt: float, u_min=None, u_max=None):
        """States (T+1, 3) and inputs (T, 2) of the stopped input held for ``steps`` steps."""
        us = np.broadcast_to(self.stopped_input(np.asarray(x0, float), u_min, u_max), (steps, 2))
        return self.rollout(x0, us, dt), us.copy()

    def braking_rollout(self, states, steps: int, dt: float, u_min=None, u_max=None):
        """Positions (..., steps, 2) [m] after braking from states (..., 3): it stops at once."""
        return _hold(states, steps)

    def direction_inputs(self, x0, directions, shares, horizon: int, dt: float, u_min, u_max,
                         v_max: float) -> np.ndarray:
        """Inputs (2 D, T, 2) along each unit direction (D, 2) at its share (D,) of full speed:
        turn toward the direction (or its opposite, backing up, when that turns less) and drive
        at a speed that grows as the heading lines up; then the same turning on the spot first,
        driving only once within TURN_FIRST [rad] (a unicycle facing a wall can only turn)."""
        dirs = np.asarray(directions, dtype=float).reshape(-1, 2)
        shares = np.asarray(shares, dtype=float)
        lo, hi = np.asarray(u_min, dtype=float), np.asarray(u_max, dtype=float)
        x0 = np.asarray(x0, dtype=float)
        dirs2, shares2 = np.concatenate([dirs, dirs]), np.concatenate([shares, shares])
        turn_first = np.arange(2 * len(dirs)) >= len(dirs)
        goal = np.arctan2(dirs2[:, 1], dirs2[:, 0])
        err = np.angle(np.exp(1j * (goal - x0[2])))
        reverse = np.abs(err) > 0.5 * np.pi  # backing up turns less
        sign = np.where(reverse, -1.0, 1.0)
        heading = goal + np.where(reverse, np.pi, 0.0)
        speed = shares2 * np.where(reverse, -lo[0], hi[0])
        theta = np.full(len(dirs2), x0[2])
        out = np.empty((len(dirs2), horizon, 2))
        for k in range(horizon):
            e = np.angle(np.exp(1j * (heading - theta)))
            w = np.clip(e / dt, lo[1], hi[1])
            line_up = np.where(turn_first & (np.abs(e) >= TURN_FIRST), 0.0,
                               np.maximum(np.cos(e), 0.0))
            out[:, k, 0] = np.clip(sign * speed * line_up, lo[0], hi[0])
            out[:, k, 1] = w
            theta = theta + w * dt
        return out

    def linearize(self, x, u, dt: float):
        """First-order model x+ ~= A x + B u + c around (x, u), exact at (x, u).

        Returns ``A (..., 3, 3)``, ``B (..., 3, 2)``, ``c (..., 3)``.
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        th, v = x[..., 2], u[..., 0]
        cos, sin = np.cos(th), np.sin(th)
        vc, vs = v * cos * dt, v * sin * dt
        a = np.zeros((*shape, 3, 3))
        flat = a.reshape(-1, 9)  # a view: [0, 4, 8] the diagonal, 2 and 5 theta's column
        flat[:, 0::4] = 1.0
        a[..., 0, 2] = -vs
        a[..., 1, 2] = vc
        b = np.zeros((*shape, 3, 2))
        b[..., 0, 0] = cos * dt
        b[..., 1, 0] = sin * dt
        b[..., 2, 1] = dt
        c = np.zeros((*shape, 3))  # f(x, u) - A x - B u, in closed form
        c[..., 0] = vs * th
        c[..., 1] = -vc * th
        return a, b, c

    def condensed(self, a_k, b_k, e_k) -> tuple[np.ndarray, np.ndarray]:
        """``condensed`` (module function) in closed form for this model's linearization.

        With A_j = I + [alpha_j in column theta] and theta driven by omega alone,
        G[J, p, k, v] = beta_k and G[J, p, k, omega] = dt sum_{k<j<=J} alpha_j (k <= J).
        """
        t = len(a_k)
        dt = b_k[0, 2, 1]
        alpha = a_k[:, 0:2, 2]  # (T, 2)
        beta = b_k[:, 0:2, 0]  # (T, 2)
        low = np.tri(t)  # [J, k] = 1 for k <= J
        cum = np.cumsum(alpha, axis=0)  # (T, 2) sum_{j<=J} alpha_j
        g = np.zeros((t, 3, t, 2))
        g[:, 0:2, :, 0] = low[:, None, :] * beta.T[None]
        g[:, 0:2, :, 1] = dt * low[:, None, :] * (cum[:, :, None] - cum.T[None])
        g[:, 2, :, 1] = dt * low
        free = np.empty((t, 3))
        th = np.cumsum(e_k[:, 2])  # theta~ of the free response, after each step
        th_before = np.concatenate([[0.0], th[:-1]])
        free[:, 0:2] = np.cumsum(e_k[:, 0:2] + alpha * th_before[:, None], axis=0)
        free[:, 2] = th
        return g, free

    def default_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(u_min, u_max), each (2,): +-DEFAULT_INPUT_BOUND on v [m/s] and omega [rad/s]."""
        return _bounds(self.nu, None, None)

    def stopped_input(self, x, u_min=None, u_max=None, dt: float | None = None) -> np.ndarray:
        """The safe input (..., 2): v = 0, omega = 0, clipped into the bounds."""
        lo, hi = _bounds(self.nu, u_min, u_max)
        shape = np.shape(x)[:-1]
        return np.clip(np.zeros((*shape, self.nu)), lo, hi)

    def speed_bound(self, x0, u_min, u_max, v_max: float) -> float:
        """[m/s] an upper bound of the planar speed: the larger bound on v."""
        return float(max(abs(float(u_min[0])), abs(float(u_max[0]))))

    def velocity_input(self, x, v, gain: float, lookahead: float) -> np.ndarray:
        """[v, omega] that move a point ``lookahead`` [m] ahead of the axle at the planar
        velocity v (2,) [m/s] (feedback linearization; gain unused)."""
        c, s = np.cos(x[2]), np.sin(x[2])
        return np.array([c * v[0] + s * v[1], (-s * v[0] + c * v[1]) / lookahead])

    def initial_state(self, row) -> np.ndarray:
        """State (3,) from a scenario row [x, y] (theta = 0) or [x, y, theta]."""
        r = _row(row)
        return np.array([r[0], r[1], r[2] if r.size == 3 else 0.0])

    def saturate_state(self, x, v_max: float) -> np.ndarray:
        """No velocity in the state: returns a copy of x."""
        return np.array(x, dtype=float)


Dynamics = SingleIntegrator | DoubleIntegrator | Unicycle

_MODELS = {model.name: model for model in (SingleIntegrator, DoubleIntegrator, Unicycle)}
DYNAMICS_NAMES = tuple(_MODELS)  # the names a scenario may give (robots.dynamics)


def make_dynamics(name: str) -> Dynamics:
    """The model called ``name`` (one of ``DYNAMICS_NAMES``); ValueError for any other."""
    model = _MODELS.get(name)
    if model is None:
        raise ValueError(f"unknown dynamics {name!r}; expected one of {', '.join(DYNAMICS_NAMES)}")
    return model()
