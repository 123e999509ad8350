"""The people's paths the safety stage checks plans against, from the predictor's means alone.

The robot knows a person only through its predictor: each predicted mean path (j = 1..T) is
carried on L more steps at its last predicted velocity, and is also turned both ways about
where it starts (people turn), more the stricter the risk level. Nothing here knows how the
world moves its walkers: where a path meets a wall (the map's boundary or a sensed
obstacle: people do not walk through them) the person turns, but which way is not known, so
from there on the path is the reachable set: every point within the path's own speed times the
time since it met the wall, around the point where it did.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PAPER_ALPHA = 0.1  # the paper's risk level: the stage's margins are for it, and grow stricter
LOOK_AHEAD = 15  # steps of braking backup checked beyond the horizon (alpha 0.1)
LOOK_AHEAD_PER_DECADE = 5  # steps more per decade of alpha below PAPER_ALPHA
CLEARANCE_MARGIN = 0.3  # [m] beyond D_s: people do not walk exactly the predicted line
MARGIN_PER_DECADE = 0.1  # [m] more clearance per decade of alpha below PAPER_ALPHA
FAN = 0.3  # [rad] predicted headings also turned this much both ways (people turn) ...
FAN_PER_DECADE = 0.3  # [rad] ... and this much more per decade of alpha below PAPER_ALPHA
THREAT_RANGE = 1.0  # [m] paths that keep this far beyond the clearance from x^0 are dropped
WALL_REACH_CAP = 0.8  # [m] the most a reachable set at a wall grows (people do not flee walls)


def strictness(alpha: float) -> float:
    """Decades of risk level below the paper's: 0 at alpha = 0.1, 1 at 0.01 (never below 0)."""
    return max(0.0, float(np.log10(PAPER_ALPHA / float(alpha))))


def clearance(safety_distance: float, alpha: float = PAPER_ALPHA) -> float:
    """[m] the distance a plan keeps from people's predicted centres to be clear: D_s + a margin
    that grows as alpha gets stricter (0.8 m at alpha 0.1 and D_s 0.5 m, 0.9 m at 0.01). The
    chance rows keep it too (`agents.mpc.humans.ChanceForm.floor`)."""
    return float(safety_distance) + CLEARANCE_MARGIN + MARGIN_PER_DECADE * strictness(alpha)


def look_ahead(alpha: float) -> int:
    """Steps of braking backup beyond the horizon: 15 at alpha 0.1, 20 at 0.01."""
    return LOOK_AHEAD + int(round(LOOK_AHEAD_PER_DECADE * strictness(alpha)))


def fan(alpha: float) -> float:
    """[rad] how far both ways the predicted headings are also turned: 0.3 at alpha 0.1, 0.6
    at 0.01. With `clearance` and `look_ahead`, a smaller alpha can only call more plans
    unsafe."""
    return FAN + FAN_PER_DECADE * strictness(alpha)


@dataclass(frozen=True, slots=True)
class Paths:
    """People's centres (K, T + L, 2) [m] at j = 1..T+L, and ``reach`` (K, T + L) [m], how far
    from its centre the person may be at each step (0 until the path meets a wall, then its
    speed times the time since); ``turned`` (K,) bool marks the paths turned by `fan` (checked
    after the others: they may leave no plan clear)."""

    centres: np.ndarray
    reach: np.ndarray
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


def at_walls(centres: np.ndarray, free, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Paths (K, S, 2) [m] held, from the first step that ``free`` ((N, 2) points -> (N,) bool)
    says is not free, at their last free point, with the reach (K, S) [m] that grows there at
    the path's speed (its steps' length over dt [s]); 0 reach where a path stays free."""
    k, steps = centres.shape[:2]
    reach = np.zeros((k, steps))
    if k == 0 or free is None:
        return centres, reach
    ok = free(centres.reshape(-1, 2)).reshape(k, steps)
    hit = np.flatnonzero(~ok.all(axis=1))
    if not len(hit):
        return centres, reach
    centres = centres.copy()
    for i in hit.tolist():
        first = int(np.argmin(ok[i]))
        prev = centres[i, first - 1] if first else centres[i, 0]
        step = np.hypot(*(centres[i, min(first, steps - 1)] - prev)) if first else 0.0
        speed = step if first else float(np.hypot(*(centres[i, 1] - centres[i, 0])))
        centres[i, first:] = prev
        reach[i, first:] = np.minimum(speed * np.arange(1, steps - first + 1), WALL_REACH_CAP)
    return centres, reach


def closest(centres: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(K,) [m]: how close each path (K, S, 2) comes to the point p (2,)."""
    return np.hypot(centres[..., 0] - p[0], centres[..., 1] - p[1]).min(axis=1, initial=np.inf)


def predicted_paths(means, look_ahead: int, fan_angle: float, x0, reach: float,
                    free=None, dt: float = 0.1) -> Paths:
    """The `Paths` of the predicted means (H, T, 2) [m]: extrapolated, turned both ways by
    ``fan_angle`` [rad] when it is > 0, turned into reachable sets where they meet a wall
    (``free``: points -> bool, `at_walls`; None: no walls); only those coming within ``reach``
    [m] of x^0's position (the others cannot touch any plan)."""
    means = np.asarray(means, dtype=float).reshape(-1, *np.shape(means)[-2:])
    base = extrapolate(means, look_ahead)
    base = base[np.isfinite(base).all(axis=(1, 2))]
    sets = [base]
    if fan_angle > 0.0 and len(base):
        sets += [_turned(base, fan_angle), _turned(base, -fan_angle)]
    centres = np.concatenate(sets) if len(base) else base.reshape(0, base.shape[1], 2)
    turned = np.arange(len(centres)) >= len(base)
    p = np.asarray(x0, dtype=float)[:2]
    # `at_walls` only holds a path at one of its own points and grows a reach of at most
    # WALL_REACH_CAP, so a path farther than that beyond ``reach`` is dropped before it
    near = closest(centres, p) < reach + WALL_REACH_CAP + 1e-9
    centres, turned = centres[near], turned[near]
    centres, spread = at_walls(centres, free, dt)
    gap = np.hypot(centres[..., 0] - p[0], centres[..., 1] - p[1]) - spread
    keep = gap.min(axis=1, initial=np.inf) < reach
    return Paths(centres[keep], spread[keep], turned[keep])
