"""Safety on the paper's set C: contact-free and intrusion-free rates with Wilson 95 % intervals.

Set C (the `crowd` scenario: the maze, 6 unicycles, 15 s) at 3 / 6 / 9 humans x seeds x
alpha in {0.1, 0.01} x {hmpcc, baseline}, every run in-process on the same seeds. Prints, per
cell: contact-free and D_s-intrusion-free rates with their Wilson 95 % intervals, the closest
robot-human distance (min / median over runs), E, fallbacks, the controller step p50 / p99,
and a classification of every contact from states.csv:

- toward:  the robot's velocity over the 0.5 s before the contact pointed at the walker
- stopped: the robot moved less than 5 cm/s (frozen, or cornered)
- evading: the robot was moving away or aside, and the walker still reached it

    python benchmarks/bench_safety.py --seeds 30 --jobs 2     # the README's table (~15 min)
    python benchmarks/bench_safety.py --seeds 5 --humans 9    # a quick look
    python benchmarks/bench_safety.py --scenario hall --set robots.count=10 --set duration=20
    python benchmarks/bench_safety.py --humans 9 --alpha 0.01 --controllers hmpcc \
        --set controller.safety=none    # the paper's controller, no safety stage
    python benchmarks/bench_safety.py --seeds 20 --humans 9 --controllers hmpcc --runs
    python benchmarks/bench_safety.py --seeds 30 --cluster tcp://HOST:8786   # on a Dask cluster
    python benchmarks/bench_safety.py --seeds 60 --humans 9 --controllers hmpcc \
        --set sensing.noise=0.05 --replicates 3   # each episode through 3 draws of the sensor

Another built-in scenario (``--scenario``, with ``--set KEY=VALUE`` as `launch.py run` takes
them) is measured the same way; contact and intrusion then use its radii and D_s.  The runs
go through the batch engine (`hmpcc_launch.batch.engine`): ``--jobs`` local processes, or a
Dask scheduler with ``--cluster`` (workers with this repository on their PYTHONPATH).

``--replicates K`` runs every episode K times, sensed through K draws of the same sensor
(`sensing.seed` = seed, seed + 10^6, ...; the first is the episode as run without the flag).
The closed loop is chaotic, so one draw moves a cell by several episodes; a cell then counts
K * seeds episodes, and the row also gives the count per draw.
"""

from __future__ import annotations

import argparse
import logging
import math
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hmpcc_launch.batch.engine import open_executor  # noqa: E402
from hmpcc_launch.batch.grid import replicate_settings  # noqa: E402
from hmpcc_launch.batch.tables import TOLERANCE, wilson  # noqa: E402, F401 - bench_conflicts

sys.path.insert(0, str(Path(__file__).resolve().parent))
from escape_oracle import read_states  # noqa: E402

WINDOW = 5  # steps of motion looked at before a contact


def classify(states_csv: Path, failures: list[dict], dt: float) -> list[str]:
    """One label per human contact: toward | stopped | evading (see the module docstring)."""
    robots, humans = read_states(states_csv)  # per step: {id: (x, y)}
    labels = []
    for f in failures:
        if f["kind"] != "human":
            continue
        k, rid, hid = f["step"], f["robot"], f["other"]
        k0 = max(min(step for step, here in robots.items() if rid in here), k - WINDOW)
        if rid not in robots.get(k0, {}) or rid not in robots.get(k, {}) \
                or hid not in humans.get(k0, {}) or hid not in humans.get(k, {}):
            labels.append("evading")
            continue
        r0, r1 = np.array(robots[k0][rid]), np.array(robots[k][rid])
        v = (r1 - r0) / ((k - k0) * dt) if k > k0 else np.zeros(2)
        to_walker = np.array(humans[k0][hid]) - r0
        radial = float(v @ to_walker) / max(float(np.hypot(*to_walker)), 1e-9)
        if np.hypot(*v) < 0.05:
            labels.append("stopped")
        elif radial > 0.1:
            labels.append("toward")
        else:
            labels.append("evading")
    return labels


def one_run(job: tuple) -> dict:
    humans, seed, alpha, controller, scenario, settings, replicate = job
    settings = tuple(settings) + replicate_settings(seed, replicate)
    logging.disable(logging.WARNING)
    from hmpcc.contract.scenario import load_scenario, resolve, with_overrides
    from hmpcc_launch.inprocess import run_inprocess

    s = with_overrides(load_scenario(scenario), seed=seed, humans=humans, controller=controller,
                       settings=settings)
    s = resolve(_with_alpha(s, alpha) if alpha > 0.0 else s)
    with tempfile.TemporaryDirectory() as tmp:
        summary = run_inprocess(s, tmp, progress=False)
        labels = classify(Path(tmp) / "states.csv", summary["failures"], s.dt)
    d = summary["min_distances"]["robot_human"]
    return {"humans": humans, "seed": seed, "replicate": replicate, "alpha": alpha,
            "controller": controller,
            "contact": s.robots.radius + s.humans.radius,
            "intrusion": s.controller.safety_distance - TOLERANCE,
            "closest": math.inf if d is None else d, "E": summary["final"]["E"],
            "fallbacks": summary["solver"]["fallbacks"], "labels": labels,
            "escapes": summary["solver"].get("escapes", 0),
            "sources": summary["solver"].get("command_sources", {}),
            "p50": summary["solver"]["step_ms_p50"], "p99": summary["solver"]["step_ms_p99"]}


