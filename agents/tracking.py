"""A constant-velocity Kalman filter per sensed human (docs/design.md §5, `predictor = "kalman"`).

State [x, y, vx, vy] per track; the motion model is a white-noise acceleration of spectral
density q [m^2/s^3] per axis, discretized exactly over any interval tau:

    F(tau) = [[I, tau I], [0, I]],   Q(tau) = q [[tau^3/3 I, tau^2/2 I], [tau^2/2 I, tau I]]

and the sensed position is the state's position plus N(0, sigma_m^2 I). With
``estimate_noise`` (the default) sigma_m is the sensor's, estimated from what it senses
(`SensingNoise`), and the configured value is only where the estimate starts. Every track is
propagated to the observed step, then updated with its sensed position if it has one. A track
that is not sensed (missed, occluded, out of range) coasts: it is propagated only, its
covariance growing, for at most `coast_time` [s] since it was last sensed, then it is dropped.
A new id starts a track at its sensed position (covariance sigma_m^2 I) with the velocity
prior N(0, sigma_v^2 I), so a human seen once is predicted standing still with a covariance
that grows as fast as a walker can move away.

Prediction over the horizon is the filter's own: for tau_j = j dt, j = 1..T,

    mu^j = p + tau_j v,   Sigma^j = P_pp + tau_j (P_pv + P_vp) + tau_j^2 P_vv + q tau_j^3 / 3 I

the full 2 x 2 position block of F(tau_j) P F(tau_j)' + Q(tau_j), with ``calibration_level``
(the default: 1 - alpha, at most 0.9) scaled per step ahead by the factor `agents.calibration`
learns from checking each prediction against the next sightings (young tracks apart); the means
are as above.

>>> import numpy as np
>>> kf = KalmanTracker(horizon=2, dt=0.1, accel_noise=1.0, measurement_noise=0.01,
...                    velocity_prior=1.0, coast_time=0.5, estimate_noise=False)
>>> for k in range(20):
...     kf.observe(k, [4], [[0.1 * k, 0.0]])  # 1 m/s along x
>>> means, covs = kf.predict([4])
>>> means[0, :, 0].round(2), kf.velocity(4).round(2)
(array([2. , 2.1]), array([1., 0.]))
"""

from __future__ import annotations

import numpy as np

from agents.calibration import SETTLED, YOUNG, YOUNG_TIME, EllipseCalibration, level_for
from hmpcc.contract.scenario import ControllerConfig

_DEFAULTS = ControllerConfig()  # the one source of the filter's default parameters

NOISE_PRIOR = 20.0  # second differences (per axis) the configured sigma_m counts as, at first
NOISE_MEMORY = 4000.0  # the estimate weighs about this many recent ones (10 people: 20 s)
NOISE_FLOOR = 1e-3  # [m] the least sigma_m the filter assumes (exact sensing: its S stays > 0)


def _position_cov(pp, cross, vv, tau, q: float) -> np.ndarray:
    """The position block of F(tau) P F(tau)' + Q(tau) from P's blocks P_pp, P_pv + P_vp and
    P_vv (..., 2, 2) and tau [s] (broadcast to them): what `predict` gives and the
    calibration checks."""
    return pp + tau * cross + tau * tau * vv + (q * tau**3 / 3.0) * np.eye(2)


