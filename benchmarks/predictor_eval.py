"""Scoring the robot-side predictors on recorded pedestrians (shared by bench_predictor.py and
fit_kalman.py; no command of its own).

A scene's tracks (`hmpcc.model.tracks.read_tracks`) are resampled to the robot's step dt by
linear interpolation and fed to one predictor step by step, every pedestrian present at a step
sensed (optionally with seeded Gaussian noise per axis, and missed at random), exactly as a
robot's controller feeds it. At every step, each tracked pedestrian whose recording goes on
for the whole horizon is predicted T steps ahead and scored against its recorded positions:
the error |xi^j - mu^j| and the squared Mahalanobis distance d^2 = e' (Sigma^j)^-1 e, which is
inside the p-ellipse when d^2 <= -2 ln(1 - p) (chi-square with 2 degrees of freedom).

The field's convention (Social-GAN and successors): the recorded samples as they are (0.4 s),
every window of 20 consecutive samples of a pedestrian, 8 observed, 12 predicted; ADE over the
12, FDE at the 12th; a fresh predictor per window.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from agents.prediction import HumanPredictor  # noqa: E402
from agents.tracking import KalmanTracker  # noqa: E402
from hmpcc.model.tracks import read_tracks  # noqa: E402

TUNING = ("biwi_hotel", "crowds_zara01", "crowds_zara02", "students003")
HELD_OUT = ("biwi_eth", "crowds_zara03", "uni_examples", "students001")
TRACK_DT = 0.4  # [s] per sample: the field's convention, every file (ETH too)
# [s] per sample as recorded, for the robot protocol (physical speeds): ETH's samples are 10
# frames of a 15 fps video (read at 0.4 s its people would walk at 2.45 m/s)
RECORDED_DT = {"biwi_eth": 10.0 / 15.0}
LEVELS = (0.5, 0.9, 0.99)  # ellipse probabilities scored
PAPER = {"history": 5, "cov0": 0.1, "cov_growth": 0.1}  # the paper's predictor: 0.1 (j+1) I
PREDICTORS = ("kalman", "constant_velocity", "static")


def chi2_radius2(p: float) -> float:
    """d^2 of the p-ellipse of a 2-D Gaussian."""
    return -2.0 * math.log(1.0 - p)


def make_predictor(name: str, horizon: int, dt: float, kalman: dict):
    """A fresh predictor: ``kalman`` (with parameters ``kalman``: accel_noise,
    measurement_noise, velocity_prior, coast_time), or the paper's constant velocity / static."""
    if name == "kalman":
        return KalmanTracker(horizon, dt, **kalman)
    return HumanPredictor(horizon, dt, kind=name, **PAPER)


