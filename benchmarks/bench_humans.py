"""People the robots were not built for: HMPCC and the baseline on the same episodes, for every
human model x perception setting (docs/design.md §5, "Perception"; §7; summary.json `contacts`).

Populations (the humans of a cell):
- set C (the `crowd` scenario, 9 humans): `walkers` (the paper's), `social_force` (reactive);
- replay, tuning scenes: `hotel`, `zara1`, `zara2`, `univ` (the built-in scenes);
- replay, held out (tune nothing on them, report them apart): `biwi_eth`, `crowds_zara03`,
  `uni_examples`, `students001`, read from ``--tracks-dir DIR`` (user-supplied, not shipped),
  each on the built-in scene of its camera (eth, zara1, univ, univ).
An episode is a seed (robot starts, density, human motion); on a replay scene it is also a
window of the recording: episode i of n starts at i / n of the span from the scene's own
`humans.start` that leaves a whole run, so the episodes see different people (a window
nobody walks through moves to the nearest one somebody does).

Perception: `sensing.noise` in ``--noise`` [m] x `sensing.occlusion` in ``--occlusion`` (a scene
without obstacles runs occlusion off only: on would be the same runs, byte for byte).  Per
cell (population x noise x occlusion x controller) the table gives contact-free and
intrusion-free (no robot centre closer than D_s - 1 mm to a person) counts with Wilson 95 %
intervals, contacts split by who moved into whom (summary.json `contacts`: the robot moved toward
the person over the 0.5 s before, or the person walked into it), how many of them were
arrivals (a person in the run for less than `ARRIVAL`: a recorded track that begins beside a
robot) and the episodes contact-free but for arrivals (with ``--table … --oracle``, also but
for the contacts no robot could have avoided, `escape_oracle.free_but_unavoidable`: people who
do not react to robots only), the mean shares of robot-time
within 0.45 m and 1.2 m of a person, the closest approach (min / median over episodes), E (mean
final), and the controller step p50 / p99 [ms] (medians over episodes).  Every run is in-process
(the same closed loop as a lockstep run), in ``--jobs`` worker processes.

    python benchmarks/bench_humans.py --episodes 30 --populations walkers --noise 0 0.05 \\
        --out /tmp/humans-c                          # the key set C cells
    python benchmarks/bench_humans.py --episodes 5 --out /tmp/humans-all   # every cell, quick
    python benchmarks/bench_humans.py --populations zara1 --episodes 10 --set duration=20
    python benchmarks/bench_humans.py --tracks-dir ~/eth-ucy --populations biwi_eth students001
    python benchmarks/bench_humans.py --tick     # the world's sensing cost per tick on `hall`
    python benchmarks/bench_humans.py --table /tmp/humans-c /tmp/humans-all   # one table again

``--replicates K`` runs every episode through K draws of the sensor (`sensing.seed`, as
`bench_safety.py --replicates`): a cell then counts K x episodes runs, and its row in cells.json
also lists the contact-free count of each draw.

With ``--out DIR`` it writes DIR/cells.json (the table, machine-readable, with the command),
DIR/cells.csv, DIR/runs.csv (one row per run) and the run folders under DIR/runs/ (each
reproducible with `launch.py run DIR/runs/…/scenario.toml`).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import re
import shlex
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hmpcc.model.tolerances import SAFETY_TOLERANCE as TOLERANCE  # noqa: E402  [m] on D_s
from hmpcc_launch.batch.grid import replicate_settings  # noqa: E402
from hmpcc_launch.batch.tables import wilson  # noqa: E402


@dataclass(frozen=True, slots=True)
class Population:
    """The humans of a cell: a built-in scenario and the settings that pick its human model."""

    name: str
    scenario: str
    settings: tuple = ()
    humans: int | None = None  # humans.count (the walkers and social force; replay has none)
    tracks: str | None = None  # a held-out file name, read from --tracks-dir
    held_out: bool = False

    @property
    def replay(self) -> bool:
        return self.scenario != "crowd"


POPULATIONS = {p.name: p for p in (
    Population("walkers", "crowd", humans=9),
    Population("social_force", "crowd", (("humans.model", "social_force"),), humans=9),
    Population("hotel", "hotel"),
    Population("zara1", "zara1"),
    Population("zara2", "zara2"),
    Population("univ", "univ"),
    Population("biwi_eth", "eth", tracks="biwi_eth.txt", held_out=True),
    Population("crowds_zara03", "zara1", tracks="crowds_zara03.txt", held_out=True),
    Population("uni_examples", "univ", tracks="uni_examples.txt", held_out=True),
    Population("students001", "univ", tracks="students001.txt", held_out=True),
)}
TUNING = ("walkers", "social_force", "hotel", "zara1", "zara2", "univ")
HELD_OUT = ("biwi_eth", "crowds_zara03", "uni_examples", "students001")
WINDOW_GRID = 2001  # candidate episode starts tried when one's window is empty
ARRIVAL = 1.0  # [s] a contact with a person in the run for less than this is an arrival: a
#                recorded track that begins beside a robot, too late for any robot to react
#                (turning a unicycle aside takes about this long)


# -- the episodes ---------------------------------------------------------------------------


def _settings(pop: Population, tracks_dir: Path | None, extra: tuple) -> tuple:
    settings = pop.settings
    if pop.tracks is not None:
        if tracks_dir is None:
            raise SystemExit(f"{pop.name} is held out (not shipped): give --tracks-dir DIR "
                             f"with {pop.tracks}")
        path = (tracks_dir / pop.tracks).resolve()
        if not path.exists():
            raise SystemExit(f"{pop.name}: {path} does not exist (--tracks-dir)")
        settings += (("humans.tracks", str(path)), ("humans.start", 0.0))
    return settings + extra


def _recording(scenario) -> np.ndarray:
    """(K, 2) [s] each recorded track's first and last sample time of a replay scenario."""
    from hmpcc.contract.scenario.replay import replay_tracks

    tracks = replay_tracks(scenario.humans)  # a shipped (builtin:) file or a path
    return np.array([(t.start, t.end) for t in tracks], dtype=float)


