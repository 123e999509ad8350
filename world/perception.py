"""Imperfect perception of humans (the scenario's ``[sensing]``, docs/design.md §5).

Of the humans within range R of a robot (judged on true positions), the world reports only
those it has a line of sight to (`occlusion`: the obstacles' polygon pieces and circles block
the segment from the robot's centre to the human's centre), minus the ones it misses
(`miss_rate`, per robot, human and step), at positions blurred by Gaussian noise (`noise` σ per
axis and step).  Ground truth (collisions, metrics, states.csv) never sees any of this.

Determinism: the draws of a robot at a step come from their own generator, seeded by
(`sensing.seed`, else the scenario seed; `STREAM_SENSING`, step, robot id), one miss draw then
two noise draws per in-range human in ascending order, whether or not it is hidden. So a view
depends on nothing but the state of that step: which process asks, how often, for which robots,
and in which order does not change it (`sense` equals `sense_all`, lockstep equals in-process
byte for byte).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hmpcc.contract.scenario import STREAM_SENSING, SensingConfig
from hmpcc.model.geometry import Environment

# [m] a line of sight that crosses a polygon piece along a chord shorter than this only grazes
# it (a corner, an edge it runs along): not blocked.  Far above rounding (~1e-14 m), far below
# anything a body could hide behind.
GRAZE = 1e-9
# (lines x half-planes) per vectorized occlusion chunk: bounded memory at any scale
OCCLUSION_CHUNK = 200_000


class Perception:
    """The world's sensor imperfections of one run (`active` is False for a perfect sensor)."""

    def __init__(self, cfg: SensingConfig, env: Environment, seed: int):
        self.noise = float(cfg.noise)
        self.miss_rate = float(cfg.miss_rate)
        self.occlusion = bool(cfg.occlusion)
        self.seed = int(seed)
        self.walls = Occluders(env)

    @property
    def active(self) -> bool:
        """Whether any imperfection (occlusion, noise, misses) applies."""
        return self.occlusion or self.noise > 0.0 or self.miss_rate > 0.0

    @property
    def draws(self) -> bool:
        """Whether anything random is applied (the occlusion alone draws nothing)."""
        return self.noise > 0.0 or self.miss_rate > 0.0

    def apply(self, step: int, robot_ids: np.ndarray, robot_xy: np.ndarray,
              in_range: Sequence[np.ndarray], human_ids: np.ndarray,
              human_xy: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """What each robot is told of the humans it has in range.

        robot_ids (N,), robot_xy (N, 2) [m]; in_range[i]: ascending indices into human_ids /
        human_xy (H, 2) [m] of the humans within range of robot i.  Returns, per robot, the
        indices reported (a subsequence of in_range[i]) and their reported positions (K, 2) [m].
        """
        human_xy = np.asarray(human_xy, float).reshape(-1, 2)
        counts = [len(idx) for idx in in_range]
        flat = (np.concatenate([np.asarray(idx, int) for idx in in_range]) if counts
                else np.zeros(0, int))
        keep = np.ones(len(flat), bool)
        if self.occlusion and len(flat):
            eyes = np.repeat(np.asarray(robot_xy, float).reshape(-1, 2), counts, axis=0)
            keep = self.walls.clear(eyes, human_xy[flat])
        out = []
        start = 0
        for rid, k in zip(robot_ids, counts, strict=True):
            idx = flat[start:start + k]
            xy = human_xy[idx]
            visible = keep[start:start + k]
            start += k
            if self.draws and k:
                rng = np.random.default_rng([self.seed, STREAM_SENSING, int(step), int(rid)])
                missed = rng.random(k) < self.miss_rate
                xy = xy + self.noise * rng.standard_normal((k, 2))
                visible = visible & ~missed
            out.append((idx[visible], xy[visible]))
        return out


class Occluders:
    """The obstacles as blockers of lines of sight: every convex polygon piece as padded
    half-planes (outward unit normals, offsets) and the circles, for vectorized tests."""

    def __init__(self, env: Environment):
        pieces = env.obstacle_pieces
        v_max = max((len(p) for p in pieces), default=0)
        # padding rows: a zero normal with a positive offset, a half-plane every point is inside
        self.normals = np.zeros((len(pieces), v_max, 2))
        self.offsets = np.ones((len(pieces), v_max))
        for k, piece in enumerate(pieces):  # CCW vertices: the outward normal is the edge, -90°
            edge = np.roll(piece, -1, axis=0) - piece
            n = np.column_stack([edge[:, 1], -edge[:, 0]])
            n /= np.hypot(n[:, 0], n[:, 1])[:, None]
            self.normals[k, :len(piece)] = n
            self.offsets[k, :len(piece)] = np.einsum("ij,ij->i", n, piece)
        self.circles = np.asarray(env.circles, float).reshape(-1, 3)

    def clear(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(K,) bool: the segment from a[k] to b[k] (K, 2) [m] crosses no obstacle's interior."""
        a = np.asarray(a, float).reshape(-1, 2)
        b = np.asarray(b, float).reshape(-1, 2)
        blocked = np.zeros(len(a), bool)
        per_line = max(1, self.offsets.size + len(self.circles))
        chunk = max(1, OCCLUSION_CHUNK // per_line)
        for i in range(0, len(a), chunk):
            blocked[i:i + chunk] = self._blocked(a[i:i + chunk], b[i:i + chunk])
        return ~blocked

    def _blocked(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d = b - a
        length = np.hypot(d[:, 0], d[:, 1])
        blocked = np.zeros(len(a), bool)
        if self.offsets.size:
            # Cyrus-Beck: a + t d is strictly inside piece p for t in (t_lo, t_hi)
            num = self.offsets[None] - np.einsum("pvj,kj->kpv", self.normals, a)
            den = np.einsum("pvj,kj->kpv", self.normals, d)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = num / den
            t_lo = np.max(np.where(den < 0.0, t, 0.0), axis=2)
            t_hi = np.min(np.where(den > 0.0, t, 1.0), axis=2)
            parallel_out = np.any((den == 0.0) & (num <= 0.0), axis=2)
            chord = np.where(parallel_out, 0.0, (t_hi - t_lo) * length[:, None])
            blocked |= np.any(chord > GRAZE, axis=1)
        if len(self.circles):
            c = self.circles[None, :, :2] - a[:, None, :]  # (K, C, 2) centre from the eye
            l2 = np.maximum(length**2, np.finfo(float).tiny)[:, None]
            s = np.clip(np.einsum("kcj,kj->kc", c, d) / l2, 0.0, 1.0)
            gap = c - s[..., None] * d[:, None, :]
            blocked |= np.any(np.hypot(gap[..., 0], gap[..., 1]) < self.circles[None, :, 2],
                              axis=1)
        return blocked
