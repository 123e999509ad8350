"""Robot-side prediction of the humans it senses (docs/design.md §5, the paper's section V-C).

A constant-velocity predictor with isotropic, linearly growing uncertainty: from the last M
sensed positions of a human, the speed is ``nu = |xi^t - xi^(t-M+1)| / ((M-1) dt)``
(``eq:vel_estimate``, with the window shortened to what has been seen) and the heading that of
the latest displacement ``xi^t - xi^(t-1)``; then, for j = 1..T,

    mu^j = mu^(j-1) + nu dt [cos th, sin th],   mu^0 = xi^t (last seen)
    Sigma^j = (cov0 + j cov_growth) I           (Sigma^0 = cov0 I)

A human seen at fewer than two consecutive steps, or every human with ``kind="static"``, is held
where it was last seen, with the same growing covariance. Robots track humans only while they see
them: a human missing from one observation is forgotten.

>>> import numpy as np
>>> pred = HumanPredictor(horizon=3, dt=0.1, history=5, cov0=0.1, cov_growth=0.1)
>>> pred.observe(0, np.array([7]), np.array([[0.0, 0.0]]))
>>> pred.observe(1, np.array([7]), np.array([[0.1, 0.0]]))
>>> means, covs = pred.predict(np.array([7]))
>>> means[0, :, 0].round(3), covs[0, :, 0, 0].round(3)
(array([0.2, 0.3, 0.4]), array([0.2, 0.3, 0.4]))
"""

from __future__ import annotations

import numpy as np

from agents.tracking import KalmanTracker
from hmpcc.contract.scenario import ControllerConfig

_DEFAULTS = ControllerConfig()  # the one source of the predictor's default parameters


def build_tracker(controller, dt: float):
    """The built-in tracker of `controller.predictor` (a ``ControllerConfig``; dt [s]): the
    Kalman filter for ``"kalman"``, else `HumanPredictor` (which keeps the sensed tracks for a
    user's predictor too)."""
    if controller.predictor == "kalman":
        return KalmanTracker.from_config(controller, dt)
    return HumanPredictor.from_config(controller, dt)


