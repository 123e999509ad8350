"""Could any robot have stayed outside D_s? Reachability with perfect foresight.

For a run whose people do not react to robots (the conflict battery's walkers), their true
positions at every step are known after the run. An ideal single integrator (|u_x|, |u_y| <=
``speed``: per axis, as the model's bounds) that knows them all stays outside D_s of every
person at every step if and only if the set of positions it can reach while doing so is never
empty. That set is computed on a grid: each step it grows by one step's motion (a square of
half-side speed x dt) and loses the positions inside D_s of a person, outside the boundary
(shrunk by the robot's radius, as the MPC's state rows) or within D_s of an obstacle.

A robot whose input bounds per axis are no larger (every dynamics of this project at its
defaults: a unicycle's and a double integrator's positions move no faster) cannot do better, so
a run inside D_s where this says "escapable" is the controller's miss, and one where it says
"not escapable" was lost at the start. The grid is ``cell`` fine: a position within a cell's
diagonal of the edge of D_s can be misjudged.

The same question of any recorded run in which people do not react to robots (walkers, replayed
pedestrians): for every contact (and with ``--intrusions`` every first entry inside D_s) of the
run folders given, could an ideal robot with the run's speed limit, starting where the robot
was ``--lead`` seconds before (or where it was when that person appeared, if later), have kept
clear of every person until ``--after`` seconds past it? "lost" means that no robot could
have from there: the failure was decided earlier, or, for a person who appeared beside the
robot, was never in its hands.

    python benchmarks/escape_oracle.py runs/rec_held --lead 0.5 1 2
    python benchmarks/escape_oracle.py runs/setc --intrusions
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import logging
import sys
from pathlib import Path

import numpy as np
import shapely
from scipy import ndimage

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

CELL = 0.02  # [m] the grid's spacing


def escapable(start, people: np.ndarray, boundary, obstacles=(), *, speed: float, dt: float,
              safety_distance: float, radius: float, cell: float = CELL, disk: bool = False,
              obstacle_distance: float | None = None) -> float | None:
    """None when an ideal robot starting at ``start`` (2,) [m] can keep outside
    ``safety_distance`` [m] of every person over the whole run, ``people`` (S, K, 2) [m]: the
    true positions at steps 0..S-1 (NaN: not in the run then); else the first time [s] at which
    no position it can reach is still outside (0: already inside at the start). The robot
    moves up to ``speed`` [m/s] per axis, or with ``disk`` in any direction (a unicycle that
    could turn at once); it keeps ``obstacle_distance`` [m] (default: safety_distance) from
    obstacles and its ``radius`` inside the boundary."""
    poly = shapely.Polygon(boundary)
    x0, y0, x1, y1 = poly.bounds
    gx = x0 + cell * np.arange(int(np.ceil((x1 - x0) / cell)) + 1)
    gy = y0 + cell * np.arange(int(np.ceil((y1 - y0) / cell)) + 1)
    x, y = np.meshgrid(gx, gy, indexing="ij")
    room = shapely.contains_xy(poly.buffer(-radius), x, y)
    keep = safety_distance if obstacle_distance is None else obstacle_distance
    for o in obstacles:
        room &= ~shapely.contains_xy(shapely.Polygon(o).buffer(keep), x, y)
    k = max(1, int(round(speed * dt / cell)))
    reach = np.zeros_like(room)
    reach[int(np.argmin(np.abs(gx - start[0]))), int(np.argmin(np.abs(gy - start[1])))] = True
    w = int(np.ceil(safety_distance / cell))  # a person's disk fits in a (2w+1)^2 window
    for s, xy in enumerate(np.asarray(people, dtype=float)):
        if s:
            reach = _grown(reach, k, disk)
        reach &= room
        for px, py in xy[np.isfinite(xy).all(axis=1)]:
            i, j = int(round((px - x0) / cell)), int(round((py - y0) / cell))
            si = slice(max(i - w - 1, 0), max(i + w + 2, 0))
            sj = slice(max(j - w - 1, 0), max(j + w + 2, 0))
            near = (x[si, sj] - px) ** 2 + (y[si, sj] - py) ** 2 < safety_distance ** 2
            reach[si, sj] &= ~near
        if not reach.any():
            return s * dt
    return None


class CrowdPaths:
    """An observer of `run_inprocess` (`observe=`) that keeps the crowd's true positions at
    steps 0..N (`people`, (N + 1, K, 2) [m]), for a crowd whose members stay in the run."""

    def __init__(self):
        self._xy: list[np.ndarray] = []

    def __call__(self, st) -> None:
        if not self._xy:
            self._xy.append(st.crowd_xy.copy())
        self._xy.append(st.sim.crowd.xy.copy())

    @property
    def people(self) -> np.ndarray:
        return np.array(self._xy)


def every_robot_escapes(s, starts, people: np.ndarray, speed: float) -> bool:
    """Whether an ideal single integrator (``speed`` per axis) from each of ``starts`` [m]
    keeps outside the scenario's D_s of ``people`` over the whole run, each robot alone."""
    return all(escapable(p[:2], people, s.environment.boundary, s.environment.obstacles,
                         speed=speed, dt=s.dt, safety_distance=s.controller.safety_distance,
                         radius=s.robots.radius) is None for p in starts)