def _peopled(starts: np.ndarray, window: float, spans: np.ndarray) -> np.ndarray:
    """(N,) bool: which windows [start, start + window] [s] have somebody recorded in them."""
    return ((spans[None, :, 0] < starts[:, None] + window)
            & (spans[None, :, 1] > starts[:, None])).any(axis=1)


def episodes(pop: Population, settings: tuple, n: int, first_seed: int,
             duration: float | None) -> list[tuple[int, tuple]]:
    """[(seed, settings)] of the n episodes; replay episodes spread their windows over the
    recording (the span that leaves a whole run), the others differ by seed only."""
    seeds = range(first_seed, first_seed + n)
    if not pop.replay:
        return [(seed, settings) for seed in seeds]
    from hmpcc.contract.scenario import load_scenario, with_overrides

    s = with_overrides(load_scenario(pop.scenario), duration=duration, settings=settings)
    first = s.humans.start  # the scene's own start (zara2's recording fills from 20 s on)
    spans = _recording(s)
    window = s.duration * s.humans.time_scale
    usable = max(0.0, spans[:, 1].max() - spans[:, 0].min() - first - window)
    starts = first + usable * np.arange(n) / n
    # a window nobody walks through is moved to the nearest one somebody does (recordings
    # have gaps: biwi_eth is empty for a while after 200 s)
    empty = ~_peopled(starts, window, spans)
    if empty.any():
        grid = np.linspace(first, first + usable, WINDOW_GRID)
        grid = grid[_peopled(grid, window, spans)]
        if len(grid):
            starts[empty] = grid[np.abs(grid[None, :] - starts[empty, None]).argmin(axis=1)]
    return [(seed, settings + (("humans.start", round(float(a), 3)),))
            for a, seed in zip(starts, seeds, strict=True)]


def _has_obstacles(scenario: str) -> bool:
    from hmpcc.contract.scenario import load_scenario

    env = load_scenario(scenario).environment
    return bool(env.obstacles or env.circles)


def prepare(run_dir: Path, pop: Population, seed: int, settings: tuple, controller: str,
            duration: float | None) -> None:
    """Write the resolved scenario of one run into its folder."""
    from hmpcc.contract.scenario import dump_scenario, load_scenario, with_overrides

    s = with_overrides(load_scenario(pop.scenario), seed=seed, humans=pop.humans,
                       controller=controller, duration=duration, settings=settings)
    run_dir.mkdir(parents=True, exist_ok=True)
    dump_scenario(s, run_dir / "scenario.toml")


