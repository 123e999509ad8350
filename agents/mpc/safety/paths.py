"""The people's paths the safety stage checks plans against, from the predictor's means alone.

The robot knows a person only through its predictor: each predicted mean path (j = 1..T) is
carried on L more steps at its last predicted velocity, and at a risk level stricter than the
paper's it is also turned both ways about where it starts (people turn). Nothing here knows how
the world moves its walkers (no walls, no radius): a path that runs into a wall is checked as it
is, which can only call more plans unsafe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PAPER_ALPHA = 0.1  # the paper's risk level: the stage's margins are for it, and grow stricter
LOOK_AHEAD = 15  # steps of braking backup checked beyond the horizon (alpha 0.1)
LOOK_AHEAD_PER_DECADE = 5  # steps more per decade of alpha below PAPER_ALPHA
CLEARANCE_MARGIN = 0.1  # [m] beyond D_s: people do not walk exactly the predicted line
MARGIN_PER_DECADE = 0.1  # [m] more clearance per decade of alpha below PAPER_ALPHA
FAN_PER_DECADE = 0.3  # [rad] predicted headings turned this much both ways, per decade
THREAT_RANGE = 1.0  # [m] paths that keep this far beyond the clearance from x^0 are dropped


def strictness(alpha: float) -> float:
    """Decades of risk level below the paper's: 0 at alpha = 0.1, 1 at 0.01 (never below 0)."""
    return max(0.0, float(np.log10(PAPER_ALPHA / float(alpha))))


def clearance(safety_distance: float, alpha: float = PAPER_ALPHA) -> float:
    """[m] the distance a plan keeps from people's predicted centres to be clear: D_s + a margin
    that grows as alpha gets stricter (0.6 m at alpha 0.1 and D_s 0.5 m, 0.7 m at 0.01)."""
    return float(safety_distance) + CLEARANCE_MARGIN + MARGIN_PER_DECADE * strictness(alpha)


def look_ahead(alpha: float) -> int:
    """Steps of braking backup beyond the horizon: 15 at alpha 0.1, 20 at 0.01."""
    return LOOK_AHEAD + int(round(LOOK_AHEAD_PER_DECADE * strictness(alpha)))


def fan(alpha: float) -> float:
    """[rad] how far both ways the predicted headings are also turned: 0 at alpha 0.1, 0.3 at
    0.01. With `clearance` and `look_ahead`, a smaller alpha can only call more plans unsafe."""
    return FAN_PER_DECADE * strictness(alpha)


@dataclass(frozen=True, slots=True)
class Paths:
    """People's centres (K, T + L, 2) [m] at j = 1..T+L; ``turned`` (K,) bool marks the paths
    turned by `fan` (checked after the others: they may leave no plan clear)."""

    centres: np.ndarray
    turned: np.ndarray

    def __len__(self) -> int:
        return len(self.centres)


def extrapolate(means: np.ndarray, look_ahead: int) -> np.ndarray:
    """Centres (H, T + L, 2) [m]: the predicted means (H, T, 2) for j = 1..T, then on at the
    last predicted velocity for L more steps (held still when T = 1)."""
    means = np.asarray(means, dtype=float)
    h, t = means.shape[:2]
    if h == 0 or look_ahead <= 0:
        return means
    step = means[:, -1] - means[:, -2] if t > 1 else np.zeros((h, 2))
    extra = means[:, -1:, :] + step[:, None, :] * np.arange(1, look_ahead + 1)[None, :, None]
    return np.concatenate([means, extra], axis=1)


def _turned(centres: np.ndarray, angle: float) -> np.ndarray:
    """Paths (H, S, 2) rotated by angle [rad] about where each starts (one step before j = 1,
    on the same line)."""
    start = 2.0 * centres[:, :1] - centres[:, 1:2] if centres.shape[1] > 1 else centres[:, :1]
    c, s = np.cos(angle), np.sin(angle)
    d = centres - start
    return start + np.stack([c * d[..., 0] - s * d[..., 1], s * d[..., 0] + c * d[..., 1]], -1)


def predicted_paths(means, look_ahead: int, fan_angle: float, x0, reach: float) -> Paths:
    """The `Paths` of the predicted means (H, T, 2) [m]: extrapolated, and turned both ways by
    ``fan_angle`` [rad] when it is > 0; only those coming within ``reach`` [m] of x^0's
    position (the others cannot touch any plan)."""
    means = np.asarray(means, dtype=float).reshape(-1, *np.shape(means)[-2:])
    base = extrapolate(means, look_ahead)
    base = base[np.isfinite(base).all(axis=(1, 2))]
    sets = [base]
    if fan_angle > 0.0 and len(base):
        sets += [_turned(base, fan_angle), _turned(base, -fan_angle)]
    centres = np.concatenate(sets) if len(base) else base.reshape(0, base.shape[1], 2)
    turned = np.arange(len(centres)) >= len(base)
    p = np.asarray(x0, dtype=float)[:2]
    near = np.hypot(centres[..., 0] - p[0], centres[..., 1] - p[1]).min(axis=1, initial=np.inf)
    keep = near < reach
    return Paths(centres[keep], turned[keep])