def _grown(reach: np.ndarray, k: int, disk: bool) -> np.ndarray:
    """``reach`` grown by one step's motion, k cells: a square (per axis) or a disk, worked
    out in the window around the reached cells only."""
    rows, cols = np.flatnonzero(reach.any(axis=1)), np.flatnonzero(reach.any(axis=0))
    si = slice(max(rows[0] - k, 0), rows[-1] + k + 1)
    sj = slice(max(cols[0] - k, 0), cols[-1] + k + 1)
    window = reach[si, sj]
    out = np.zeros_like(reach)
    if disk:  # within k of a reached cell (a distance transform)
        out[si, sj] = ndimage.distance_transform_edt(~window) <= k
    else:
        out[si, sj] = ndimage.maximum_filter(window, size=2 * k + 1, mode="constant", cval=0)
    return out


# -- the command line: every failure of recorded runs, judged from some time before it -------

LEADS = (0.5, 1.0, 2.0)  # [s] before a failure, the ideal robot starts where the robot was
AFTER = 2.0  # [s] after the failure's step, it must keep clear too (then the window ends)
UNAVOIDABLE_LEAD = 2.0  # [s] the lead of `free_but_unavoidable`


def _limits(s) -> tuple[float, bool]:
    """(speed [m/s], disk) of a run's robots at most: per axis for the integrators (the double
    integrator at its v_max), any direction for a unicycle at its largest |v|."""
    from hmpcc.contract.scenario.config import default_input_bounds

    lo, hi = (default_input_bounds(s.robots.dynamics) if s.robots.u_max is None
              else (s.robots.u_min, s.robots.u_max))
    if s.robots.dynamics == "unicycle":
        return max(abs(lo[0]), abs(hi[0])), True
    if s.robots.dynamics == "double_integrator":
        return float(s.robots.v_max), False
    return max(max(abs(v) for v in lo), max(abs(v) for v in hi)), False


@functools.lru_cache(maxsize=4)
def _run(run: Path) -> tuple:
    """A run folder's resolved scenario and its states (`_states`), read once."""
    from hmpcc.contract.scenario import load_scenario

    return (load_scenario(run / "scenario.toml"), *read_states(run / "states.csv"))


def read_states(path: Path) -> tuple[dict, dict]:
    """From states.csv: per step, {robot id: (x, y)} and {human id: (x, y)} [m]."""
    robots: dict = {}
    humans: dict = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            into = robots if row["kind"] == "robot" else humans
            into.setdefault(int(row["step"]), {})[int(row["id"])] = (float(row["x"]),
                                                                     float(row["y"]))
    return robots, humans


def failures(run: Path, intrusions: bool = False) -> list[dict]:
    """The run's robot-human contacts (summary.json) and, with ``intrusions``, its first
    entries inside D_s (states.csv): step, robot, human, kind, and the contact's by and
    present_for."""
    from hmpcc.model.tolerances import SAFETY_TOLERANCE
    from world.contacts import Entries, pair_distances

    summary = json.loads((run / "summary.json").read_text())
    out = [dict(c, kind="contact") for c in summary.get("contacts", [])]
    if intrusions:
        s, robots, humans = _run(run)
        inside = Entries(s.controller.safety_distance - SAFETY_TOLERANCE)
        for step in sorted(robots):
            here = humans.get(step, {})
            d = pair_distances(list(robots[step].values()), list(here.values()))
            out += [{"step": step, "robot": r, "human": h, "kind": "intrusion"}
                    for r, h in inside.update(list(robots[step]), list(here), d)]
    return sorted(out, key=lambda e: (e["step"], e["kind"], e["robot"], e["human"]))