# -- one run, one cell ----------------------------------------------------------------------


def run_record(run_dir: Path, cell: dict, seed: int, replicate: int = 0) -> dict:
    """What the table needs of one finished run (its summary.json and scenario)."""
    from hmpcc.contract.scenario import load_scenario

    s = load_scenario(run_dir / "scenario.toml")
    summary = json.loads((run_dir / "summary.json").read_text())
    d = summary["min_distances"]["robot_human"]
    closest = math.inf if d is None else d
    contacts = summary["contacts"]
    return {**cell, "seed": seed, "replicate": replicate,
            "start": s.humans.start if cell["replay"] else None,
            "closest": closest, "contacts": len(contacts),
            "by_robot": sum(c["by"] == "robot" for c in contacts),
            "by_human": sum(c["by"] == "human" for c in contacts),
            "arrivals": arrivals(contacts),
            "intrusion": closest < s.controller.safety_distance - TOLERANCE,
            "intimate": summary["proxemics"]["intimate"],
            "personal": summary["proxemics"]["personal"],
            "E": summary["final"]["E"], "p50": summary["solver"]["step_ms_p50"],
            "p99": summary["solver"]["step_ms_p99"], "wall_s": summary.get("wall_s"),
            "humans_seen": summary.get("humans"), "run_dir": str(run_dir)}


def arrivals(contacts: list[dict]) -> int:
    """How many of a run's contacts (summary.json `contacts`) came within ARRIVAL of the
    person's first step (none from a run recorded before contacts had `present_for`)."""
    return sum(c.get("present_for", math.inf) < ARRIVAL for c in contacts)


def cell_row(runs: list[dict]) -> dict:
    """One table row from the runs of a cell."""
    n = len(runs)
    free = sum(r["contacts"] == 0 for r in runs)
    free_but_arrivals = sum(r["contacts"] == r["arrivals"] for r in runs)
    clear = sum(r["contacts"] == 0 and not r["intrusion"] for r in runs)
    closest = [r["closest"] for r in runs]
    head = {k: runs[0][k] for k in ("population", "held_out", "noise", "occlusion",
                                    "controller")}
    draws = sorted({r.get("replicate", 0) for r in runs})
    per_draw = {} if len(draws) < 2 else {"contact_free_per_draw": [
        sum(r["contacts"] == 0 for r in runs if r["replicate"] == k) for k in draws]}
    return {**head, "episodes": n, **per_draw, "contact_free": free,
            "contact_free_ci": wilson(free, n), "intrusion_free": clear,
            "intrusion_free_ci": wilson(clear, n),
            "contacts": sum(r["contacts"] for r in runs),
            "contacts_by_robot": sum(r["by_robot"] for r in runs),
            "contacts_by_human": sum(r["by_human"] for r in runs),
            "contacts_arrivals": sum(r["arrivals"] for r in runs),
            "contact_free_but_arrivals": free_but_arrivals,
            "share_within_0.45": statistics.mean(r["intimate"] for r in runs),
            "share_within_1.2": statistics.mean(r["personal"] for r in runs),
            "closest_min": min(closest), "closest_median": statistics.median(closest),
            "E_mean": statistics.mean(r["E"] for r in runs),
            "step_ms_p50": statistics.median(r["p50"] for r in runs),
            "step_ms_p99": statistics.median(r["p99"] for r in runs)}


HEADER = ("| population | noise [m] | occlusion | controller | contact-free [95 % CI] | "
          "intrusion-free [95 % CI] | contacts by robot / human | of them arrivals | "
          "contact-free but for arrivals | contact-free but for the unavoidable | "
          "time within 0.45 / 1.2 m | closest min / median [m] | E | step p50 / p99 [ms] |")


