"""The robot-side predictors on recorded pedestrians: error and calibration, held-out apart.

    .venv/bin/python benchmarks/bench_predictor.py --tracks-dir DIR [--json FILE]

DIR holds the ETH/UCY `frame ped x y` files, every one read at 0.4 s per sample (ETH's
`biwi_eth.txt` too, the benchmarks' convention; its video says 0.667 s). Scored side by side:
`kalman` at the `[controller]` defaults (fitted on the tuning scenes by
`benchmarks/fit_kalman.py`), the paper's `constant_velocity` (M = 5, Sigma^j = 0.1 (j+1) I) and
`static`, on the tuning scenes and, separately, the held-out ones (never used to fit).

- Robot protocol: tracks resampled to dt 0.1 s (linear interpolation), everyone present sensed
  at every step (also with 5 cm of seeded Gaussian noise per axis, and with 20 % of the
  detections missed at random), every tracked pedestrian predicted T = 10 steps (1 s) at every
  step and scored where the recording goes on: ADE over the horizon, FDE at T/2 and T (= 1 s),
  and the share of recorded positions inside the predicted 50 / 90 / 99 % ellipses at one
  step, T/2 and T (every step in the JSON).
- The field's convention: 8 observed / 12 predicted samples at 0.4 s, every window of 20
  consecutive samples, a fresh predictor per window; ADE / FDE in metres, comparable with the
  published tables (which read ETH at 0.4 s, as here).

Prints tables and the targets (kalman's 90 % ellipse holds 85-95 % at one step, T/2 and T on
every held-out scene; its FDE at T no worse than constant velocity's), writes every number to
the JSON (default bench_predictor.json). About a minute on a quiet 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import predictor_eval as pe  # noqa: E402

from hmpcc.contract.scenario import ControllerConfig  # noqa: E402

CONDITIONS = {  # name: (noise [m], miss rate)
    "clean": (0.0, 0.0),
    "noise 5 cm": (0.05, 0.0),
    "20 % missed": (0.0, 0.2),
}
STEPS_SHOWN = (1, 5, 10)  # one step, T/2, T (of T = 10)


def kalman_defaults() -> dict:
    c = ControllerConfig()
    return dict(accel_noise=c.kalman_accel_noise, measurement_noise=c.kalman_measurement_noise,
                velocity_prior=c.kalman_velocity_prior, coast_time=c.kalman_coast_time)


def _row(scene: str, split: str, name: str, s: dict, steps=STEPS_SHOWN) -> str:
    ins = " ".join(f"{100 * s['inside'][lvl][j - 1]:5.1f}" for lvl in ("50", "90", "99")
                   for j in steps)
    return (f"{scene:14s} {split:8s} {name:17s} {s['ade']:6.3f} {s['fde_half']:6.3f} "
            f"{s['fde']:6.3f} | {ins}")


def robot_protocol(scenes: dict, kal: dict, seed: int) -> dict:
    out = {}
    head = " ".join(f"{lvl}@{j:<2d}" for lvl in ("50", "90", "99") for j in STEPS_SHOWN)
    for cond, (noise, miss) in CONDITIONS.items():
        print(f"\n## robot protocol, dt 0.1 s, T = 10 (1 s): {cond}")
        print(f"{'scene':14s} {'split':8s} {'predictor':17s} {'ADE':>6s} {'FDE/2':>6s} "
              f"{'FDE':>6s} | inside the ellipse [%] at step: {head}")
        out[cond] = {}
        for i, (scene, (split, tracks)) in enumerate(scenes.items()):
            out[cond][scene] = {"split": split}
            for name in pe.PREDICTORS:
                s = pe.score_scene(tracks, name, kal, noise=noise, miss_rate=miss,
                                   seed=seed + i).summary()
                out[cond][scene][name] = s
                print(_row(scene, split, name, s))
    return out


def field_protocol(scenes: dict, kal: dict, seed: int) -> dict:
    out = {}
    for cond, noise in (("clean", 0.0), ("noise 5 cm", 0.05)):
        print(f"\n## field convention: 8 observed / 12 predicted at 0.4 s: {cond}")
        print(f"{'scene':14s} {'split':8s} {'predictor':17s} {'ADE':>6s} {'FDE/2':>6s} "
              f"{'FDE':>6s} | inside [%] at step 1, 6, 12: 50 % x3, 90 % x3, 99 % x3")
        out[cond] = {}
        for i, (scene, (split, tracks)) in enumerate(scenes.items()):
            windows = pe.field_windows(tracks)
            out[cond][scene] = {"split": split, "windows": int(len(windows))}
            for name in pe.PREDICTORS:
                s = pe.score_field(windows, name, kal, noise=noise, seed=seed + i).summary()
                out[cond][scene][name] = s
                print(_row(scene, split, name, s, steps=(1, 6, 12)))
    return out


def targets(robot: dict) -> list[str]:
    """The calibration and error targets on the held-out scenes, clean observations."""
    lines = []
    for scene, r in robot["clean"].items():
        if r["split"] != "held-out":
            continue
        k, cv = r["kalman"], r["constant_velocity"]
        in90 = [k["inside"]["90"][j - 1] for j in STEPS_SHOWN]
        ok = all(0.85 <= v <= 0.95 for v in in90) and k["fde"] <= cv["fde"]
        lines.append(f"{scene:14s} kalman inside 90 % at 1, T/2, T: "
                     + ", ".join(f"{100 * v:.1f}" for v in in90)
                     + f" %; FDE {k['fde']:.3f} vs constant velocity {cv['fde']:.3f} m: "
                     + ("met" if ok else "NOT met"))
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tracks-dir", type=Path, required=True,
                    help="folder of the ETH/UCY 'frame ped x y' files")
    ap.add_argument("--json", type=Path, default=Path("bench_predictor.json"),
                    help="where to write every number (default bench_predictor.json)")
    ap.add_argument("--seed", type=int, default=0, help="noise and misses seed (default 0)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    kal = kalman_defaults()
    print("kalman parameters (the [controller] defaults):", kal)
    scenes = {s: ("tuning", pe.load_scene(args.tracks_dir, s)) for s in pe.TUNING}
    scenes |= {s: ("held-out", pe.load_scene(args.tracks_dir, s)) for s in pe.HELD_OUT}
    robot = robot_protocol(scenes, kal, args.seed)
    field = field_protocol(scenes, kal, args.seed)
    print("\n## targets (held-out scenes, clean)")
    lines = targets(robot)
    print("\n".join(lines))
    seconds = time.perf_counter() - t0
    print(f"\n{seconds:.0f} s")
    result = {
        "kalman": kal,
        "paper_constant_velocity": pe.PAPER,
        "track_dt": pe.TRACK_DT,
        "robot_protocol": {"dt": 0.1, "horizon": 10, "conditions": CONDITIONS,
                           "results": robot},
        "field_convention": {"dt": pe.TRACK_DT, "observed": 8, "predicted": 12,
                             "results": field},
        "targets": lines,
        "seconds": seconds,
        "controller_defaults": {k: v for k, v in asdict(ControllerConfig()).items()
                                if k.startswith("kalman") or k in ("predictor", "chance")},
    }
    args.json.write_text(json.dumps(result, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
