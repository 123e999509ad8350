"""Run outputs (docs/design.md §8): scenario.toml, states.csv, metrics.csv, summary.json, plans.

Floats are written with repr so files read back bit-identical, and the same run always writes
the same bytes (states.csv is the reproducibility contract between in-process and distributed).

Crash safety (docs/design.md §8): each step's rows of a CSV go to the operating system in one
write, unbuffered, as the step is recorded; so a world that is killed leaves files that end on a
whole step (or, rarely, inside the last one, which `launch.py run` then cuts off), and
metrics.csv is never more than one step behind states.csv.  summary.json says ``"complete":
true`` when the world wrote it at the end of the run.

A full disk (or any failed write) raises an OSError that names the file, whose message is one
line for the user.  A step's rows that did not fit are cut off again, so every CSV still ends
on a whole row; summary.json is written whole or not at all (no ``.tmp`` is left), and when the
full summary does not fit a short one with ``"complete": false`` and the error is tried.

Real time (docs/design.md §3, "Scale"): the coverage integrals of a metrics row (a Voronoi
partition of the team and its quadrature, most of the world's work per tick) are computed by a
`CoverageWorker` thread instead, so that the tick only records the states and the minimum
distances.  Its rows are the same numbers and are written in step order, after that step's
states; metrics.csv trails states.csv by at most `METRICS_BACKLOG` steps (the tick waits for the
worker beyond that, and counts the wait), so a world that dies still leaves both files on whole
steps, which the launcher cuts to the same last step.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import queue
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hmpcc.contract.messages import Command
from hmpcc.contract.scenario import dump_scenario
from hmpcc.model.dynamics import make_dynamics
from world.metrics import CoverageMetrics, SafetyMonitor
from world.sim import Simulation


def percentile(values, q) -> float:
    """The q-th percentile of values, 0.0 for none."""
    return float(np.percentile(values, q)) if len(values) else 0.0


class StepWriter:
    """A CSV file written one step at a time: `writerows` sends all the rows of a step to the
    operating system in one unbuffered write (lines end with \\n, as csv.writer writes them)."""

    def __init__(self, path: Path, header: list[str]):
        self.path = Path(path)
        try:
            self._f = open(path, "wb", buffering=0)
        except OSError as e:
            raise OSError(e.errno, f"cannot write: {e.strerror}", str(path)) from None
        self._end = 0  # the offset after the last whole write
        self.writerows([header])

    def writerows(self, rows) -> None:
        """Append rows; an OSError (a full disk) names the file and leaves it ending on the
        rows written before."""
        text = io.StringIO()
        csv.writer(text, lineterminator="\n").writerows(rows)
        data = text.getvalue().encode()
        view = memoryview(data)
        fd = self._f.fileno()
        try:
            while view:  # a write to a regular file is whole unless a signal cuts it short
                view = view[os.write(fd, view):]
        except OSError as e:
            try:
                os.ftruncate(fd, self._end)  # no half row: readers see whole rows only
                os.lseek(fd, self._end, os.SEEK_SET)
            except OSError:
                pass
            raise OSError(e.errno, f"cannot write: {e.strerror}", str(self.path)) from None
        self._end += len(data)

    def writerow(self, row) -> None:
        """Append one row (as `writerows`)."""
        self.writerows([row])

    def close(self) -> None:
        """Close the file."""
        self._f.close()


METRICS_BACKLOG = 10  # steps a background metrics row may trail its states (1 s at 10 Hz)


@dataclass(frozen=True, slots=True)
class StateRecord:
    """What a metrics row needs of one recorded step (taken on the tick, computed later)."""

    step: int
    t: float
    xy: np.ndarray  # (N, 2) [m] robot positions
    distances: dict  # this step's minimum distances [m] (inf if none)
    safety: dict  # the run up to this step: success, safe, failures, min_robot_* [m]


class CoverageWorker:
    """A thread that turns `StateRecord`s into metrics rows, in order (`compute(record)`).

    `put` waits only when `backlog` records are queued already, and says so; an exception in
    `compute` stops the worker and is raised again by the next `put` or by `close`.
    """

    def __init__(self, compute, backlog: int = METRICS_BACKLOG):
        self._compute = compute
        self._queue: queue.Queue = queue.Queue(maxsize=backlog)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="metrics", daemon=True)
        self._thread.start()

    def put(self, record: StateRecord) -> bool:
        """Queue a record; True if the queue was full and this call waited."""
        self._raise()
        try:
            self._queue.put_nowait(record)
            return False
        except queue.Full:
            self._queue.put(record)
            return True

    def close(self) -> None:
        """Compute every queued record, then stop the thread."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        self._raise()

    def _raise(self) -> None:
        if self._error is not None:
            raise RuntimeError("the metrics worker failed") from self._error

    def _run(self) -> None:
        while (record := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._compute(record)
                except BaseException as e:  # kept for the main loop, which ends the run
                    self._error = e


class RunRecorder:
    """Records a run step by step; `finish` writes summary.json and returns the summary.

    `background_metrics`: compute the metrics rows on a `CoverageWorker` (real time);
    `on_metrics(row, record)`: called with every metrics row once it is written (on the
    worker's thread in the background).
    """

    def __init__(self, out: str | Path | None, sim: Simulation, record_plans: bool = False,
                 background_metrics: bool = False, on_metrics=None):
        self.sim = sim
        self.on_metrics = on_metrics
        self.metrics_waits = 0  # ticks that waited for a full metrics backlog
        s = sim.scenario
        self.coverage = CoverageMetrics(sim.env, sim.density, s.robots.sensing_range)
        self.safety = SafetyMonitor(sim.env, s.robots.radius, s.humans.radius,
                                    s.controller.safety_distance, dt=s.dt)
        self.step_ms: list[float] = []
        self.per_robot: dict[int, dict] = {}
        self.missed = 0
        # robot-steps whose controller raised (a command with stats.error), and the first
        # error of each robot, which summary.json lists among the failures
        self.controller_errors = 0
        self.first_errors: dict[int, dict] = {}
        self.took_part: set[int] = set()  # robots present at some recorded step
        self.humans_seen: set[int] = set()  # humans present at some recorded step (replay)
        self.last_metrics: dict = {}
        self.out = Path(out) if out is not None else None
        self._files = []
        self._plans = self._predictions = None
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)
            try:
                dump_scenario(s, self.out / "scenario.toml")
            except OSError as e:  # a full disk: the error names the file
                path = self.out / "scenario.toml"
                raise OSError(e.errno, f"cannot write: {e.strerror}", str(path)) from None
            self._states = self._open("states.csv", ["step", "t", "kind", "id", "x", "y", "theta"])
            self._metrics = self._open("metrics.csv", ["step", "t", "H", "E", "Hr", "robots",
                                                       "min_robot_human", "min_robot_obstacle",
                                                       "min_robot_robot"])
            if record_plans:
                self._plans = self._open("plans.csv", ["step", "robot", "j", "x", "y"])
                self._predictions = self._open(
                    "predictions.csv", ["step", "robot", "human", "j", "x", "y", "sxx", "sxy",
                                        "syy"])
        self._worker = CoverageWorker(self._metrics_row) if background_metrics else None

    def _open(self, name, header):
        w = StepWriter(self.out / name, header)
        self._files.append(w)
        return w

    def record_state(self) -> dict:
        """Record the current state: its states.csv rows, and its metrics.csv row (at once, or
        queued to the worker); returns the latest metrics row written (this step's, unless the
        metrics are computed in the background)."""
        sim = self.sim
        ids, states = sim.robot_arrays()
        self.took_part.update(int(r) for r in ids)
        self.humans_seen.update(int(h) for h in sim.crowd.ids)
        xy = states[:, :2].copy()
        dmin = self.safety.check(sim.step, ids, xy, sim.crowd.ids, sim.crowd.xy)
        mon = self.safety
        record = StateRecord(sim.step, sim.t, xy, dmin, {
            "success": mon.success, "safe": mon.safe, "failures": tuple(mon.failures),
            "min_robot_robot": mon.min_robot_robot, "min_robot_human": mon.min_robot_human,
            "min_robot_obstacle": mon.min_robot_obstacle})
        if self.out is not None:
            has_heading = make_dynamics(sim.scenario.robots.dynamics).has_heading
            rows = []
            for rid, x in zip(ids, states, strict=True):
                theta = float(x[2]) if has_heading else 0.0
                rows.append([sim.step, repr(sim.t), "robot", int(rid), repr(float(x[0])),
                             repr(float(x[1])), repr(theta)])
            for hid, hxy, th in zip(sim.crowd.ids, sim.crowd.xy, sim.crowd.heading, strict=True):
                rows.append([sim.step, repr(sim.t), "human", int(hid),
                             repr(float(hxy[0])), repr(float(hxy[1])), repr(float(th))])
            self._write(self._states, rows)  # the states first: metrics never run ahead of them
        if self._worker is None:
            self._metrics_row(record)
        elif self._worker.put(record):
            self.metrics_waits += 1
        return self.last_metrics

    def _metrics_row(self, record: StateRecord) -> None:
        """Compute and write the metrics row of one recorded step."""
        cov = self.coverage(record.xy)
        dmin = record.distances
        row = {"step": record.step, "t": record.t, "H": cov.H, "E": cov.E, "Hr": cov.Hr,
               "robots": len(record.xy), **{f"min_{k}": v for k, v in dmin.items()}}
        if self.out is not None:
            self._write(self._metrics, [[record.step, repr(record.t), repr(cov.H), repr(cov.E),
                                         repr(cov.Hr), len(record.xy)]
                                        + [repr(v) if math.isfinite(v) else ""
                                           for v in dmin.values()]])
        self.last_metrics = row
        if self.on_metrics is not None:
            self.on_metrics(row, record)

    def record_commands(self, step: int, commands: dict[int, Command]) -> None:
        """Solver statistics and (optionally) plans and predictions of one step's commands."""
        for rid in sorted(commands):
            c = commands[rid]
            st = c.stats
            if st.error:
                self.controller_errors += 1
                self.first_errors.setdefault(rid, {"step": step, "robot": rid,
                                                   "kind": "controller_error", "other": -1,
                                                   "error": st.error})
            self.step_ms.append(st.solve_ms)
            r = self.per_robot.setdefault(rid, {"steps": 0, "fallbacks": 0, "escapes": 0,
                                                "solve_ms": [], "iterations": 0, "slack": 0.0,
                                                "sources": {}})
            r["steps"] += 1
            r["fallbacks"] += int(st.fallback)
            r["escapes"] += int("escape" in st.status)  # a safer plan than the first one
            r["sources"][st.source] = r["sources"].get(st.source, 0) + 1
            r["solve_ms"].append(st.solve_ms)
            r["iterations"] += st.iterations
            r["slack"] += st.slack
            if self._plans is not None:
                self._write(self._plans, [[step, rid, j, repr(float(x)), repr(float(y))]
                                          for j, (x, y) in enumerate(c.plan, start=1)])
                rows = []
                for h, hid in enumerate(c.prediction_ids):
                    for j in range(c.prediction_means.shape[1]):
                        m, S = c.prediction_means[h, j], c.prediction_covs[h, j]
                        rows.append([step, rid, int(hid), j + 1, repr(float(m[0])),
                                     repr(float(m[1])), repr(float(S[0, 0])),
                                     repr(float(S[0, 1])), repr(float(S[1, 1]))])
                self._write(self._predictions, rows)

    def _write(self, writer: StepWriter, rows) -> None:
        """Rows to a CSV; when they do not fit (a full disk), summary.json says ``complete:
        false`` and the error (as far as the disk takes it), and the OSError goes on."""
        try:
            writer.writerows(rows)
        except OSError as e:
            if threading.current_thread() is threading.main_thread() or self._worker is None:
                try:
                    self.finish({"error": str(e)}, complete=False)
                except OSError:
                    pass  # not even the short summary fits; the caller reports `e`
            raise

    def summary(self, extra: dict | None = None) -> dict:
        """The run's summary.json content, with `extra` keys merged in."""
        s = self.sim.scenario
        fails = [{"step": f.step, "robot": f.robot, "kind": f.kind, "other": f.other}
                 for f in self.safety.failures]
        fails += [self.first_errors[r] for r in sorted(self.first_errors)]
        per_robot = {
            str(rid): {"steps": r["steps"], "fallbacks": r["fallbacks"], "escapes": r["escapes"],
                       "step_ms_p50": percentile(r["solve_ms"], 50),
                       "step_ms_p99": percentile(r["solve_ms"], 99),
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
            # a replay's people come and go: how many were in the run
            "humans": len(self.humans_seen) if s.humans.model == "replay" else s.humans.count,
            "dynamics": s.robots.dynamics,
            "success": self.safety.success and not self.controller_errors,
            "safe": self.safety.safe,
            "failures": fails,
            "final": {"H": self.last_metrics.get("H"), "E": self.last_metrics.get("E"),
                      "Hr": self.last_metrics.get("Hr")},
            "min_distances": self.safety.min_distances(),
            # human contacts with who moved into whom, and the proxemic shares (world/contacts)
            "contacts": list(self.safety.contact_log.contacts),
            "proxemics": self.safety.contact_log.proxemics(),
            "solver": {
                "step_ms_mean": float(np.mean(self.step_ms)) if self.step_ms else 0.0,
                "step_ms_p50": percentile(self.step_ms, 50),
                "step_ms_p99": percentile(self.step_ms, 99),
                "step_ms_max": float(max(self.step_ms)) if self.step_ms else 0.0,
                "fallbacks": sum(r["fallbacks"] for r in self.per_robot.values()),
                "escapes": sum(r["escapes"] for r in self.per_robot.values()),
                "command_sources": _command_sources(self.per_robot.values()),
                "missed_commands": self.missed,
                "controller_errors": self.controller_errors,
                "per_robot": per_robot,
            },
        }
        if extra:
            summary.update(extra)
        if self.first_errors:
            first = min(self.first_errors.values(), key=lambda e: (e["step"], e["robot"]))
            summary.setdefault("error", controller_error_text(first, self.controller_errors))
        if "wall_ms_per_robot_step" in summary and not self.step_ms:
            summary["wall_ms_per_robot_step"] = None  # no robot-step to divide by
        return summary

    def finish(self, extra: dict | None = None, complete: bool = True) -> dict:
        """Close the CSV files, write summary.json, return the summary.

        `complete`: the run got to its end (its duration, a `stop`, or a signal asking it to
        end: ``interrupted`` says which); False when the world writes what it has after a
        failure (docs/design.md §8).
        """
        extra = dict(extra or {})
        if self._worker is not None:
            worker, self._worker = self._worker, None
            try:
                worker.close()  # every queued row written: the final H and E are the last step's
            except RuntimeError as e:
                complete = False
                extra.setdefault("error", f"{e}: {e.__cause__!r}")
        summary = {**self.summary(extra), "complete": complete}
        for f in self._files:
            f.close()
        self._files = []
        if self.out is not None:
            write_summary(self.out, summary)
        return summary


def controller_error_text(first: dict, count: int) -> str:
    """What ended a run whose controllers raised: the first error (a failures entry of kind
    controller_error) and how many robot-steps raised in all."""
    more = f" ({count} robot-steps raised in all)" if count > 1 else ""
    return (f"robot {first['robot']}'s controller raised at step {first['step']}: "
            f"{first['error']}{more}")


def write_summary(out: Path, summary: dict) -> None:
    """summary.json in the folder `out`, replaced whole (never a half-written file).

    When it does not fit (a full disk), a short summary that says ``"complete": false`` and
    the error is tried instead; if that fails too, the OSError (naming the file) is raised.
    No ``summary.json.tmp`` is left either way."""
    path = Path(out) / "summary.json"
    try:
        _replace_json(path, json.dumps(summary, indent=2, sort_keys=False) + "\n")
        return
    except OSError as e:
        error = OSError(e.errno, f"cannot write: {e.strerror}", str(path))
    short = {k: summary[k] for k in ("controller", "seed", "steps", "mode") if k in summary}
    short.update(complete=False, error=f"{summary.get('error') or error}")
    try:
        _replace_json(path, json.dumps(short))
    except OSError:
        raise error from None
    raise error


def _replace_json(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def _command_sources(robots) -> dict[str, int]:
    """Robot-steps by where the applied input came from: solve, fallback and manoeuvre always
    (DESIGN: summary.json solver.command_sources), and whatever else a user's controller says."""
    total = {"solve": 0, "fallback": 0, "manoeuvre": 0}
    for r in robots:
        for source, n in sorted(r["sources"].items()):
            total[source] = total.get(source, 0) + n
    return total
