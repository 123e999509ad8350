"""Fit the Kalman predictor's noise parameters on the TUNING scenes and print them.

    .venv/bin/python benchmarks/fit_kalman.py --tracks-dir DIR [--noise 0.0]

DIR holds the ETH/UCY `frame ped x y` files; only the tuning scenes are read (biwi_hotel,
crowds_zara01, crowds_zara02, students003), every file at 0.4 s per sample, resampled to the
robot's step of 0.1 s by linear interpolation (`benchmarks/predictor_eval.py`). The held-out
scenes (biwi_eth, crowds_zara03, uni_examples, students001) are never read here.

How: the filter's gains, and so its means and errors, depend only on the shape
(a = q / sigma_m^2, b = sigma_v / sigma_m); scaling q, sigma_m^2 and sigma_v^2 by one factor c
scales every covariance by c and changes nothing else. So for each shape on a grid (refined
twice around the best), the tuning scenes are predicted once, and c is the factor that brings
the share inside the 90 % ellipse closest to 90 % on every scene at every step ahead (the
worst |inside_90 - 0.90| over the scenes and j = 1..T is least: the promise is per scene, and
a mean over scenes let a dense crowd sit at 84 % behind calmer ones at 92 %). The shape
minimizes

    max_{scene, j} |inside_90(scene, j) - 0.90|  +  0.1 * ADE / ADE(constant velocity)

(calibration first; a 10 % lower error is worth one point of calibration). The coast time is
then the longest, up to 2 s (the gap that ends a recorded track), at which tracks coasted
through an occlusion keep their 90 % ellipse within 85-95 %: each track is hidden for that long
once in every 3 s more and predicted as it ends (coasted the whole time), the noise estimated.

The filter estimates the sensor's noise sigma_m from what it senses (`SensingNoise`,
``kalman_estimate_noise``), so the motion model is fitted on exact positions (the default
``--noise 0``); the sigma_m fitted with it is the recordings' own, which the estimate finds
too. The velocity prior sigma_v is then fitted again (`fit_velocity_prior`) on young tracks as
well, with exact positions and with 5 cm of noise, the noise estimated. The check that follows
runs the fitted filter with its noise estimated, from a start of PRIOR_NOISE, at each of
CHECK_NOISES, as the model gives its covariances and as the tracker calibrates them online
(``kalman_calibrate``, `agents.calibration`; everything before is fitted uncalibrated).
``--noise S`` fits with S of noise added instead (the
fit of a filter told the noise: ``kalman_estimate_noise = false``).
Prints the `[controller]` settings and the fit's figures; a few minutes.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import predictor_eval as pe  # noqa: E402

from agents.tracking import KalmanTracker  # noqa: E402

R90 = pe.chi2_radius2(0.9)
SCALES = np.exp(np.linspace(math.log(1e-9), math.log(10.0), 600))  # candidate factors c
ERROR_WEIGHT = 0.1
PRIOR_NOISE = 0.05  # [m] where the estimate of sigma_m starts (kalman_measurement_noise)
CHECK_NOISES = (0.0, 0.02, 0.05, 0.1)  # [m] sensing noise of the check with sigma_m estimated
PRIOR_FIT_NOISE = 0.05  # [m] the sensing noise the velocity prior is also fitted at
VELOCITY_PRIORS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0)  # [m/s] its candidates
YOUNG = 10  # steps (1 s): a track seen this long or less is young


def _inside90(d2: np.ndarray) -> np.ndarray:
    """(C, T): the share inside the 90 % ellipse per candidate scale and step ahead."""
    d2s = np.sort(d2, axis=0)  # (S, T)
    counts = np.stack([np.searchsorted(d2s[:, j], R90 * SCALES, side="right")
                       for j in range(d2.shape[1])], axis=1)
    return counts / len(d2)


def evaluate(scenes, a: float, b: float, noise: float, cv_ade: float):
    """(objective, c, mean ADE, inside (T,) at c) for shape (a, b)."""
    kal = dict(accel_noise=a, measurement_noise=1.0, velocity_prior=b, coast_time=0.0,
               estimate_noise=False, calibration_level=None)  # the scale is searched
    scores = [pe.score_scene(tr, "kalman", kal, noise=noise, seed=i)
              for i, tr in enumerate(scenes)]
    inside = np.stack([_inside90(s.d2) for s in scores])  # (scenes, C, T)
    worst = np.abs(inside - 0.9).max(axis=(0, 2))  # (C,)
    best = int(np.argmin(worst))
    ade = float(np.mean([s.err.mean() for s in scores]))
    return worst[best] + ERROR_WEIGHT * ade / cv_ade, SCALES[best], ade, inside[:, best]


def fit_shape(scenes, noise: float):
    cv = float(np.mean([pe.score_scene(tr, "constant_velocity", {}, noise=noise, seed=i)
                        .err.mean() for i, tr in enumerate(scenes)]))
    log_a, log_b = np.linspace(0.0, 14.0, 8), np.linspace(-2.0, 10.0, 5)  # ln a [1/s^3], ln b
    best = None
    for width in (None, 0.8, 0.3):
        if width is not None:
            log_a = best[1] + width * np.array([-1.0, 0.0, 1.0])
            log_b = best[2] + width * np.array([-1.0, 0.0, 1.0])
        for la in log_a:
            for lb in log_b:
                obj, c, ade, inside = evaluate(scenes, math.exp(la), math.exp(lb), noise, cv)
                if best is None or obj < best[0]:
                    best = (obj, la, lb, c, ade, inside)
    obj, la, lb, c, ade, inside = best
    q, sigma_m, sigma_v = math.exp(la) * c, math.sqrt(c), math.exp(lb) * math.sqrt(c)
    return (dict(accel_noise=q, measurement_noise=sigma_m, velocity_prior=sigma_v,
                 calibration_level=None), ade, cv, inside)


def fit_velocity_prior(scenes, kal: dict):
    """(sigma_v, worst miss): the velocity prior, on VELOCITY_PRIORS, whose filter (``kal``,
    sigma_m estimated) holds the 90 % ellipse closest to 90 % on every scene and step ahead,
    with exact positions and with PRIOR_FIT_NOISE, over all predictions and over those of
    tracks seen for at most YOUNG steps. The prior is what a person just seen may be doing: the
    exact fit, scored mostly on long-seen tracks, cannot see it (there two sightings give the
    velocity), and a prior too small leaves young tracks' ellipses holding half of what they
    promise."""
    best = None
    for sigma_v in VELOCITY_PRIORS:
        worst = 0.0
        for noise in (0.0, PRIOR_FIT_NOISE):
            for young in (None, YOUNG):
                for i, tr in enumerate(scenes):
                    s = pe.score_scene(tr, "kalman", dict(kal, velocity_prior=sigma_v),
                                       noise=noise, seed=i, max_seen=young)
                    worst = max(worst, float(np.abs((s.d2 <= R90).mean(axis=0) - 0.9).max()))
        if best is None or worst < best[1] - 1e-9:
            best = (float(sigma_v), worst)
    return best


def coast_inside(scenes, kal: dict, coast: float, noise: float) -> float | None:
    """The share inside the 90 % ellipse (every step ahead) of predictions of occluded tracks
    coasted for ``coast`` [s]: each track is hidden for ``coast`` in every 3 s more (a phase
    per track), and predicted at the end of each hidden stretch. None: nothing scored."""
    d2 = np.concatenate([_occluded(tr, dict(kal, coast_time=coast), coast, noise, i)
                         for i, tr in enumerate(scenes)])
    return float(np.mean(d2 <= R90)) if d2.size else None


def _occluded(tracks, kal, hidden: float, noise, seed, dt=0.1, horizon=10, visible=3.0):
    rng = np.random.default_rng([seed, 9])
    tr = pe.resampled(tracks, dt)
    hide, period = round(hidden / dt), round((hidden + visible) / dt)
    phase = {i: int(rng.integers(period)) for i, _, _ in tr}
    truth = {i: (k0, xy) for i, k0, xy in tr}
    last = max(k0 + len(xy) for _, k0, xy in tr)
    kf = KalmanTracker(horizon, dt, **kal)
    j = np.arange(1, horizon + 1)
    out = []
    for k in range(last):
        live = [i for i, (k0, xy) in truth.items() if k0 <= k < k0 + len(xy)]
        ids = [i for i in live if (k - truth[i][0] + phase[i]) % period >= hide]
        xy = np.array([truth[i][1][k - truth[i][0]] for i in ids]).reshape(-1, 2)
        kf.observe(k, ids, xy + rng.normal(0.0, noise, xy.shape) if noise > 0 else xy)
        ends = [i for i in live if (k - truth[i][0] + phase[i]) % period == hide - 1
                and k - truth[i][0] >= hide + 10 and k + horizon < truth[i][0] + len(truth[i][1])]
        ends = [i for i in ends if i in set(kf.tracked_ids.tolist())]
        if ends:
            means, covs = kf.predict(ends)
            real = np.stack([truth[h][1][k - truth[h][0] + j] for h in ends])
            out.append(pe._mahalanobis2(real - means, covs).ravel())
    return np.concatenate(out) if out else np.zeros(0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tracks-dir", type=Path, required=True,
                    help="folder of the ETH/UCY 'frame ped x y' files")
    ap.add_argument("--noise", type=float, default=0.0,
                    help="[m] sensing noise added to the observations (seeded), default 0")
    args = ap.parse_args()
    t0 = time.perf_counter()
    scenes = [pe.load_scene(args.tracks_dir, s) for s in pe.TUNING]
    kal, ade, cv, inside = fit_shape(scenes, args.noise)
    fitted_noise = kal["measurement_noise"]
    estimate = args.noise == 0.0
    if estimate:
        kal = dict(kal, measurement_noise=PRIOR_NOISE, estimate_noise=True)
        sigma_v, worst = fit_velocity_prior(scenes, kal)
        print(f"# velocity prior {sigma_v:g} m/s (the exact fit's {kal['velocity_prior']:.3g}): "
              f"exact and at {PRIOR_FIT_NOISE:g} m of noise, all tracks and those seen for "
              f"{YOUNG} steps or less, the 90 % ellipse is at most {100 * worst:.1f} points "
              f"off on every tuning scene and step")
        kal = dict(kal, velocity_prior=sigma_v)
    else:
        kal = dict(kal, estimate_noise=False)
    coast = 0.0
    for c in (0.5, 1.0, 1.5, 2.0):
        share = coast_inside(scenes, kal, c, args.noise)
        if share is None:
            print(f"# coasting {c:.1f} s: no occluded track to score")
            continue
        print(f"# occluded {c:.1f} s: {100 * share:.1f} % inside the 90 % ellipse")
        if 0.85 <= share <= 0.95:
            coast = c
    print(f"# tuning scenes {', '.join(pe.TUNING)}; noise {args.noise:g} m; "
          f"{time.perf_counter() - t0:.0f} s")
    print(f"# ADE {ade:.4f} m (constant velocity {cv:.4f} m); inside the 90 % ellipse at "
          f"j = 1, T/2, T:")
    for name, share in zip(pe.TUNING, inside, strict=True):
        print(f"#   {name:14s} " + ", ".join(f"{100 * share[j]:.1f} %" for j in (0, 4, 9)))
    if estimate:
        print(f"# the fit's sigma_m {fitted_noise:.3g} m is the recordings' own; with it "
              f"estimated from a start of {PRIOR_NOISE:g} m, inside the 90 % ellipse at j = 1, "
              f"T/2, T and the estimate:")
        for noise in CHECK_NOISES:
            for i, (name, tracks) in enumerate(zip(pe.TUNING, scenes, strict=True)):
                shares = []
                for level in (None, 0.9):  # the motion model's, then calibrated online
                    made = pe.make_predictor("kalman", 10, 0.1, dict(
                        kal, coast_time=coast, calibration_level=level))
                    s = pe.score_scene(tracks, "kalman", kal, noise=noise, seed=i, tracker=made)
                    shares.append((s.d2 <= R90).mean(axis=0))
                print(f"#   noise {noise:4.2f} m {name:14s} "
                      + ", ".join(f"{100 * shares[0][j]:.1f} %" for j in (0, 4, 9))
                      + f"; sigma_m {made.noise:.4f} m; calibrated online "
                      + ", ".join(f"{100 * shares[1][j]:.1f} %" for j in (0, 4, 9)))
    else:
        print(f"# sigma_m fixed at the fit's {fitted_noise:.3g} m (kalman_estimate_noise = false)")
    print("[controller]")
    print(f"kalman_accel_noise = {kal['accel_noise']:.3g}        # [m^2/s^3]")
    print(f"kalman_measurement_noise = {kal['measurement_noise']:.3g}  # [m]"
          + ("  (where the estimate starts)" if estimate else ""))
    print(f"kalman_velocity_prior = {kal['velocity_prior']:.3g}     # [m/s]")
    print(f"kalman_coast_time = {coast:g}            # [s]")
    print(f"kalman_estimate_noise = {'true' if estimate else 'false'}")
    print("kalman_calibrate = true     # the fitted model's covariances scaled online")
    return 0


if __name__ == "__main__":
    sys.exit(main())
