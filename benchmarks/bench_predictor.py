"""The robot-side predictors on recorded pedestrians: error and calibration, held-out apart.

    .venv/bin/python benchmarks/bench_predictor.py --tracks-dir DIR [--json FILE] [--set K=V]

DIR holds the ETH/UCY `frame ped x y` files, read at 0.4 s per sample, except ETH's
`biwi_eth.txt` in the robot protocol: 0.667 s, its video's clock (10 frames at 15 fps; read at
0.4 s its people walk at 2.45 m/s; that reading is reported apart, as `biwi_eth@0.4s`, not a
target). The field's convention reads every file at 0.4 s, ETH too. Scored side by side:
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
every held-out scene; its FDE at T no worse than constant velocity's), clean and with 5 cm of
noise, and writes every number to the JSON (default bench_predictor.json). ``--set
kalman_estimate_noise=false --set kalman_measurement_noise=0.05`` (any kalman_* field,
repeatable) scores other values, e.g. a filter told the noise instead of estimating it;
``--set kalman_calibrate=false`` the covariances as the motion model gives them (``--set
alpha=A`` sets the risk level, whose 1 - A ellipse the tracker calibrates, never beyond the
90 % one). About a minute of CPU.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import predictor_eval as pe  # noqa: E402

from agents.calibration import level_for  # noqa: E402
from hmpcc.contract.scenario import (  # noqa: E402
    ControllerConfig,
    ScenarioError,
    controller_from_table,
)

CONDITIONS = {  # name: (noise [m], miss rate)
    "clean": (0.0, 0.0),
    "noise 5 cm": (0.05, 0.0),
    "20 % missed": (0.0, 0.2),
}
STEPS_SHOWN = (1, 5, 10)  # one step, T/2, T (of T = 10)


def kalman_params(overrides: list[str]) -> dict:
    """The filter's parameters: the `[controller]` defaults, with ``KEY=VALUE`` overrides of
    its kalman_* fields (and alpha: `agents.calibration.level_for`) validated
    as a scenario file's (e.g. kalman_measurement_noise=0.01)."""
    table = {}
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or not (key.startswith("kalman_") or key == "alpha"):
            raise SystemExit(f"--set {item}: expected kalman_<field>=<value> or alpha=<value>")
        flags = {"true": True, "false": False}
        try:
            table[key] = flags[value.lower()] if value.lower() in flags else float(value)
        except ValueError:
            raise SystemExit(f"--set {item}: {value!r} is not a number") from None
    try:
        c = controller_from_table(table, "--set")
    except ScenarioError as e:
        raise SystemExit(str(e)) from None
    return dict(accel_noise=c.kalman_accel_noise, measurement_noise=c.kalman_measurement_noise,
                velocity_prior=c.kalman_velocity_prior, coast_time=c.kalman_coast_time,
                estimate_noise=c.kalman_estimate_noise,
                calibration_level=level_for(c.alpha) if c.kalman_calibrate else None)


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
    """The calibration and error targets on the held-out scenes, per sensing condition."""
    lines = []
    for cond in ("clean", "noise 5 cm"):
        for scene, r in robot[cond].items():
            if r["split"] != "held-out":
                continue
            k, cv = r["kalman"], r["constant_velocity"]
            in90 = [k["inside"]["90"][j - 1] for j in STEPS_SHOWN]
            ok = all(0.85 <= v <= 0.95 for v in in90) and k["fde"] <= cv["fde"]
            lines.append(f"{cond:10s} {scene:14s} kalman inside 90 % at 1, T/2, T: "
                         + ", ".join(f"{100 * v:.1f}" for v in in90)
                         + f" %; FDE {k['fde']:.3f} vs constant velocity {cv['fde']:.3f} m: "
                         + ("met" if ok else "NOT met"))
    return lines


