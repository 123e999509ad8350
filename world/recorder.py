"""Run outputs (docs/design.md §8): scenario.toml, states.csv, metrics.csv, summary.json, plans.

Floats are written with repr so files read back bit-identical, and the same run always writes
the same bytes (states.csv is the reproducibility contract between in-process and distributed).

Crash safety (docs/design.md §8): each step's rows of a CSV go to the operating system in one
write, unbuffered, as the step is recorded; so a world that is killed leaves files that end on a
whole step (or, rarely, inside the last one, which `launch.py run` then cuts off), and
metrics.csv is never more than one step behind states.csv.  summary.json says ``"complete":
true`` when the world wrote it at the end of the run.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

import numpy as np

from hmpcc.contract.messages import Command
from hmpcc.contract.scenario import dump_scenario
from world.metrics import CoverageMetrics, SafetyMonitor
from world.sim import Simulation


def _percentile(values, q):
    return float(np.percentile(values, q)) if len(values) else 0.0


class StepWriter:
    """A CSV file written one step at a time: `writerows` sends all the rows of a step to the
    operating system in one unbuffered write (lines end with \\n, as csv.writer writes them)."""

    def __init__(self, path: Path, header: list[str]):
        self._f = open(path, "wb", buffering=0)
        self.writerows([header])

    def writerows(self, rows) -> None:
        text = io.StringIO()
        csv.writer(text, lineterminator="\n").writerows(rows)
        data = text.getvalue().encode()
        view = memoryview(data)
        while view:  # a write to a regular file is whole unless a signal cuts it short
            view = view[os.write(self._f.fileno(), view):]

    def writerow(self, row) -> None:
        self.writerows([row])

    def close(self) -> None:
        self._f.close()


class RunRecorder:
    """Records a run step by step; `finish` writes summary.json and returns the summary."""

    def __init__(self, out: str | Path | None, sim: Simulation, record_plans: bool = False):
        self.sim = sim
        s = sim.scenario
        self.coverage = CoverageMetrics(sim.env, sim.density, s.robots.sensing_range)
        self.safety = SafetyMonitor(sim.env, s.robots.radius, s.humans.radius,
                                    s.controller.safety_distance)
        self.step_ms: list[float] = []
        self.per_robot: dict[int, dict] = {}
        self.missed = 0
        self.took_part: set[int] = set()  # robots present at some recorded step
        self.last_metrics: dict = {}
        self.out = Path(out) if out is not None else None
        self._files = []
        self._plans = self._predictions = None
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)
            dump_scenario(s, self.out / "scenario.toml")
            self._states = self._open("states.csv", ["step", "t", "kind", "id", "x", "y", "theta"])
            self._metrics = self._open("metrics.csv", ["step", "t", "H", "E", "Hr", "robots",
                                                       "min_robot_human", "min_robot_obstacle",
                                                       "min_robot_robot"])
            if record_plans:
                self._plans = self._open("plans.csv", ["step", "robot", "j", "x", "y"])
                self._predictions = self._open(
                    "predictions.csv", ["step", "robot", "human", "j", "x", "y", "sxx", "sxy",
                                        "syy"])

    def _open(self, name, header):
        w = StepWriter(self.out / name, header)
        self._files.append(w)
        return w

    def record_state(self) -> dict:
        """Record the current state (states.csv, metrics.csv); returns the metrics row."""
        sim = self.sim
        ids, states = sim.robot_arrays()
        self.took_part.update(int(r) for r in ids)
        xy = states[:, :2]
        cov = self.coverage(xy)
        dmin = self.safety.check(sim.step, ids, xy, sim.crowd.ids, sim.crowd.xy)
        row = {"step": sim.step, "t": sim.t, "H": cov.H, "E": cov.E, "Hr": cov.Hr,
               "robots": len(ids), **{f"min_{k}": v for k, v in dmin.items()}}
        self.last_metrics = row
        if self.out is not None:
            has_heading = sim.scenario.robots.dynamics == "unicycle"
            rows = []
            for rid, x in zip(ids, states, strict=True):
                theta = float(x[2]) if has_heading else 0.0
                rows.append([sim.step, repr(sim.t), "robot", int(rid), repr(float(x[0])),
                             repr(float(x[1])), repr(theta)])
            for hid, hxy, th in zip(sim.crowd.ids, sim.crowd.xy, sim.crowd.heading, strict=True):
                rows.append([sim.step, repr(sim.t), "human", int(hid),
                             repr(float(hxy[0])), repr(float(hxy[1])), repr(float(th))])
            self._states.writerows(rows)  # the states first: metrics never run ahead of them
            self._metrics.writerow([sim.step, repr(sim.t), repr(cov.H), repr(cov.E), repr(cov.Hr),
                                    len(ids)] + [repr(v) if math.isfinite(v) else ""
                                                 for v in dmin.values()])
        return row

    def record_commands(self, step: int, commands: dict[int, Command]) -> None:
        """Solver statistics and (optionally) plans and predictions of one step's commands."""
        for rid in sorted(commands):
            c = commands[rid]
            st = c.stats
            self.step_ms.append(st.solve_ms)
            r = self.per_robot.setdefault(rid, {"steps": 0, "fallbacks": 0, "escapes": 0,
                                                "solve_ms": [], "iterations": 0, "slack": 0.0})
            r["steps"] += 1
            r["fallbacks"] += int(st.fallback)
            r["escapes"] += int("escape" in st.status)  # a safer plan than the first one
            r["solve_ms"].append(st.solve_ms)
            r["iterations"] += st.iterations
            r["slack"] += st.slack
            if self._plans is not None:
                self._plans.writerows([step, rid, j, repr(float(x)), repr(float(y))]
                                      for j, (x, y) in enumerate(c.plan, start=1))
                rows = []
                for h, hid in enumerate(c.prediction_ids):
                    for j in range(c.prediction_means.shape[1]):
                        m, S = c.prediction_means[h, j], c.prediction_covs[h, j]
                        rows.append([step, rid, int(hid), j + 1, repr(float(m[0])),
                                     repr(float(m[1])), repr(float(S[0, 0])),
                                     repr(float(S[0, 1])), repr(float(S[1, 1]))])
                self._predictions.writerows(rows)

    def summary(self, extra: dict | None = None) -> dict:
        s = self.sim.scenario
        fails = [{"step": f.step, "robot": f.robot, "kind": f.kind, "other": f.other}
                 for f in self.safety.failures]
        per_robot = {
            str(rid): {"steps": r["steps"], "fallbacks": r["fallbacks"], "escapes": r["escapes"],
                       "step_ms_p50": _percentile(r["solve_ms"], 50),
                       "step_ms_p99": _percentile(r["solve_ms"], 99),
                       "mean_iterations": r["iterations"] / max(r["steps"], 1),
                       "slack_total": r["slack"]}
            for rid, r in sorted(self.per_robot.items())
        }
        summary = {
            "scenario": s.name,
            "controller": s.controller.kind,
            "seed": s.seed,
            "steps": self.sim.step,
            "robots": len(self.took_part),  # that took part (joined ones included)
            "scenario_robots": s.robots.count,  # the scenario's team at step 0
            "humans": s.humans.count,
            "dynamics": s.robots.dynamics,
            "success": self.safety.success,
            "safe": self.safety.safe,
            "failures": fails,
            "final": {"H": self.last_metrics.get("H"), "E": self.last_metrics.get("E"),
                      "Hr": self.last_metrics.get("Hr")},
            "min_distances": self.safety.min_distances(),
            "solver": {
                "step_ms_p50": _percentile(self.step_ms, 50),
                "step_ms_p99": _percentile(self.step_ms, 99),
                "step_ms_max": float(max(self.step_ms)) if self.step_ms else 0.0,
                "fallbacks": sum(r["fallbacks"] for r in self.per_robot.values()),
                "escapes": sum(r["escapes"] for r in self.per_robot.values()),
                "missed_commands": self.missed,
                "per_robot": per_robot,
            },
        }
        if extra:
            summary.update(extra)
        if "wall_ms_per_robot_step" in summary and not self.step_ms:
            summary["wall_ms_per_robot_step"] = None  # no robot-step to divide by
        return summary

    def finish(self, extra: dict | None = None, complete: bool = True) -> dict:
        """Close the CSV files, write summary.json, return the summary.

        `complete`: the run got to its end (its duration, a `stop`, or a signal asking it to
        end: ``interrupted`` says which); False when the world writes what it has after a
        failure (docs/design.md §8).
        """
        summary = {**self.summary(extra), "complete": complete}
        for f in self._files:
            f.close()
        self._files = []
        if self.out is not None:
            write_summary(self.out, summary)
        return summary


def write_summary(out: Path, summary: dict) -> None:
    """summary.json in the folder `out`, replaced whole (never a half-written file)."""
    tmp = Path(out) / "summary.json.tmp"
    with open(tmp, "w") as f:
        json.dump(summary, f, indent=2, sort_keys=False)
        f.write("\n")
    os.replace(tmp, Path(out) / "summary.json")