def judge(run: Path, event: dict, leads=LEADS, after: float = AFTER) -> dict:
    """Per lead [s]: whether an ideal robot starting where ``event``'s robot was that long
    before (or when the event's person appeared, if later) could have kept outside the event's
    distance (contact: the radii's sum; intrusion: D_s) of every person from then until
    ``after`` [s] past the event (robots ignored)."""
    from hmpcc.model.regions import disk_xy

    s, robots, humans = _run(run)
    speed, disk = _limits(s)
    distance = (s.robots.radius + s.humans.radius if event["kind"] == "contact"
                else s.controller.safety_distance)
    walls = [list(o) for o in s.environment.obstacles] + [
        disk_xy(c.center, c.radius).tolist() for c in s.environment.circles]  # the world's disks
    last = max(robots)
    answers = {}
    # no robot can act on a person before it exists: the ideal one starts at the person's
    # first step at the earliest (foresight of the others' paths, even later ones, it has)
    arrived = min((k for k in humans if event["human"] in humans[k]), default=0)
    for lead in leads:
        first = max(0, arrived, event["step"] - int(round(lead / s.dt)))
        # a robot that joined later starts where it joined
        first = min((k for k in range(first, event["step"] + 1)
                     if event["robot"] in robots.get(k, {})), default=event["step"])
        end = min(last, event["step"] + int(round(after / s.dt)))
        ids = sorted({h for k in range(first, end + 1) for h in humans.get(k, {})})
        people = np.full((end - first + 1, len(ids), 2), np.nan)
        for k in range(first, end + 1):
            for n, h in enumerate(ids):
                if h in humans.get(k, {}):
                    people[k - first, n] = humans[k][h]
        lost = escapable(robots[first][event["robot"]], people, s.environment.boundary, walls,
                         speed=speed, dt=s.dt, safety_distance=distance,
                         radius=s.robots.radius, disk=disk, obstacle_distance=s.robots.radius)
        answers[lead] = lost is None
    return answers


def free_but_unavoidable(run: Path, lead: float = UNAVOIDABLE_LEAD) -> bool:
    """Whether every contact of the run is one that no ideal robot starting ``lead`` [s]
    before it (or when its person appeared) could have avoided; True for a run without
    contacts. Judged for people who do not react to robots only (walkers, replay)."""
    return not any(judge(run, e, (lead,))[lead] for e in failures(run))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path,
                    help="run folders, or folders holding them (every summary.json below)")
    ap.add_argument("--lead", type=float, nargs="+", default=list(LEADS),
                    help="seconds before each failure the ideal robot starts")
    ap.add_argument("--after", type=float, default=AFTER,
                    help="seconds after the failure it must keep clear too")
    ap.add_argument("--intrusions", action="store_true",
                    help="also every first entry inside D_s (contacts only by default)")
    a = ap.parse_args(argv)
    logging.disable(logging.WARNING)
    runs = sorted({p.parent for r in a.runs for p in
                   ([r / "summary.json"] if (r / "summary.json").exists()
                    else r.rglob("summary.json"))})
    if not runs:
        ap.error("no run folder (summary.json) under " + ", ".join(map(str, a.runs)))
    counts = {(kind, lead): [0, 0] for kind in ("contact", "intrusion") for lead in a.lead}
    # per kind: the runs with such a failure, and per lead those with one that was escapable
    failed = {kind: 0 for kind in ("contact", "intrusion")}
    avoidable = {(kind, lead): 0 for kind, lead in counts}
    skipped = 0
    for run in runs:
        seen: dict = {}
        try:
            events = [(e, judge(run, e, a.lead, a.after)) for e in failures(run, a.intrusions)]
        except (OSError, ValueError, KeyError) as err:  # a folder cut short, a bad file
            print(f"{run}: skipped, cannot read it ({err})", file=sys.stderr)
            skipped += 1
            continue
        for e, answers in events:
            extra = (f", by {e['by']}, person present for {e['present_for']:.1f} s"
                     if e["kind"] == "contact" else "")
            said = ", ".join(f"{lead:g} s before: {'escapable' if ok else 'lost'}"
                             for lead, ok in answers.items())
            print(f"{run}: step {e['step']} robot {e['robot']} {e['kind']} with person "
                  f"{e['human']}{extra}; {said}")
            for lead, ok in answers.items():
                counts[e["kind"], lead][0] += 1
                counts[e["kind"], lead][1] += ok
                seen[e["kind"], lead] = seen.get((e["kind"], lead), False) or ok
        for kind in failed:
            failed[kind] += any(k == kind for k, _ in seen)
        for key, ok in seen.items():
            avoidable[key] += ok
    n_runs = len(runs) - skipped
    print(f"{n_runs} runs" + (f" ({skipped} more skipped)" if skipped else ""))
    for (kind, lead), (n, ok) in counts.items():
        if n:
            print(f"{kind}s: {ok} of {n} escapable for an ideal robot starting {lead:g} s "
                  f"before; runs with one: {failed[kind]}, {avoidable[kind, lead]} with "
                  f"one so escapable ({n_runs - avoidable[kind, lead]} of {n_runs} free "
                  f"of {kind}s but for those no robot could have avoided)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