def _member(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a),) bool: which of the ids ``a`` are in the sorted ids ``b`` (`np.isin`, without
    its set-up cost, which for a few ids is most of a tracker's step)."""
    if not len(b):
        return np.zeros(len(a), dtype=bool)
    return b[np.minimum(np.searchsorted(b, a), len(b) - 1)] == a


class SensingNoise:
    """The sensor's noise sigma [m] per axis, estimated from the sensed positions themselves.

    For three positions of one person sensed at consecutive steps, the second difference
    d_k = z_k - 2 z_{k-1} + z_{k-2} is the motion's part plus n_k - 2 n_{k-1} + n_{k-2}. Per axis
    the noise gives E[d_k^2] = 6 sigma^2 and E[d_k d_{k-1}] = -4 sigma^2; a white acceleration
    of density q (the filter's own model) adds 2/3 q dt^3 and 1/6 q dt^3 to them. So

        sigma^2 = (E[d_k^2] - 4 E[d_k d_{k-1}]) / 22

    whatever q is, and the means over every track and axis (the noise is the sensor's, the same
    for everyone) estimate it; people who turn at random between steps (the paper's walkers)
    bias it by a 22nd of their velocity change's variance times dt^2, 2e-6 m^2 for them. It
    starts at the configured ``prior`` [m], worth NOISE_PRIOR second differences, and forgets
    beyond NOISE_MEMORY. (The lag-2 product E[d_k d_{k-2}] = sigma^2 needs no model at all, but
    for the same data its estimate scatters about four times as much.)

    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> est = SensingNoise(prior=0.5)
    >>> z = np.cumsum(np.full((400, 50, 2), 0.1), axis=0) + rng.normal(0, 0.05, (400, 50, 2))
    >>> d = z[2:] - 2 * z[1:-1] + z[:-2]  # 50 people walking straight, 5 cm of noise
    >>> for k in range(1, len(d)):
    ...     est.add(d[k], d[k - 1])
    >>> round(est.sigma, 2)
    0.05
    """

    __slots__ = ("squares", "products", "count")

    def __init__(self, prior: float, squares: float | None = None, products: float | None = None,
                 count: float = NOISE_PRIOR):
        var = float(prior) ** 2
        self.squares = 6.0 * var * count if squares is None else float(squares)
        self.products = -4.0 * var * count if products is None else float(products)
        self.count = float(count)

    def add(self, d: np.ndarray, before: np.ndarray) -> None:
        """Take second differences ``d`` and, at the same entries, those one step before them
        (any shape: one per axis and track)."""
        self.squares += float(np.sum(d * d))
        self.products += float(np.sum(d * before))
        self.count += np.size(d)
        if self.count > NOISE_MEMORY:
            keep = NOISE_MEMORY / self.count
            self.squares *= keep
            self.products *= keep
            self.count = NOISE_MEMORY

    @property
    def variance(self) -> float:
        """[m^2] the estimated sigma^2 per axis, at least NOISE_FLOOR^2."""
        return max((self.squares - 4.0 * self.products) / (22.0 * self.count), NOISE_FLOOR**2)

    @property
    def sigma(self) -> float:
        """[m] the estimated sigma per axis."""
        return float(np.sqrt(self.variance))

    def copy(self) -> SensingNoise:
        """An independent estimate with the same evidence."""
        return SensingNoise(0.0, self.squares, self.products, self.count)


class KalmanTracker:
    """Per-robot multi-human tracker and predictor, vectorized over the tracks.

    horizon:            T, number of predicted steps
    dt:                 [s] step length
    accel_noise:        q [m^2/s^3], white-acceleration spectral density per axis
    measurement_noise:  sigma_m [m], std of a sensed position per axis
    velocity_prior:     sigma_v [m/s], std of a new track's velocity per axis (mean 0)
    coast_time:         [s] how long a track is predicted without being sensed
    estimate_noise:     sigma_m is estimated from the sensed positions (`SensingNoise`),
                        starting at ``measurement_noise``; False: sigma_m is fixed
    calibration_level:  the predicted covariances are scaled so that this ellipse holds its
                        share of the sensed positions (`EllipseCalibration`); None: as the
                        motion model gives them

    Same interface as `agents.prediction.HumanPredictor`: observe, predict, velocity,
    tracked_ids, current.
    """

    def __init__(
        self,
        horizon: int,
        dt: float,
        accel_noise: float = _DEFAULTS.kalman_accel_noise,
        measurement_noise: float = _DEFAULTS.kalman_measurement_noise,
        velocity_prior: float = _DEFAULTS.kalman_velocity_prior,
        coast_time: float = _DEFAULTS.kalman_coast_time,
        estimate_noise: bool = _DEFAULTS.kalman_estimate_noise,
        calibration_level: float | None = level_for(_DEFAULTS.alpha),
    ):
        self.horizon = int(horizon)
        self.dt = float(dt)
        self.q = float(accel_noise)
        self.r2 = float(measurement_noise) ** 2
        self.measurement_noise = float(measurement_noise)
        self.estimate_noise = bool(estimate_noise)
        self._noise = SensingNoise(measurement_noise)
        self._noise_before = self._noise.copy()  # the estimate before the last observe
        self.v2 = float(velocity_prior) ** 2
        self.coast_time = float(coast_time)
        self.calibration_level = calibration_level
        self._calibration = self._fresh_calibration()
        self._calibration_before = self._calibration
        self._step: int | None = None
        self._ids = np.zeros(0, dtype=int)  # sorted
        self._x = np.zeros((0, 4))  # [m, m, m/s, m/s]
        self._p = np.zeros((0, 4, 4))
        self._seen = np.zeros(0, dtype=int)  # step each track was last sensed
        # for `SensingNoise`: per track, how many steps in a row up to _seen it was sensed
        # (at most 3), its sensed positions at _seen - 1 and _seen, and its second difference
        # at _seen
        self._run = np.zeros(0, dtype=int)
        self._raw = np.zeros((0, 2, 2))
        self._d2 = np.zeros((0, 2))
        # for `EllipseCalibration`: per track, its state and covariance at each of the last T
        # steps (slot step % T) and which step each slot holds (-1: none)
        self._hist_x = np.zeros((0, self.horizon, 4))
        self._hist_p = np.zeros((0, self.horizon, 4, 4))
        self._hist_step = np.zeros((0, self.horizon), dtype=int)
        self._born = np.zeros(0, dtype=int)  # the step each track started
        self._young = max(1, int(round(YOUNG_TIME / self.dt)))  # steps a track is young for
        self._before: tuple | None = None  # the tracks before the last observe (a re-observe)

    @classmethod
    def from_config(cls, controller, dt: float) -> KalmanTracker:
        """Build from a ``hmpcc.contract.scenario.ControllerConfig`` and the step length dt [s]."""
        return cls(
            horizon=controller.horizon,
            dt=dt,
            accel_noise=controller.kalman_accel_noise,
            measurement_noise=controller.kalman_measurement_noise,
            velocity_prior=controller.kalman_velocity_prior,
            coast_time=controller.kalman_coast_time,
            estimate_noise=controller.kalman_estimate_noise,
            calibration_level=level_for(controller.alpha) if controller.kalman_calibrate else None,
        )

    @property
    def tracked_ids(self) -> np.ndarray:
        """(H,) int, every live track (sensed at the last step or coasting), ascending."""
        return self._ids.copy()

    def current(self) -> tuple[np.ndarray, np.ndarray]:
        """The live tracks' ids (H,) and filtered positions (H, 2) [m] at the last step."""
        return self._ids.copy(), self._x[:, :2].copy()

    def coasting(self) -> np.ndarray:
        """(H,) bool, per live track (as `tracked_ids`): not sensed at the last step."""
        return self._seen != self._step

    def _propagate(self, tau: np.ndarray | float) -> None:
        """Every track's state and covariance tau [s] ahead (tau scalar or (N,))."""
        tau = np.broadcast_to(np.asarray(tau, dtype=float), self._ids.shape)
        x, p = self._x, self._p
        t = tau[:, None, None]
        # P' = F P F' + Q written in 2 x 2 blocks: pp, pv, vv
        pp, pv, vp, vv = p[:, :2, :2], p[:, :2, 2:], p[:, 2:, :2], p[:, 2:, 2:]
        eye = np.eye(2)
        new = np.empty_like(p)
        new[:, :2, :2] = pp + t * (pv + vp) + t * t * vv + (self.q * t**3 / 3.0) * eye
        new[:, :2, 2:] = pv + t * vv + (self.q * t * t / 2.0) * eye
        new[:, 2:, :2] = np.swapaxes(new[:, :2, 2:], 1, 2)
        new[:, 2:, 2:] = vv + (self.q * t) * eye
        xn = x.copy()
        xn[:, :2] += tau[:, None] * x[:, 2:]
        self._x, self._p = xn, new

    def observe(self, step: int, ids, positions) -> None:
        """Record the humans sensed at ``step``: ids (H,) int, positions (H, 2) [m].

        Every track is propagated to ``step`` and the sensed ones updated; unsensed ones coast
        until `coast_time` has passed since they were last sensed; new ids start tracks.
        Observing the same step again replaces that step's observation; a step before the last
        one starts every track anew.
        """
        ids = np.asarray(ids, dtype=int).ravel()
        z = np.asarray(positions, dtype=float).reshape(-1, 2)
        if len(ids) != len(z):
            raise ValueError(f"{len(ids)} ids for {len(z)} positions")
        order = np.argsort(ids, kind="stable")
        if np.any(ids[order[1:]] == ids[order[:-1]]):
            raise ValueError(f"duplicate human ids {ids.tolist()}")
        step = int(step)
        if self._step is not None and step == self._step and self._before is not None:
            self._set_tracks(self._before)
            self._noise = self._noise_before.copy()
            self._calibration = self._calibration_before and self._calibration_before.copy()
        if self._step is not None and step < self._step:
            self._step = None
        if self._step is None:
            empty = np.zeros(0, dtype=int)
            t = self.horizon
            self._set_tracks((None, empty, np.zeros((0, 4)), np.zeros((0, 4, 4)), empty, empty,
                              np.zeros((0, 2, 2)), np.zeros((0, 2)), np.zeros((0, t, 4)),
                              np.zeros((0, t, 4, 4)), np.zeros((0, t), dtype=int), empty))
            self._noise = SensingNoise(self.measurement_noise)
            self._calibration = self._fresh_calibration()
        self._before = self._tracks()
        self._noise_before = self._noise.copy()
        self._calibration_before = self._calibration and self._calibration.copy()
        if self._step is not None and step > self._step:
            self._propagate((step - self._step) * self.dt)
        ids, z = ids[order], z[order]
        sensed = _member(self._ids, ids)
        keep = sensed | ((step - self._seen) * self.dt <= self.coast_time + 1e-9)
        old = [a[keep] for a in self._tracks()[1:]]
        have = _member(ids, old[0])
        fresh = ids[~have]
        n_new = len(fresh)
        x0 = np.zeros((len(fresh), 4))
        x0[:, :2] = z[~have]
        raw0 = np.zeros((n_new, 2, 2))
        raw0[:, 1] = z[~have]
        rows = np.searchsorted(old[0], ids[have])  # the sensed old tracks, before the merge
        self._sensed_noise(step, old, rows, z[have])
        self._calibrate(step, old, rows, z[have])
        p0 = np.zeros((len(fresh), 4, 4))
        p0[:, [0, 1], [0, 1]] = self.r2
        p0[:, [2, 3], [2, 3]] = self.v2
        t = self.horizon
        new = (fresh, x0, p0, np.full(n_new, step), np.ones(n_new, dtype=int), raw0,
               np.zeros((n_new, 2)), np.zeros((n_new, t, 4)), np.zeros((n_new, t, 4, 4)),
               np.full((n_new, t), -1), np.full(n_new, step))
        order = np.argsort(np.concatenate([old[0], fresh]), kind="stable")
        self._set_tracks((step, *(np.concatenate([a, b])[order]
                                  for a, b in zip(old, new, strict=True))))
        rows = np.searchsorted(self._ids, ids[have])  # the sensed old tracks
        if len(rows):
            self._update(rows, z[have])
            self._seen[rows] = step
        if self._calibration is not None:  # every live track's state, for later checks
            slot = step % t
            self._hist_x[:, slot], self._hist_p[:, slot] = self._x, self._p
            self._hist_step[:, slot] = step

    def _fresh_calibration(self) -> EllipseCalibration | None:
        if self.calibration_level is None:
            return None
        return EllipseCalibration(self.horizon, self.calibration_level)

    def _calibrate(self, step: int, old: list, rows: np.ndarray, z: np.ndarray) -> None:
        """Check, for the sensed old tracks (``rows`` of the kept tracks ``old``, sensed at z
        (n, 2) [m] at ``step``), every prediction made j = 1..T steps before against z, and
        feed the checks to `EllipseCalibration` (only with ``calibration_level``)."""
        if self._calibration is None or not len(rows):
            return
        hist_x, hist_p, hist_step, born = old[7:11]
        t = self.horizon
        j = np.arange(1, t + 1)
        slots = (step - j) % t
        # (n, T): which of the sensed tracks' slots hold their state j steps before
        ok = hist_step[rows[:, None], slots[None, :]] == step - j[None, :]
        if not ok.any():
            return
        n_idx, j_idx = np.nonzero(ok)
        x, p = hist_x[rows[n_idx], slots[j_idx]], hist_p[rows[n_idx], slots[j_idx]]
        young = step - (j_idx + 1) - born[rows[n_idx]] + 1 <= self._young  # its age then
        tau = (self.dt * (j_idx + 1))[:, None, None]
        mean = x[:, :2] + tau[:, :, 0] * x[:, 2:]
        sigma = _position_cov(p[:, :2, :2], p[:, :2, 2:] + p[:, 2:, :2], p[:, 2:, 2:], tau, self.q)
        self._calibration.update(j_idx + 1, z[n_idx] - mean, sigma, self.r2, young)

    @property
    def calibration(self) -> np.ndarray:
        """(2, T) the factor of each step ahead's predicted covariance, for young tracks and for
        the others (`EllipseCalibration`; ones without it)."""
        if self._calibration is None:
            return np.ones((2, self.horizon))
        return self._calibration.scales

    def _sensed_noise(self, step: int, old: list, rows: np.ndarray, z: np.ndarray) -> None:
        """Carry the sensed old tracks' (``rows`` of the kept tracks ``old``, sensed at z
        (n, 2) [m] at ``step``) runs, positions and second differences on, feed the second
        differences to `SensingNoise` and take its sigma_m (only with ``estimate_noise``)."""
        if not self.estimate_noise:  # sigma_m fixed: nothing to carry
            return
        _, _, _, seen, run, raw, d2 = old[:7]
        if len(rows):
            on = seen[rows] == step - 1  # sensed at the step before too: the run goes on
            before, last = raw[rows, 0], raw[rows, 1]
            d = z - 2.0 * last + before  # valid where the run reaches 3
            pair = on & (run[rows] >= 3)  # d_k and d_{k-1} both: 4 steps in a row
            if pair.any():
                self._noise.add(d[pair], d2[rows[pair]])
            r = np.where(on, np.minimum(run[rows] + 1, 3), 1)
            d[r < 3] = 0.0
            d2[rows] = d
            last[~on] = 0.0
            raw[rows, 0] = last
            raw[rows, 1] = z
            run[rows] = r
        self.r2 = self._noise.variance

    @property
    def noise(self) -> float:
        """[m] the sensed positions' noise sigma_m per axis the filter assumes now."""
        return float(np.sqrt(self.r2))

    def _tracks(self) -> tuple:
        return (self._step, self._ids, self._x, self._p, self._seen, self._run, self._raw,
                self._d2, self._hist_x, self._hist_p, self._hist_step, self._born)

    def _set_tracks(self, tracks: tuple) -> None:
        (self._step, self._ids, self._x, self._p, self._seen, self._run, self._raw,
         self._d2, self._hist_x, self._hist_p, self._hist_step, self._born) = tracks

    def _update(self, rows: np.ndarray, z: np.ndarray) -> None:
        """The Kalman update of tracks ``rows`` with their sensed positions z (n, 2) [m]."""
        x, p = self._x[rows], self._p[rows]
        s = p[:, :2, :2] + self.r2 * np.eye(2)
        det = s[:, 0, 0] * s[:, 1, 1] - s[:, 0, 1] * s[:, 1, 0]
        s_inv = np.empty_like(s)
        s_inv[:, 0, 0], s_inv[:, 1, 1] = s[:, 1, 1] / det, s[:, 0, 0] / det
        s_inv[:, 0, 1], s_inv[:, 1, 0] = -s[:, 0, 1] / det, -s[:, 1, 0] / det
        gain = p[:, :, :2] @ s_inv  # (n, 4, 2)
        x = x + (gain @ (z - x[:, :2])[:, :, None])[:, :, 0]
        p = p - gain @ p[:, :2, :]
        self._x[rows] = x
        self._p[rows] = 0.5 * (p + np.swapaxes(p, 1, 2))

    def _rows(self, ids) -> np.ndarray:
        ids = np.asarray(ids, dtype=int).ravel()
        rows = np.searchsorted(self._ids, ids)
        rows = np.minimum(rows, max(len(self._ids) - 1, 0))
        ok = (rows < len(self._ids)) & (self._ids[rows] == ids) if len(self._ids) else ids != ids
        if not ok.all():
            missing = ids[~ok].tolist()
            raise ValueError(f"humans {missing} are not tracked (not sensed or coasting)")
        return rows

    def velocity(self, human_id: int) -> np.ndarray:
        """(2,) [m/s] the filtered velocity of one tracked human."""
        return self._x[self._rows([human_id])[0], 2:].copy()

    def predict(self, ids) -> tuple[np.ndarray, np.ndarray]:
        """Predicted means (H, T, 2) [m] and covariances (H, T, 2, 2) [m^2] for j = 1..T.

        ``ids`` (H,) must all be tracked (sensed at the last step or coasting), else ValueError.
        """
        rows = self._rows(ids)
        t = self.horizon
        tau = self.dt * np.arange(1, t + 1, dtype=float)  # (T,) [s]
        x, p = self._x[rows], self._p[rows]
        means = x[:, None, :2] + tau[None, :, None] * x[:, None, 2:]
        pp, cross, vv = p[:, :2, :2], p[:, :2, 2:] + p[:, 2:, :2], p[:, 2:, 2:]
        covs = _position_cov(pp[:, None], cross[:, None], vv[:, None], tau[None, :, None, None],
                             self.q)
        if self._calibration is not None:
            young = self._step - self._born[rows] + 1 <= self._young
            covs = covs * self._calibration.scales[np.where(young, YOUNG, SETTLED)][..., None, None]
        return means, covs