def markdown(row: dict) -> str:
    lo1, hi1 = row["contact_free_ci"]
    lo2, hi2 = row["intrusion_free_ci"]
    n = row["episodes"]
    name = row["population"] + (" (held out)" if row["held_out"] else "")
    return (f"| {name} | {row['noise']:g} | {'on' if row['occlusion'] else 'off'} | "
            f"{row['controller']} | {row['contact_free']}/{n} [{lo1:.2f}, {hi1:.2f}] | "
            f"{row['intrusion_free']}/{n} [{lo2:.2f}, {hi2:.2f}] | "
            f"{row['contacts_by_robot']} / {row['contacts_by_human']} | "
            f"{_arrivals(row, 'contacts_arrivals')} | "
            f"{_arrivals(row, 'contact_free_but_arrivals', n)} | "
            f"{_arrivals(row, 'contact_free_but_unavoidable', n)} | "
            f"{100 * row['share_within_0.45']:.1f} % / {100 * row['share_within_1.2']:.1f} % | "
            f"{row['closest_min']:.3f} / {row['closest_median']:.3f} | {row['E_mean']:.3f} | "
            f"{row['step_ms_p50']:.2f} / {row['step_ms_p99']:.2f} |")


def _arrivals(row: dict, key: str, n: int | None = None) -> str:
    """A count of the arrival and oracle columns; "-" for a cell measured before contacts had
    `present_for`, or not judged by the oracle (`--table … --oracle`)."""
    if key not in row:
        return "-"
    return f"{row[key]}" if n is None else f"{row[key]}/{n}"


# -- the grid -------------------------------------------------------------------------------


def run_grid(a, extra: tuple, out: Path) -> tuple[list[dict], list[dict]]:
    """Prepare every run's folder, run them all, print each cell's row as it completes."""
    from hmpcc_launch.batch.engine import open_executor, run_tasks
    from hmpcc_launch.batch.runner import RunTask, run_task, write_files

    tracks_dir = Path(a.tracks_dir).expanduser() if a.tracks_dir else None
    cells, tasks, where = [], [], []
    for name in a.populations:
        pop = POPULATIONS[name]
        eps = episodes(pop, _settings(pop, tracks_dir, extra), a.episodes, a.first_seed,
                       a.duration)
        walls = _has_obstacles(pop.scenario)
        if not walls and "on" in a.occlusion:
            print(f"{name}: no obstacles, occlusion on is occlusion off (not run twice)",
                  file=sys.stderr)
        for noise in a.noise:
            for occlusion in [o for o in a.occlusion if walls or o == "off"]:
                sensing = (("sensing.noise", noise), ("sensing.occlusion", occlusion == "on"))
                for controller in a.controllers:
                    cell = {"population": name, "held_out": pop.held_out, "replay": pop.replay,
                            "noise": noise, "occlusion": occlusion == "on",
                            "controller": controller}
                    folder = f"{name}-n{noise:g}-{occlusion}-{controller}"
                    for (k, (seed, settings)), draw in itertools.product(
                            enumerate(eps), range(a.replicates)):
                        run_name = f"{k:03d}-seed{seed}" + (f"-draw{draw}" if draw else "")
                        run_dir = out / "runs" / folder / run_name
                        prepare(run_dir, pop, seed,
                                settings + sensing + replicate_settings(seed, draw),
                                controller, a.duration)
                        # on a cluster the scenario travels with the task, the files come back
                        text = (run_dir / "scenario.toml").read_text() if a.cluster else None
                        tasks.append(RunTask(str(run_dir), True, False, "", 0.0,
                                             scenario_text=text))
                        where.append((len(cells), seed, draw))
                    cells.append(cell)
    done: dict[int, list[dict]] = {}
    rows: list[dict | None] = [None] * len(cells)
    runs: list[dict] = []
    todo = {c: sum(w[0] == c for w in where) for c in range(len(cells))}
    shown = 0
    print(HEADER)
    print("|" + "---|" * (HEADER.count("|") - 1), flush=True)

    def on_done(i, outcome, _attempts):
        nonlocal shown
        c, seed, draw = where[i]
        outcome = write_files(Path(tasks[i].run_dir), outcome)
        if outcome.ok:
            done.setdefault(c, []).append(run_record(Path(tasks[i].run_dir), cells[c], seed,
                                                     draw))
        else:
            print(f"run failed: {tasks[i].run_dir}: {outcome.message}", file=sys.stderr)
        todo[c] -= 1
        while shown < len(cells) and todo[shown] == 0:  # print the cells in order
            if done.get(shown):
                cell_runs = sorted(done[shown], key=lambda r: (r["seed"], r["replicate"]))
                rows[shown] = cell_row(cell_runs)
                runs.extend(cell_runs)
                print(markdown(rows[shown]), flush=True)
            shown += 1

    with open_executor(a.jobs, a.cluster) as pool:  # local processes, or a Dask cluster
        run_tasks(tasks, run_task, pool, on_done=on_done)
    table = [r for r in rows if r is not None]
    return table, runs


