"""`EllipseCalibration`: the tracker's predicted covariances scaled so their ellipses hold what
they promise, learned from what the robot senses (docs/design.md §5, *Calibration*).

The Kalman filter's motion model is fitted once, on the tuning scenes; people elsewhere walk
straighter (a dense, slow crowd) or less so (a hotel entrance, the simulator's walkers), and
then its level-p ellipse holds more or less than p. So every prediction the tracker made j
steps ago (j = 1..T) is checked when the person is sensed again: the sensed position z against
the predicted mean mu^j and covariance c_j Sigma^j + R (R = sigma_m^2 I, the sensing noise, for
z is not the true position). Outside the level-p ellipse is a miss, and

    log c_j  +=  RATE * w * (miss - (1 - p)),     w = tr(c_j Sigma^j) / tr(c_j Sigma^j + R)

per check, an adaptive conformal update (Gibbs & Candès, 2021) per step ahead: it settles where
misses are 1 - p of the checks, whatever the people's motion. Young tracks (seen for YOUNG_TIME
or less when the prediction was made) have scales of their own: their Σ is mostly the velocity
prior's, which the fit chose for them, and pooled with the settled tracks' checks (most of them)
it would be scaled down with those, leaving a person just seen inside an ellipse too small.
The checks of one step count as at most MAX_CHECKS (their mean times that many), so a large
crowd does not make it overshoot. The weight w keeps c_j where the sensed position cannot
tell it (a prediction one step ahead is mostly the sensor's noise); c_j stays within
[SCALE_MIN, SCALE_MAX] of the fit. The means are the filter's own, untouched.

>>> import numpy as np
>>> cal = EllipseCalibration(horizon=1, level=0.9)
>>> rng = np.random.default_rng(0)
>>> sigma = np.broadcast_to(np.eye(2), (20, 2, 2))  # the filter says 1 m^2 ...
>>> settled = np.zeros(20, bool)
>>> for _ in range(400):  # ... and people scatter by 0.5 m^2: its ellipses are too wide
...     cal.update(np.ones(20, int), rng.normal(0, np.sqrt(0.5), (20, 2)), sigma, 0.0, settled)
>>> bool(0.4 < cal.scales[SETTLED, 0] < 0.6), float(cal.scales[YOUNG, 0])  # young: no checks
(True, 1.0)
"""

from __future__ import annotations

import math

import numpy as np

RATE = 0.05  # the step of log c_j per check: about 3 s of a few people to halve or double it
YOUNG_TIME = 1.0  # [s] a track seen this long or less is young (its own scales)
YOUNG, SETTLED = 0, 1  # the rows of `EllipseCalibration.scales`
MAX_CHECKS = 5  # the checks of one step and step ahead count as this many at most
# c_j stays within these factors of the fitted covariance: wide, since people at half the
# recordings' speed, sensed exactly, need a hundredth of it one step ahead
SCALE_MIN = 0.01
SCALE_MAX = 100.0


ALPHA_FLOOR = 0.1  # the calibrated ellipse is the 1 - alpha one, but never beyond 90 %


def level_for(alpha: float) -> float:
    """The level of the ellipse a robot at risk level alpha calibrates: 1 - alpha, but 0.9 for
    an alpha below 0.1. People's errors have heavier tails than a Gaussian's, so the scale that
    makes a 99 % ellipse hold 99 % widens the whole body (its 90 % ellipse then holds 91-98 %).
    On set C's tuning seeds at alpha 0.01 the 90 % calibration gave more coverage at no less
    safety (docs/mpc-notes.md, *The tracker's covariances calibrated online*); the 90 % ellipse
    is the one a calibrated prediction is judged by.

    >>> level_for(0.1), level_for(0.01), level_for(0.2)
    (0.9, 0.9, 0.8)
    """
    return 1.0 - max(float(alpha), ALPHA_FLOOR)


def chi2_2(level: float) -> float:
    """The squared Mahalanobis radius of a 2-D Gaussian's level ellipse."""
    return -2.0 * math.log(1.0 - float(level))


class EllipseCalibration:
    """Per track age (YOUNG, SETTLED) and step ahead j = 1..T, the factor c_j of the predicted
    covariance (``scales`` (2, T))."""

    __slots__ = ("level", "radius2", "log_scales")

    def __init__(self, horizon: int, level: float, log_scales: np.ndarray | None = None):
        if not 0.0 < level < 1.0:
            raise ValueError(f"calibration level {level} is not in (0, 1)")
        self.level = float(level)
        self.radius2 = chi2_2(level)
        self.log_scales = (np.zeros((2, int(horizon))) if log_scales is None
                           else np.array(log_scales, dtype=float))

    @property
    def scales(self) -> np.ndarray:
        """(2, T) c_j of young tracks (row YOUNG) and of the others (row SETTLED)."""
        return np.exp(self.log_scales)

    def update(self, j: np.ndarray, error: np.ndarray, sigma: np.ndarray, r2: float,
               young: np.ndarray) -> None:
        """Take checks: steps ahead j (n,) int in 1..T, the sensed position minus the mean
        predicted j steps before (n, 2) [m], that prediction's Sigma^j (n, 2, 2) [m^2] (before
        c_j), the sensing noise's variance r2 [m^2] per axis, and whether the track was young
        when it made the prediction (n,) bool."""
        if not len(j):
            return
        t = self.log_scales.shape[1]
        cell = np.where(young, YOUNG, SETTLED) * t + (j - 1)  # flat index into log_scales
        c = np.exp(self.log_scales.ravel()[cell])
        s00 = c * sigma[:, 0, 0] + r2
        s11 = c * sigma[:, 1, 1] + r2
        s01 = c * 0.5 * (sigma[:, 0, 1] + sigma[:, 1, 0])
        det = s00 * s11 - s01 * s01
        ex, ey = error[:, 0], error[:, 1]
        d2 = (s11 * ex * ex - 2.0 * s01 * ex * ey + s00 * ey * ey) / det
        spread = c * (sigma[:, 0, 0] + sigma[:, 1, 1])
        weight = spread / (spread + 2.0 * r2)
        step = np.bincount(cell, weights=weight * ((d2 > self.radius2) - (1.0 - self.level)),
                           minlength=2 * t)
        count = np.bincount(cell, minlength=2 * t)
        self.log_scales += (RATE * step * np.minimum(1.0, MAX_CHECKS / np.maximum(count, 1))
                            ).reshape(2, t)
        np.clip(self.log_scales, math.log(SCALE_MIN), math.log(SCALE_MAX), out=self.log_scales)

    def copy(self) -> EllipseCalibration:
        """An independent calibration with the same factors."""
        return EllipseCalibration(self.log_scales.shape[1], self.level, self.log_scales)