def _with_alpha(s, alpha: float):
    from dataclasses import replace

    return replace(s, controller=replace(s.controller, alpha=alpha))


def print_header() -> None:
    print("| humans | alpha | controller | contact-free [95 % CI] | intrusion-free [95 % CI] | "
          "closest min / median [m] | E | fallbacks | escapes | solve share (min run) | "
          "step p50 / p99 [ms] | contacts: toward / stopped / evading | "
          "contact-free / intrusion-free per draw |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|", flush=True)


def print_row(cell: list[dict]) -> None:
    """One table row: the runs of one (humans, alpha, controller) cell."""
    h, c = cell[0]["humans"], cell[0]["controller"]
    n = len(cell)
    free = sum(r["closest"] >= r["contact"] for r in cell)
    clear = sum(r["closest"] >= r["intrusion"] for r in cell)
    lo1, hi1 = wilson(free, n)
    lo2, hi2 = wilson(clear, n)
    closest = [r["closest"] for r in cell]
    labels = [x for r in cell for x in r["labels"]]
    counts = " / ".join(str(labels.count(x)) for x in ("toward", "stopped", "evading"))
    p50 = statistics.median(r["p50"] for r in cell)
    p99 = statistics.median(r["p99"] for r in cell)
    alpha = f"{cell[0]['alpha']:g}" if c == "hmpcc" else "-"
    steps = [sum(r["sources"].values()) for r in cell]
    solves = [r["sources"].get("solve", 0) for r in cell]
    share = (f"{sum(solves) / max(sum(steps), 1):.3f} "
             f"({min(s / max(n, 1) for s, n in zip(solves, steps, strict=True)):.3f})")
    print(f"| {h} | {alpha} | {c} | {free}/{n} [{lo1:.2f}, {hi1:.2f}] | "
          f"{clear}/{n} [{lo2:.2f}, {hi2:.2f}] | {min(closest):.3f} / "
          f"{statistics.median(closest):.3f} | {statistics.mean(r['E'] for r in cell):.3f} | "
          f"{sum(r['fallbacks'] for r in cell)} | {sum(r['escapes'] for r in cell)} | "
          f"{share} | {p50:.2f} / {p99:.2f} | {counts} | {_per_draw(cell)} |", flush=True)


def _per_draw(cell: list[dict]) -> str:
    """Contact-free and intrusion-free episodes of each sensor draw, e.g. "57, 59 / 50, 52"."""
    draws = sorted({r["replicate"] for r in cell})
    free = [sum(r["closest"] >= r["contact"] for r in cell if r["replicate"] == k) for k in draws]
    clear = [sum(r["closest"] >= r["intrusion"] for r in cell if r["replicate"] == k)
             for k in draws]
    return f"{', '.join(map(str, free))} / {', '.join(map(str, clear))}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30, help="N seeds per cell")
    ap.add_argument("--first-seed", type=int, default=0, help="the first seed (default 0)")
    ap.add_argument("--humans", type=int, nargs="+", default=[9, 6, 3])
    ap.add_argument("--alpha", type=float, nargs="+", default=[0.1, 0.01])
    ap.add_argument("--controllers", nargs="+", default=["hmpcc", "baseline"])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--cluster", metavar="ADDRESS", help="tcp://HOST:PORT of a Dask scheduler")
    ap.add_argument("--scenario", default="crowd", help="a built-in scenario (default crowd)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scenario field, as `launch.py run --set` (repeatable)")
    ap.add_argument("--detail", action="store_true", help="list the runs with an intrusion")
    ap.add_argument("--replicates", type=int, default=1, metavar="K",
                    help="each episode through K draws of the sensor (default 1)")
    ap.add_argument("--runs", action="store_true",
                    help="list every run (closest distance, E, contacts): to pair seeds")
    a = ap.parse_args()
    from hmpcc.contract.scenario import parse_setting

    settings = tuple(parse_setting(x) for x in a.set)
    # the baseline has no risk level: it runs once per seed, shown with alpha "-"
    cells = [(h, al if c == "hmpcc" else 0.0, c) for h in a.humans for c in a.controllers
             for al in (a.alpha if c == "hmpcc" else a.alpha[:1])]
    rows = []
    print_header()
    with open_executor(a.jobs, a.cluster) as pool:
        for h, al, c in cells:  # a row as soon as its cell is done
            seeds = range(a.first_seed, a.first_seed + a.seeds)
            jobs = [(h, s, al, c, a.scenario, settings, k) for s in seeds
                    for k in range(a.replicates)]
            cell = list(pool.map(one_run, jobs))
            print_row(cell)
            rows += cell
    for r in rows:
        if a.runs or (a.detail and r["closest"] < r["intrusion"]):
            draw = f" draw {r['replicate']}" if a.replicates > 1 else ""
            print(f"humans {r['humans']} alpha {r['alpha']:g} {r['controller']} seed "
                  f"{r['seed']}{draw}: closest {r['closest']:.3f} m, E {r['E']:.3f}, "
                  f"contacts {r['labels']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