def _scored(scene: str, split: str, condition: str, name: str, r: dict) -> list:
    i90, i50, i99 = r["inside"]["90"], r["inside"]["50"], r["inside"]["99"]
    half = len(i90) // 2 - 1
    return [scene, split, condition, name, round(r["ade"], 3), round(r["fde"], 3),
            f"{100 * i90[0]:.1f} / {100 * i90[half]:.1f} / {100 * i90[-1]:.1f}",
            f"{100 * i50[-1]:.1f} / {100 * i99[-1]:.1f}"]


def _held_out_range(robot: dict, level: str) -> str:
    """The share inside the level's ellipse at one step, T/2 and T: least-most over the held-out
    scenes, exact and at 5 cm."""
    v = [100 * r["kalman"]["inside"][level][j - 1] for cond in ("clean", "noise 5 cm")
         for r in robot[cond].values() if r["split"] == "held-out" for j in STEPS_SHOWN]
    return f"{min(v):.1f}–{max(v):.1f} %"


def _setting(key: str, value) -> str:
    """A filter parameter that a variant --json file changed, as the --set that made it."""
    if key == "calibration_level":
        return ("kalman_calibrate = false" if value is None
                else f"alpha = {1.0 - value:.3g}: its {100 * value:.3g} % ellipse calibrated")
    return f"kalman_{key} = {value}"