def write_outputs(out: Path, table: list[dict], runs: list[dict], argv: list[str],
                  wall: float) -> None:
    command = "python benchmarks/bench_humans.py " + " ".join(shlex.quote(x) for x in argv)
    (out / "cells.json").write_text(json.dumps(
        {"command": command, "wall_s": wall, "cells": table}, indent=1) + "\n")
    for name, rows in (("cells.csv", table), ("runs.csv", runs)):
        if rows:
            with open(out / name, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(rows)


def unavoidable_counts(folder: Path) -> dict[tuple, int]:
    """Per cell (population, noise, occlusion, controller) of an --out folder: the episodes
    whose every contact no ideal robot could have avoided from 2 s before, or when the person
    appeared (`escape_oracle.free_but_unavoidable`; contact-free ones count), for people who
    do not react to robots (not `social_force`)."""
    import escape_oracle

    counts: dict[tuple, int] = {}
    with open(folder / "runs.csv", newline="") as f:
        for r in csv.DictReader(f):
            if r["population"] == "social_force":
                continue
            key = (r["population"], float(r["noise"]), r["occlusion"] == "True",
                   r["controller"])
            ok = r["contacts"] == "0" or escape_oracle.free_but_unavoidable(Path(r["run_dir"]))
            counts[key] = counts.get(key, 0) + ok
    return counts


def print_tables(folders: list[str], results: str | None = None, title: str = "",
                 measured: str | None = None, oracle: bool = False) -> None:
    """The markdown table of earlier runs of this benchmark, each with its command and time;
    with `results`, also the results document's table of that name (docs/results/); with
    `oracle`, the episodes contact-free but for the unavoidable (`unavoidable_counts`)."""
    print(HEADER)
    print("|" + "---|" * (HEADER.count("|") - 1))
    rows, notes = [], []
    for folder in folders:
        table = json.loads((Path(folder) / "cells.json").read_text())
        judged = unavoidable_counts(Path(folder)) if oracle else {}
        for row in table["cells"]:
            key = (row["population"], float(row["noise"]), bool(row["occlusion"]),
                   row["controller"])
            if key in judged:
                row["contact_free_but_unavoidable"] = judged[key]
            print(markdown(row))
            rows.append([c.strip() for c in markdown(row).strip("|").split("|")])
        runs = sum(row["episodes"] for row in table["cells"])
        notes.append(f"- `{_portable(table['command'])}`: {runs} runs in "
                     f"{table['wall_s'] / 60:.0f} min")
    print("\n" + "\n".join(notes))
    if results:
        from hmpcc_launch import results_io

        columns = [c.strip() for c in HEADER.strip("|").split("|")]
        results_io.write_table(
            results, "python benchmarks/bench_humans.py --table DIR... --results " + results,
            results_io.MACHINE, columns, rows, ["The runs, one command each:\n\n"
                                                + "\n".join(notes)],
            title=title or "People the robots were not built for", section="safety",
            order=1, **({"measured": measured} if measured else {}))


def _portable(command: str) -> str:
    """A command as a reader runs it: output folders under runs/, the ETH/UCY folder as DIR."""
    command = re.sub(r"--out \S*/([^/\s]+)", r"--out runs/\1", command)
    return re.sub(r"--tracks-dir \S+", "--tracks-dir DIR", command)


# -- the sensing tick -----------------------------------------------------------------------


def tick(scenario: str, steps: int) -> None:
    """The world's `sense_all` per tick on a team at scale, with each perception setting: CPU
    time of this process (a shared machine's other load does not count), and wall time."""
    from dataclasses import replace

    from hmpcc.contract.scenario import SensingConfig, load_scenario, resolve
    from world.perception import Perception
    from world.sim import Simulation

    base = resolve(load_scenario(scenario))
    print(f"{scenario}: {base.robots.count} robots, {base.humans.count} humans, {steps} ticks")
    print("| sensing | CPU per tick: mean / p50 [ms] | wall per tick: p50 / max [ms] |\n"
          "|---|---|---|")
    for label, cfg in (("perfect (the plain path)", SensingConfig()),
                       ("noise 0.05", SensingConfig(noise=0.05)),
                       ("miss_rate 0.1", SensingConfig(miss_rate=0.1)),
                       ("occlusion", SensingConfig(occlusion=True)),
                       ("noise 0.05 + occlusion + miss 0.1",
                        SensingConfig(noise=0.05, occlusion=True, miss_rate=0.1))):
        sim = Simulation(replace(base, sensing=cfg))
        assert (sim.perception is None) == (not Perception(cfg, sim.env, 0).active)
        for rid in range(base.robots.count):
            sim.add_robot(rid, sim.slot_state(rid))
        cpu, wall = [], []
        for _ in range(steps):
            c0, t0 = time.process_time(), time.perf_counter()
            sim.sense_all()
            cpu.append(1e3 * (time.process_time() - c0))
            wall.append(1e3 * (time.perf_counter() - t0))
            sim.advance({})  # the humans walk on; the robots stand
        print(f"| {label} | {np.mean(cpu):.2f} / {np.median(cpu):.2f} | "
              f"{np.median(wall):.2f} / {np.max(wall):.2f} |", flush=True)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--populations", nargs="+", choices=list(POPULATIONS),
                    help=f"default: {' '.join(TUNING)} (and the held-out ones with "
                         "--tracks-dir)")
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.05, 0.10],
                    help="sensing.noise values [m]")
    ap.add_argument("--occlusion", nargs="+", choices=["off", "on"], default=["off", "on"])
    ap.add_argument("--controllers", nargs="+", default=["hmpcc", "baseline"])
    ap.add_argument("--episodes", type=int, default=30, help="episodes per cell")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--replicates", type=int, default=1, metavar="K",
                    help="each episode through K draws of the sensor (default 1)")
    ap.add_argument("--duration", type=float, help="[s] per run (default: the scenario's)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--cluster", metavar="tcp://HOST:PORT", default=None,
                    help="run on this Dask scheduler instead (docs/sweeps.md)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scenario field for every run, as `launch.py run --set`")
    ap.add_argument("--tracks-dir", help="folder of the held-out track files (not shipped)")
    ap.add_argument("--out", help="folder for cells.json, cells.csv, runs.csv, runs/")
    ap.add_argument("--tick", action="store_true",
                    help="measure the world's sensing cost per tick instead (--scenario)")
    ap.add_argument("--scenario", default="hall", help="the --tick scenario (default hall)")
    ap.add_argument("--steps", type=int, default=100, help="the --tick ticks")
    ap.add_argument("--table", nargs="+", metavar="DIR",
                    help="print the table of earlier --out folders (their cells.json) instead")
    ap.add_argument("--results", metavar="NAME", default=None,
                    help="with --table: also write docs/results/NAME.json (make results)")
    ap.add_argument("--results-title", default="", help="its title")
    ap.add_argument("--results-measured", default=None,
                    help="the state of the code the runs measured, in words")
    ap.add_argument("--oracle", action="store_true",
                    help="with --table: also judge every contact with the escape oracle "
                         "(benchmarks/escape_oracle.py): contact-free but for the unavoidable")
    a = ap.parse_args(argv)
    if a.tick:
        tick(a.scenario, a.steps)
        return 0
    if a.table:
        print_tables(a.table, a.results, a.results_title, a.results_measured, a.oracle)
        return 0
    if a.populations is None:
        a.populations = list(TUNING) + (list(HELD_OUT) if a.tracks_dir else [])
    from hmpcc.contract.scenario import parse_setting

    extra = tuple(parse_setting(x) for x in a.set)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(a.out) if a.out else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        table, runs = run_grid(a, extra, out)
        wall = time.perf_counter() - t0
        if a.out:
            write_outputs(out, table, runs, argv, wall)
    print(f"{len(runs)} runs in {wall:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