class HumanPredictor:
    """Per-robot tracker and predictor of the humans in sensing range.

    horizon:     T, number of predicted steps
    dt:          [s] step length
    history:     M >= 2, number of sensed positions kept per human
    cov0:        [m^2] isotropic variance of Sigma^0
    cov_growth:  [m^2] isotropic variance added per predicted step (Q)
    kind:        "constant_velocity" (the paper's) | "static" (the ablation); the default
                 predictor, "kalman", is `agents.tracking.KalmanTracker` (`build_tracker`)

    The values are those of a validated ``ControllerConfig`` (see `from_config`); they are not
    checked again here.
    """

    def __init__(
        self,
        horizon: int,
        dt: float,
        history: int = _DEFAULTS.history,
        cov0: float = _DEFAULTS.human_cov0,
        cov_growth: float = _DEFAULTS.human_cov_growth,
        kind: str = "constant_velocity",
    ):
        self.horizon = int(horizon)
        self.dt = float(dt)
        self.history = int(history)
        self.cov0 = float(cov0)
        self.cov_growth = float(cov_growth)
        self.kind = kind
        self._tracks: dict[int, np.ndarray] = {}  # id -> (m, 2) [m], oldest first, m <= M
        self._last_step: int | None = None
        self._motion: tuple | None = None  # (ids, result) of the last `motion` since observe

    @classmethod
    def from_config(cls, controller, dt: float) -> HumanPredictor:
        """Build from a ``hmpcc.contract.scenario.ControllerConfig`` and the step length dt [s]."""
        return cls(
            horizon=controller.horizon,
            dt=dt,
            history=controller.history,
            cov0=controller.human_cov0,
            cov_growth=controller.human_cov_growth,
            kind=controller.predictor,
        )

    @property
    def tracked_ids(self) -> np.ndarray:
        """(H,) int, the humans seen at the last observed step."""
        return np.array(sorted(self._tracks), dtype=int)

    def current(self) -> tuple[np.ndarray, np.ndarray]:
        """The humans seen at the last observed step, in the order observed: ids (H,) and their
        sensed positions (H, 2) [m]."""
        ids = np.array(list(self._tracks), dtype=int)
        xy = np.array([t[-1] for t in self._tracks.values()]).reshape(-1, 2)
        return ids, xy

    def track(self, human_id: int) -> np.ndarray:
        """(m, 2) [m] the stored positions of one human, oldest first."""
        return self._tracks[int(human_id)].copy()

    def observe(self, step: int, ids, positions) -> None:
        """Record the humans sensed at ``step``: ids (H,) int, positions (H, 2) [m].

        A human seen at step - 1 extends its track (the last M positions are kept); a human seen
        again after a gap, or for the first time, starts a new track; a human not in ``ids`` is
        forgotten. Observing the same step again replaces that step's positions.
        """
        ids = np.asarray(ids, dtype=int).ravel()
        positions = np.asarray(positions, dtype=float).reshape(-1, 2)
        if len(ids) != len(positions):
            raise ValueError(f"{len(ids)} ids for {len(positions)} positions")
        if len(np.unique(ids)) != len(ids):
            raise ValueError(f"duplicate human ids {ids.tolist()}")
        step = int(step)
        last = self._last_step
        tracks: dict[int, np.ndarray] = {}
        for hid, pos in zip(ids.tolist(), positions, strict=True):
            old = self._tracks.get(hid)
            if old is not None and last == step:  # the same step again: replace its sample
                old = old[:-1]
            elif old is not None and last != step - 1:  # a gap: the old track is stale
                old = None
            track = pos[None] if old is None or len(old) == 0 else np.vstack([old, pos[None]])
            tracks[hid] = track[-self.history :]
        self._tracks = tracks
        self._last_step = step
        self._motion = None

    def velocity(self, human_id: int) -> np.ndarray:
        """(2,) [m/s] the estimated velocity of one tracked human (0 if predicted static)."""
        return self.motion([human_id])[1][0]

    def motion(self, ids) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Of tracked humans ids (H,): the last positions (H, 2) [m], the estimated velocities
        (H, 2) [m/s] (0 if predicted static) and the latest displacements over dt (H, 2)
        [m/s] (0 for a human seen once), vectorized over the humans.
        """
        ids = tuple(np.asarray(ids, dtype=int).ravel().tolist())
        if self._motion is not None and self._motion[0] == ids:  # predict, then the MPC's score
            return tuple(a.copy() for a in self._motion[1])
        result = self._motion_of(ids)
        self._motion = (ids, result)
        return tuple(a.copy() for a in result)

    def _motion_of(self, ids: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tracks = [self._tracks[i] for i in ids]
        h = len(tracks)
        if h == 0:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2))
        # per track: first, second-to-last and last position (a single sample stands for all)
        ends = np.array([(t[0], t[-2] if len(t) > 1 else t[-1], t[-1]) for t in tracks])
        length = np.array([len(t) for t in tracks], dtype=float)
        last = ends[:, 2]
        recent = last - ends[:, 1]  # (0 for a single sample)
        if self.kind == "static":
            return last, np.zeros((h, 2)), recent / self.dt
        chord = last - ends[:, 0]
        moved = length > 1.0
        speed = np.hypot(chord[:, 0], chord[:, 1]) / (np.maximum(length - 1.0, 1.0) * self.dt)
        norm = np.hypot(recent[:, 0], recent[:, 1])
        # no latest displacement: fall back on the window's direction
        heading = np.where((norm == 0.0)[:, None], chord, recent)
        norm = np.where(norm == 0.0, np.hypot(chord[:, 0], chord[:, 1]), norm)
        ok = moved & (norm != 0.0)
        vel = np.where(ok[:, None], speed[:, None] * heading / np.where(ok, norm, 1.0)[:, None],
                       0.0)
        return last, vel, recent / self.dt

    def predict(self, ids) -> tuple[np.ndarray, np.ndarray]:
        """Predicted means (H, T, 2) [m] and covariances (H, T, 2, 2) [m^2] for j = 1..T.

        ``ids`` (H,) must all be tracked (seen at the last observed step), else ValueError.
        """
        ids = np.asarray(ids, dtype=int).ravel()
        missing = [i for i in ids.tolist() if i not in self._tracks]
        if missing:
            raise ValueError(f"humans {missing} are not tracked (not seen at the last step)")
        t = self.horizon
        j = np.arange(1, t + 1, dtype=float)  # (T,)
        if len(ids) == 0:
            return np.zeros((0, t, 2)), np.zeros((0, t, 2, 2))
        last, vel, _ = self.motion(ids)  # (H, 2) each
        means = last[:, None, :] + (j[None, :, None] * self.dt) * vel[:, None, :]
        var = self.cov0 + j * self.cov_growth  # (T,) [m^2]
        covs = var[None, :, None, None] * np.eye(2)[None, None]
        covs = np.broadcast_to(covs, (len(ids), t, 2, 2)).copy()
        return means, covs