def write_results(result: dict, variants: list[dict] = ()) -> int:
    """The results document's predictor tables (``make results``), from a --json file and,
    beside its kalman rows, those of ``variants`` (--json files of other --set values)."""
    from hmpcc_launch import results_io

    cond = result["robot_protocol"]["results"]
    columns = ["scene", "split", "sensing", "predictor", "ADE [m]", "FDE at T [m]",
               "inside 90 % at 1 / T/2 / T [%]", "inside 50 / 99 % at T [%]"]
    kal = result["kalman"]
    labels = [", ".join(_setting(k, v) for k, v in var["kalman"].items() if kal.get(k) != v)
              for var in variants]
    rows = []
    for condition, scenes in cond.items():
        for scene, by in scenes.items():
            rows.append(_scored(scene, by["split"], condition, "kalman", by["kalman"]))
            for var, label in zip(variants, labels, strict=True):
                r = var["robot_protocol"]["results"][condition][scene]["kalman"]
                rows.append(_scored(scene, by["split"], condition, f"kalman ({label})", r))
            for name in ("constant_velocity", "static"):
                rows.append(_scored(scene, by["split"], condition, name, by[name]))
    notes = [f"dt 0.1 s, T = 10 steps (1 s), tracks resampled to dt by linear interpolation; "
             f"ETH read at 0.667 s per sample (its video clock), `biwi_eth@0.4s` at the "
             f"benchmarks' 0.4 s. kalman with the defaults {kal}: q and σ_v fitted on the "
             f"tuning scenes' exact positions (`benchmarks/fit_kalman.py --tracks-dir DIR`), "
             f"σ_m estimated by the filter from what it senses, starting at "
             f"measurement_noise, and Σ^j calibrated online so that the level-p ellipse "
             f"(p = 1 − max(α, 0.1): 90 % at α 0.1) holds p of what the robot senses next "
             f"(docs/design.md §5); "
             f"constant_velocity is the paper's predictor, Σ^j = 0.1 (j + 1) I.",
             "Targets on every held-out scene: " + "; ".join(result["targets"])]
    for var, label in zip(variants, labels, strict=True):
        robot = var["robot_protocol"]["results"]
        notes.append(f"kalman ({label}): on the held-out scenes, exact and at 5 cm, its 90 % "
                     f"ellipse holds {_held_out_range(robot, '90')} and its 99 % ellipse "
                     f"{_held_out_range(robot, '99')} at one step, T/2 and T (the default's: "
                     f"{_held_out_range(cond, '90')} and {_held_out_range(cond, '99')}). The "
                     f"means are the same: one filter, its covariances scaled or not.")
    results_io.write_table(
        "prediction_robot_protocol",
        "python benchmarks/bench_predictor.py --tracks-dir DIR --json F [--set "
        "kalman_calibrate=false]; the table: --results-from F [F ...]",
        results_io.MACHINE, columns, rows, notes,
        title="Prediction on recorded pedestrians (the robot's protocol)",
        section="safety", order=3)
    field = result["field_convention"]
    rows = []
    for condition, scenes in field["results"].items():
        for scene, by in scenes.items():
            for name in ("kalman", "constant_velocity", "static"):
                r = by[name]
                rows.append([scene, by["split"], condition, name, round(r["ade"], 3),
                             round(r["fde"], 3)])
    results_io.write_table(
        "prediction_field_convention",
        "python benchmarks/bench_predictor.py --tracks-dir DIR --json F", results_io.MACHINE,
        ["scene", "split", "sensing", "predictor", "ADE [m]", "FDE [m]"], rows,
        [f"The field's convention: {field['observed']} observed, {field['predicted']} predicted "
         f"at {field['dt']} s per step, every file (ETH included) read at 0.4 s, as "
         "Social-GAN and its successors do."],
        title="Prediction, the field's convention (8 observed / 12 predicted at 0.4 s)",
        section="safety", order=4)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tracks-dir", type=Path,
                    help="folder of the ETH/UCY 'frame ped x y' files (required to measure)")
    ap.add_argument("--json", type=Path, default=Path("bench_predictor.json"),
                    help="where to write every number (default bench_predictor.json)")
    ap.add_argument("--seed", type=int, default=0, help="noise and misses seed (default 0)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a kalman_* [controller] field instead of its default (repeatable)")
    ap.add_argument("--results-from", type=Path, nargs="+", metavar="JSON",
                    help="write the results document's tables (docs/results/) from an earlier "
                         "--json file (the defaults') instead of measuring; further files "
                         "(other --set values) add their kalman rows beside the default's")
    ap.add_argument("--time-scale", type=float, default=1.0, metavar="F",
                    help="in the robot protocol, every recorded person F times as fast (their "
                         "clock divided by F): people unlike those the filter was fitted on "
                         "(default 1)")
    args = ap.parse_args()
    if args.results_from is not None:
        first, *rest = (json.loads(f.read_text()) for f in args.results_from)
        return write_results(first, rest)
    if args.tracks_dir is None:
        ap.error("--tracks-dir is required (or --results-from)")
    t0 = time.perf_counter()
    kal = kalman_params(args.set)
    print("kalman parameters:", kal, "(defaults)" if not args.set else f"(--set {args.set})")
    if args.time_scale <= 0:
        ap.error("--time-scale must be > 0")

    def load(scene, recorded=True):
        tracks = pe.load_scene(args.tracks_dir, scene, recorded)
        return [replace(t, t=t.t / args.time_scale) for t in tracks]

    scenes = {s: ("tuning", load(s)) for s in pe.TUNING}
    scenes |= {s: ("held-out", load(s)) for s in pe.HELD_OUT}
    # ETH on the field's clock too, for the record (not a target: its people at 2.45 m/s)
    scenes["biwi_eth@0.4s"] = ("other", load("biwi_eth", False))
    robot = robot_protocol(scenes, kal, args.seed)
    # the field's convention is its own clock: --time-scale is for the robot protocol only
    field_scenes = {s: (split, pe.load_scene(args.tracks_dir, s, False))
                    for s, (split, _) in scenes.items() if "@" not in s}
    field = field_protocol(field_scenes, kal, args.seed)
    print("\n## targets (held-out scenes)")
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
        "time_scale": args.time_scale,
        "seconds": seconds,
        "controller_defaults": {k: v for k, v in asdict(ControllerConfig()).items()
                                if k.startswith("kalman") or k in ("predictor", "chance")},
    }
    args.json.write_text(json.dumps(result, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