@dataclass
class Scores:
    """Per prediction (S) and step ahead (T): errors [m] and squared Mahalanobis distances."""

    err: np.ndarray
    d2: np.ndarray
    extra: dict = field(default_factory=dict)

    @staticmethod
    def join(parts: list[Scores]) -> Scores:
        t = next((p.err.shape[1] for p in parts if p.err.ndim == 2), 0)
        return Scores(np.concatenate([p.err.reshape(-1, t) for p in parts]),
                      np.concatenate([p.d2.reshape(-1, t) for p in parts]))

    def summary(self) -> dict:
        """ADE, FDE (at T), FDE at T/2, and the share inside each ellipse per step ahead."""
        n, t = self.err.shape
        if not n:
            return {"samples": 0}
        return {
            "samples": int(n),
            "ade": float(self.err.mean()),
            "fde": float(self.err[:, -1].mean()),
            "fde_half": float(self.err[:, t // 2 - 1].mean()) if t >= 2 else float("nan"),
            "inside": {f"{int(round(100 * p))}": (self.d2 <= chi2_radius2(p)).mean(axis=0).tolist()
                       for p in LEVELS},
        }


def _mahalanobis2(e: np.ndarray, covs: np.ndarray) -> np.ndarray:
    s00, s01, s10, s11 = covs[..., 0, 0], covs[..., 0, 1], covs[..., 1, 0], covs[..., 1, 1]
    det = s00 * s11 - s01 * s10
    ex, ey = e[..., 0], e[..., 1]
    return (s11 * ex * ex - (s01 + s10) * ex * ey + s00 * ey * ey) / det


def resampled(tracks, dt: float) -> list[tuple[int, int, np.ndarray]]:
    """Per track: (id, first step k0, positions (n, 2) [m] at steps k0..k0+n-1 of dt)."""
    out = []
    for tr in tracks:
        k0 = math.ceil(tr.start / dt - 1e-9)
        k1 = math.floor(tr.end / dt + 1e-9)
        if k1 < k0:
            continue
        t = dt * np.arange(k0, k1 + 1)
        xy = np.column_stack([np.interp(t, tr.t, tr.xy[:, 0]), np.interp(t, tr.t, tr.xy[:, 1])])
        out.append((tr.id, k0, xy))
    return out


def score_scene(tracks, name: str, kalman: dict, dt: float = 0.1, horizon: int = 10,
                noise: float = 0.0, miss_rate: float = 0.0, seed: int = 0,
                min_seen: int = 1, tracker=None, max_seen: int | None = None) -> Scores:
    """Run one predictor over a scene resampled to dt; score every full-horizon prediction of
    a pedestrian seen at least ``min_seen`` steps (sensed or, for the Kalman filter, coasting)
    and, with ``max_seen``, at most that many (a young track).
    ``tracker``: a fresh predictor to run instead of a new one of ``name`` (to read it after).
    """
    rng = np.random.default_rng([seed, 7])
    tr = resampled(tracks, dt)
    ids = np.concatenate([np.full(len(xy), i) for i, _, xy in tr])
    steps = np.concatenate([k0 + np.arange(len(xy)) for _, k0, xy in tr])
    xy = np.concatenate([x for _, _, x in tr])
    sensed = xy + (rng.normal(0.0, noise, xy.shape) if noise > 0 else 0.0)
    seen = rng.random(len(xy)) >= miss_rate if miss_rate > 0 else np.ones(len(xy), bool)
    first = {i: k0 for i, k0, _ in tr}
    truth = {i: x for i, _, x in tr}
    order = np.argsort(steps, kind="stable")
    ids, steps, sensed, seen = ids[order], steps[order], sensed[order], seen[order]
    cuts = np.flatnonzero(np.diff(steps)) + 1
    pred = make_predictor(name, horizon, dt, kalman) if tracker is None else tracker
    errs, d2s = [], []
    j = np.arange(1, horizon + 1)
    for idx in np.split(np.arange(len(steps)), cuts):
        k = int(steps[idx[0]])
        here = idx[seen[idx]]
        pred.observe(k, ids[here], sensed[here])
        tracked, _ = pred.current()
        ok = [h for h in tracked.tolist()
              if k - first[h] + 1 >= min_seen and k + horizon - first[h] < len(truth[h])
              and (max_seen is None or k - first[h] + 1 <= max_seen)]
        if not ok:
            continue
        means, covs = pred.predict(ok)
        real = np.stack([truth[h][k - first[h] + j] for h in ok])  # (H, T, 2)
        e = real - means
        errs.append(np.hypot(e[..., 0], e[..., 1]))
        d2s.append(_mahalanobis2(e, covs))
    if not errs:
        return Scores(np.zeros((0, horizon)), np.zeros((0, horizon)))
    return Scores(np.concatenate(errs), np.concatenate(d2s))


def field_windows(tracks, observed: int = 8, predicted: int = 12, dt: float = TRACK_DT):
    """Every window of observed + predicted consecutive samples (dt apart) of a pedestrian:
    (W, observed + predicted, 2) [m]."""
    n = observed + predicted
    out = []
    for tr in tracks:
        if len(tr.t) < n:
            continue
        regular = np.abs(np.diff(tr.t) - dt) < 1e-6  # consecutive samples
        for s in range(len(tr.t) - n + 1):
            if regular[s : s + n - 1].all():
                out.append(tr.xy[s : s + n])
    return np.array(out).reshape(-1, n, 2)


def score_field(windows, name: str, kalman: dict, observed: int = 8, dt: float = TRACK_DT,
                noise: float = 0.0, seed: int = 0) -> Scores:
    """The field's convention: a fresh predictor per window (all windows batched as distinct
    ids of one predictor, which treats them independently), ``observed`` samples in."""
    w, n, _ = windows.shape
    predicted = n - observed
    rng = np.random.default_rng([seed, 8])
    obs = windows[:, :observed] + (rng.normal(0.0, noise, (w, observed, 2)) if noise > 0 else 0)
    pred = make_predictor(name, predicted, dt, kalman)
    ids = np.arange(w)
    for k in range(observed):
        pred.observe(k, ids, obs[:, k])
    means, covs = pred.predict(ids)
    e = windows[:, observed:] - means
    return Scores(np.hypot(e[..., 0], e[..., 1]), _mahalanobis2(e, covs))


def load_scene(tracks_dir: Path, scene: str, recorded: bool = True):
    """The tracks of ``scene`` (``<tracks_dir>/<scene>.txt``) on its recorded clock
    (`RECORDED_DT`, else 0.4 s), or, ``recorded`` False, at the field's 0.4 s."""
    path = Path(tracks_dir) / f"{scene}.txt"
    if not path.is_file():
        raise SystemExit(f"--tracks-dir: {path} not found (the ETH/UCY 'frame ped x y' files)")
    return read_tracks(path, RECORDED_DT.get(scene, TRACK_DT) if recorded else TRACK_DT)
