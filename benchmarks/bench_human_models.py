"""What each human model costs the world per step, and how its people walk.

For walkers and social force in set C's maze (the `crowd` scenario, 6 robots, 6 and 12 people)
and in the `hall` (30 x 30 m, 50 robots, 20 and 50 people), and for the recorded scenes
(replay), steps the human model alone (robots standing at their drawn
starts, which the social force people see) and prints the milliseconds per step (median of the
steps) and the people's median speed and closest pair distance. Numbers to read, not to assert.

    python benchmarks/bench_human_models.py [--steps 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hmpcc.contract.scenario import load_scenario, resolve, with_overrides
from world.sim import Simulation


def measure(s, steps: int) -> dict:
    sim = Simulation(s)
    robot_xy = sim.robot_arrays()[1][:, :2].copy()
    ms, speeds, closest = [], [], np.inf
    prev = dict(zip(sim.crowd.ids.tolist(), sim.crowd.xy.copy(), strict=True))
    for _ in range(steps):
        t0 = time.perf_counter()
        sim.crowd.step(s.dt, robot_xy)
        ms.append(1e3 * (time.perf_counter() - t0))
        now = dict(zip(sim.crowd.ids.tolist(), sim.crowd.xy.copy(), strict=True))
        speeds += [np.hypot(*(now[h] - prev[h])) / s.dt for h in now if h in prev]
        xy = sim.crowd.xy
        if len(xy) > 1:
            d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
            closest = min(closest, d[np.triu_indices(len(xy), 1)].min())
        prev = now
    return {"people": len(prev), "ms_p50": float(np.median(ms)), "ms_max": float(max(ms)),
            "speed_p50": float(np.median(speeds)) if speeds else float("nan"),
            "closest": float(closest)}


def main(steps: int) -> None:
    print(f"{'case':32s} {'people':>6s} {'ms/step p50':>11s} {'max':>7s} {'speed p50':>9s} "
          f"{'closest':>7s}")
    cases = []
    for model in ("walkers", "social_force"):
        for scenario, n in (("crowd", 6), ("crowd", 12), ("hall", 20), ("hall", 50)):
            cases.append((f"{scenario} {model} {n}", with_overrides(
                load_scenario(scenario), humans=n, settings=[("humans.model", model)])))
    for scene in ("hotel", "zara1", "zara2", "univ", "eth"):
        cases.append((f"{scene} replay", resolve(load_scenario(scene))))
    for name, s in cases:
        r = measure(s, steps)
        print(f"{name:32s} {r['people']:6d} {r['ms_p50']:11.3f} {r['ms_max']:7.2f} "
              f"{r['speed_p50']:9.2f} {r['closest']:7.2f}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="steps per case (0.1 s each)")
    main(ap.parse_args().steps)
