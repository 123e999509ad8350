"""`OsqpAdapter`: the one place that talks to OSQP (setup once, then update / solve).

By default it calls OSQP's compiled solver object (``osqp.OSQP()._solver``) directly: the
Python wrapper's update and solve spend ~0.1 ms per SQP iteration on bookkeeping we do not use
(derivative caches, constant look-ups, copying every info field). With ``public_api=True``, or
when the compiled object lacks a method we need, it uses ``osqp.OSQP``'s public API; both give
bit-identical results.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp

OSQP_DEFAULTS = {
    "eps_abs": 1e-3,  # rows are in metres: ~1 mm, inside obstacle_margin
    "eps_rel": 1e-3,
    "check_dualgap": False,  # the classic residual criterion (fewer iterations here)
    "max_iter": 1000,  # per solve, all SQP iterations together (see HmpccMpc.solve)
    "polishing": False,
    "adaptive_rho": 1,  # iteration-based rho adaptation: nothing depends on the wall clock
    "adaptive_rho_interval": 25,
    "check_termination": 5,
    "scaling": 4,  # Ruiz passes, redone at every update of A: 10 double the update's cost
}

SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
AT_LIMIT = (  # statuses of a solve stopped by max_iter
    int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE),
    int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED),
)
USABLE = (SOLVED, *AT_LIMIT)  # statuses whose iterate may be checked and used
_COMPILED = ("update_data_vec", "update_data_mat", "warm_start", "solve", "info", "solution")


@dataclass(frozen=True, slots=True)
class QpResult:
    """One OSQP solve: iterate x (n,), duals y (m,), ADMM iterations and status."""

    x: np.ndarray
    y: np.ndarray
    iter: int
    status: str
    status_val: int

    @property
    def solved(self) -> bool:
        """OSQP reported the problem solved."""
        return self.status_val == SOLVED

    @property
    def at_limit(self) -> bool:
        """Stopped by the iteration limit (OSQP's "maximum iterations" or "inaccurate")."""
        return self.status_val in AT_LIMIT

    @property
    def usable(self) -> bool:
        """Solved or at the limit (an iterate that may be checked), and finite."""
        return self.status_val in USABLE and bool(np.isfinite(self.x).all())


class OsqpAdapter:
    """One OSQP problem with a fixed sparsity pattern; ``setup`` once, then per QP ``update``,
    ``warm_start``, ``set_max_iter`` and ``solve``."""

    def __init__(self, *, public_api: bool = False):
        self.public_api = public_api
        self._osqp: osqp.OSQP | None = None
        self._raw = None  # the compiled solver object, or None: the public API
        self._max_iter = 0  # the limit OSQP holds now
        self.infinity = np.inf  # OSQP's infinite bound (set at setup)

    @property
    def compiled(self) -> bool:
        """True when the compiled solver object is called directly."""
        return self._raw is not None

    def setup(self, p, q, a, lo, hi, settings: dict) -> None:
        """Set the problem up: P, A (scipy CSC), q (n,), l, u (m,), OSQP settings."""
        self._osqp = osqp.OSQP()
        self._osqp.setup(p, q, a, lo, hi, warm_starting=True, verbose=False, **settings)
        raw = None if self.public_api else getattr(self._osqp, "_solver", None)
        ok = raw is not None and all(hasattr(raw, k) for k in _COMPILED)
        self._raw = raw if ok else None
        self.infinity = float(self._osqp.constant("OSQP_INFTY"))
        self._max_iter = int(settings["max_iter"])

    def update(self, q, lo, hi, ax, px) -> None:
        """Send q (n,) (or None), the bounds l, u (m,) and the values of A and P (or None)."""
        inf = self.infinity
        lo, hi = np.maximum(lo, -inf), np.minimum(hi, inf)  # OSQP's infinity, as the wrapper
        if self._raw is None:
            kwargs = {"l": lo, "u": hi}
            for key, value in (("q", q), ("Ax", ax), ("Px", px)):
                if value is not None:
                    kwargs[key] = value
            self._osqp.update(**kwargs)
            return
        self._raw.update_data_vec(q=q, l=lo, u=hi)
        if ax is not None or px is not None:
            self._raw.update_data_mat(P_x=px, P_i=None, A_x=ax, A_i=None)

    def set_max_iter(self, k: int) -> None:
        """Let the next solve run at most k ADMM iterations."""
        if k == self._max_iter:
            return
        self._max_iter = k
        if self._raw is None:
            self._osqp.update_settings(max_iter=k)
        else:
            settings = self._osqp.settings
            settings.max_iter = k
            self._raw.update_settings(settings)

    def held_max_iter(self) -> int:
        """The iteration limit as OSQP's own settings hold it."""
        if self._raw is None:
            return int(self._osqp.settings.max_iter)
        return int(self._raw.get_settings().max_iter)

    def warm_start(self, x, y) -> None:
        """Primal (n,) and dual (m,) (or None: keep OSQP's) starting point of the next solve."""
        if self._raw is None:
            self._osqp.warm_start(x=x, y=y)
        else:
            self._raw.warm_start(x, y)

    def solve(self) -> QpResult:
        """One OSQP solve; its iterate, iterations and status (raises nothing)."""
        if self._raw is None:
            res = self._osqp.solve(raise_error=False)
            info = res.info
            return QpResult(
                np.array(res.x), np.array(res.y), int(info.iter), info.status, info.status_val
            )
        self._raw.solve()
        info, sol = self._raw.info, self._raw.solution
        return QpResult(
            np.array(sol.x), np.array(sol.y), int(info.iter), info.status, int(info.status_val)
        )
