"""`launch.py experiment` and `launch.py plot`: the paper's experiment sets (DESIGN §9, issue 4).

An experiment is a list of runs, each a normal run folder (``DIR/<set>/<config>/<controller>/
seedNN/``) with its resolved ``scenario.toml``, so that any one of them can be re-run alone with
the command recorded beside it (``experiment.json``, and ``DIR/runs.csv`` for all of them).
The runs go through a small scheduler (`run_tasks`): ``--jobs`` at a time, each a
``launch.py run`` subprocess on the distributed runtime (its own run id and port) or, with
``--inprocess``, the in-process loop in a worker process; a failed run is reported and retried
once, and a run that fails twice is recorded as failed, never counted.  Then `collect` reads the
run folders back, `aggregate` makes one row per (set, configuration, controller), and
`write_results` writes ``results.csv`` and ``results.md``; the figures come from
`hmpcc_launch.plots` (`plots.paper`).

Seeds 0..N-1: a seed fixes the density and the starts (drawn streams of the scenario), and the
controllers of one configuration share them — a paired comparison.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hmpcc.contract.scenario import Scenario, dump_scenario, load_scenario, with_overrides
from hmpcc.progress import Progress
from hmpcc_launch.children import ROOT, child_env, experiment_argv, run_argv

log = logging.getLogger("hmpcc.experiment")

ATTEMPTS = 2  # a failed run is retried once


@dataclass(frozen=True, slots=True)
class ExperimentSet:
    """One of the paper's experiment sets (DESIGN §9)."""

    name: str  # convex | maze | crowd: the CLI name and the folder
    paper: str  # A | B | C
    scenario: str  # built-in scenario
    dynamics: str
    robots: tuple[int, ...]  # robot counts
    humans: tuple[int, ...]  # human counts
    duration: float  # [s]
    controllers: tuple[str, ...]  # labels of CONTROLLERS
    alpha: float | None = None  # chance-constraint risk level, if the set fixes it


SETS: dict[str, ExperimentSet] = {
    "convex": ExperimentSet(
        "convex", "A", "convex", "double_integrator", (6,), (0,), 10.0, ("hmpcc", "baseline")
    ),
    "maze": ExperimentSet(
        "maze", "B", "maze", "single_integrator", (4, 6, 8, 10), (0,), 15.0, ("hmpcc", "baseline")
    ),
    "crowd": ExperimentSet(
        "crowd",
        "C",
        "crowd",
        "unicycle",
        (6,),
        (3, 6, 9),
        15.0,
        ("hmpcc", "baseline", "hmpcc-static"),
        alpha=0.1,
    ),
}
EXPERIMENTS = (*SETS, "all")

# controller label -> (controller.kind, other controller fields)
CONTROLLERS: dict[str, tuple[str, dict]] = {
    "hmpcc": ("hmpcc", {}),
    "baseline": ("baseline", {}),
    "hmpcc-static": ("hmpcc", {"predictor": "static"}),  # the ablation: no human prediction
}

# The run whose plans are recorded for the Fig. 5 snapshots: (set, humans, controller, seed).
SNAPSHOT_RUN = ("crowd", 3, "hmpcc", 0)

# Paper Table I (set C, DESIGN §9) by human count: E, H of HMPCC; success of baseline, HMPCC.
PAPER_TABLE_I = {
    3: {"E": 0.952, "H": -1.110, "baseline": 0.6, "hmpcc": 1.0},
    6: {"E": 0.942, "H": -1.613, "baseline": 0.2, "hmpcc": 1.0},
    9: {"E": 0.875, "H": -1.993, "baseline": 0.4, "hmpcc": 0.8},
}
# The authors' own code run here on set C (DESIGN §9): HMPCC E and episodes; baseline E and
# collision-free episodes out of 10 (their flag: closer than D_s to a human or obstacle).
AUTHORS_CODE = {
    3: {"E": 0.958, "episodes": 5, "baseline_E": 0.889, "baseline_ok": 3},
    6: {"E": 0.930, "episodes": 4, "baseline_E": 0.856, "baseline_ok": 2},
    9: {"E": 0.718, "episodes": 4, "baseline_E": 0.835, "baseline_ok": 3},
}

RESULT_COLUMNS = (
    "set",
    "paper_set",
    "config",
    "controller",
    "dynamics",
    "robots",
    "humans",
    "duration",
    "runs",
    "failed",
    "success_rate",
    "safe_rate",
    "E_mean",
    "E_std",
    "H_mean",
    "H_std",
    "Hr_mean",
    "Hr_std",
    "min_robot_human_mean",
    "min_robot_human_min",
    "min_robot_obstacle_mean",
    "min_robot_obstacle_min",
    "min_robot_robot_mean",
    "min_robot_robot_min",
    "fallbacks_mean",
    "fallbacks_total",
    "missed_commands",
    "step_ms_p50",
    "step_ms_p99",
    "wall_s_mean",
)
_DISTANCES = ("robot_human", "robot_obstacle", "robot_robot")


# -- planning --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One run of an experiment; `path` is its folder relative to the experiment folder."""

    set: str
    config: str  # n<robots> (sets A, B) or h<humans> (set C)
    controller: str  # a label of CONTROLLERS
    robots: int
    humans: int
    seed: int
    duration: float  # [s]
    record_plans: bool = False

    @property
    def path(self) -> Path:
        return Path(self.set, self.config, self.controller, f"seed{self.seed:02d}")


def plan_runs(
    name: str, runs: int, *, robots: Sequence[int] | None = None, duration: float | None = None
) -> list[RunSpec]:
    """The runs of experiment `name` (a set name or "all"): seeds 0..runs-1 per configuration.

    `robots` replaces the sets' robot counts and `duration` [s] their durations.  Raises
    ValueError for an unknown name, `runs` < 1, or bad counts/durations.
    """
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}: choose one of {', '.join(EXPERIMENTS)}")
    if runs < 1:
        raise ValueError(f"--runs must be at least 1, got {runs}")
    if robots is not None and (not robots or min(robots) < 1):
        raise ValueError(f"--robots must be positive counts, got {list(robots)}")
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"--duration must be a positive number of seconds, got {duration}")
    out = []
    for es in SETS.values() if name == "all" else [SETS[name]]:
        counts = tuple(robots) if robots is not None else es.robots
        for n in counts:
            for h in es.humans:
                config = f"h{h}" if len(es.humans) > 1 else f"n{n}"
                for ctrl in es.controllers:
                    for seed in range(runs):
                        plans = (es.name, h, ctrl, seed) == SNAPSHOT_RUN
                        out.append(
                            RunSpec(
                                es.name,
                                config,
                                ctrl,
                                n,
                                h,
                                seed,
                                duration if duration is not None else es.duration,
                                record_plans=plans,
                            )
                        )
    return out


def make_scenario(spec: RunSpec) -> Scenario:
    """The resolved scenario of a run: the set's built-in scenario with the run's overrides.

    The density and the starts come from the seed alone, so every controller of a configuration
    sees the same map and the same starts.
    """
    es = SETS[spec.set]
    kind, extra = CONTROLLERS[spec.controller]
    s = with_overrides(
        load_scenario(es.scenario),
        seed=spec.seed,
        robots=spec.robots,
        humans=spec.humans,
        duration=spec.duration,
        controller=kind,
        dynamics=es.dynamics,
    )
    if es.alpha is not None:
        extra = {"alpha": es.alpha, **extra}
    if extra:
        s = replace(s, controller=replace(s.controller, **extra))
    return s


def rerun_command(run_dir: Path, inprocess: bool, record_plans: bool) -> list[str]:
    """The command that re-runs one run folder alone (the same scenario, the same outputs)."""
    return run_argv(run_dir / "scenario.toml", run_dir, inprocess=inprocess,
                    record_plans=record_plans, recorded=True)


# -- running ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RunTask:
    """What a worker needs to run one prepared folder (scenario.toml written)."""

    run_dir: str
    inprocess: bool
    record_plans: bool
    run_id: str  # Zenoh key space of a distributed run
    timeout: float  # [s] a distributed run is stopped after this


@dataclass(frozen=True, slots=True)
class RunOutcome:
    ok: bool
    code: int  # the exit code (0 ok; -1: an exception in the worker)
    message: str  # the last lines of the run's stderr, or the exception
    wall_s: float  # [s] as seen by the scheduler, process start-up included


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tail(text: str, lines: int = 3) -> str:
    return " | ".join(line.strip() for line in text.strip().splitlines()[-lines:])


def run_task(task: RunTask) -> RunOutcome:
    """Run one prepared folder; never raises (a failure is an outcome)."""
    t0 = time.perf_counter()
    run_dir = Path(task.run_dir)
    summary = run_dir / "summary.json"
    try:
        if summary.exists():
            summary.unlink()  # a stale summary must not pass for this attempt's
        if task.inprocess:
            from hmpcc_launch.inprocess import run_inprocess

            run_inprocess(
                load_scenario(run_dir / "scenario.toml"),
                run_dir,
                record_plans=task.record_plans,
                progress=False,
            )
            code, message = 0, ""
        else:
            code, message = _run_distributed(task)
    except Exception as e:  # noqa: BLE001 - a worker reports, the scheduler decides
        code, message = -1, f"{type(e).__name__}: {e}"
    ok = code == 0 and summary.exists()
    if code == 0 and not ok:
        message = "exit 0 but no summary.json"
    return RunOutcome(ok, code, message, time.perf_counter() - t0)


def _run_distributed(task: RunTask) -> tuple[int, str]:
    run_dir = Path(task.run_dir)
    cmd = run_argv(run_dir / "scenario.toml", run_dir, run_id=task.run_id,
                   listen=f"tcp/127.0.0.1:{_free_port()}", quiet=True, json=True,
                   record_plans=task.record_plans)
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        _, err = proc.communicate(timeout=task.timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # launch.py stops its world and robots on SIGINT
        try:
            _, err = proc.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        return -2, f"timed out after {task.timeout:.0f} s; {_tail(err)}"
    return proc.returncode, _tail(err)


def run_tasks(
    tasks: Sequence,
    worker: Callable,
    executor: Executor,
    *,
    attempts: int = ATTEMPTS,
    on_done: Callable | None = None,
    on_retry: Callable | None = None,
) -> list[tuple[RunOutcome, int]]:
    """Run every task through `executor`, retrying a failed one up to `attempts` times in all.

    worker(task) -> RunOutcome.  `on_done(index, outcome, attempts_used)` is called once per
    task when it is final, `on_retry(index, outcome)` before a retry.  Returns
    [(final outcome, attempts used)] in the order of `tasks`.
    """
    results: list[tuple[RunOutcome, int] | None] = [None] * len(tasks)
    used = [0] * len(tasks)
    pending: dict[Future, int] = {}

    def submit(i):
        used[i] += 1
        pending[executor.submit(worker, tasks[i])] = i

    for i in range(len(tasks)):
        submit(i)
    try:
        while pending:
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for fut in done:
                i = pending.pop(fut)
                try:
                    outcome = fut.result()
                except Exception as e:  # noqa: BLE001 - e.g. a worker process that died
                    outcome = RunOutcome(False, -1, f"{type(e).__name__}: {e}", 0.0)
                if not outcome.ok and used[i] < attempts:
                    if on_retry is not None:
                        on_retry(i, outcome)
                    submit(i)
                    continue
                results[i] = (outcome, used[i])
                if on_done is not None:
                    on_done(i, outcome, used[i])
    except BaseException:  # Ctrl-C: start nothing more (the runs in flight get SIGINT too)
        for fut in pending:
            fut.cancel()
        raise
    return results  # type: ignore[return-value]


def _executor(inprocess: bool, jobs: int) -> Executor:
    if inprocess:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # spawn: a clean interpreter per worker (no forked threads); it imports once
        return ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))
    from concurrent.futures import ThreadPoolExecutor

    return ThreadPoolExecutor(jobs)  # each thread waits on its own `launch.py run` subprocess


@dataclass(slots=True)
class SetTiming:
    name: str
    runs: int = 0
    failed: int = 0
    wall_s: float = 0.0  # [s]
    run_wall: list[float] = field(default_factory=list)


def prepare_run(root: Path, spec: RunSpec, inprocess: bool, resume: bool) -> bool:
    """Write the run folder's scenario.toml and experiment.json; False if it is already done
    (with `resume`: a finished run of the same resolved scenario)."""
    run_dir = root / spec.path
    meta_file = run_dir / "experiment.json"
    scenario = make_scenario(spec)
    if resume and meta_file.exists() and (run_dir / "summary.json").exists():
        done = json.loads(meta_file.read_text()).get("status") == "ok"
        if done and load_scenario(run_dir / "scenario.toml") == scenario:
            return False  # finished, with the very scenario this experiment asks for
    run_dir.mkdir(parents=True, exist_ok=True)
    dump_scenario(scenario, run_dir / "scenario.toml")
    _write_meta(run_dir, spec, inprocess, "pending", 0, None, None)
    return True


def _write_meta(
    run_dir: Path,
    spec: RunSpec,
    inprocess: bool,
    status: str,
    attempts: int,
    outcome: RunOutcome | None,
    run_id: str | None,
) -> None:
    meta = {
        "set": spec.set,
        "paper_set": SETS[spec.set].paper,
        "config": spec.config,
        "controller": spec.controller,
        "robots": spec.robots,
        "humans": spec.humans,
        "seed": spec.seed,
        "duration": spec.duration,
        "record_plans": spec.record_plans,
        "mode": "inprocess" if inprocess else "distributed",
        "status": status,
        "attempts": attempts,
        "run_id": run_id,
        "exit_code": None if outcome is None else outcome.code,
        "message": None if outcome is None else outcome.message,
        "wall_s": None if outcome is None else outcome.wall_s,
        "command": " ".join(rerun_command(run_dir, inprocess, spec.record_plans)),
    }
    (run_dir / "experiment.json").write_text(json.dumps(meta, indent=2) + "\n")


def run_set(
    root: Path,
    specs: list[RunSpec],
    *,
    inprocess: bool,
    jobs: int,
    resume: bool,
    progress: bool,
    label: str,
) -> SetTiming:
    """Prepare and run the runs of one set; record every outcome in its experiment.json."""
    timing = SetTiming(label, runs=len(specs))
    t0 = time.perf_counter()
    todo = [s for s in specs if prepare_run(root, s, inprocess, resume)]
    stamp = f"{os.getpid()}-{int(time.time())}"
    tasks = [
        RunTask(
            str(root / s.path),
            inprocess,
            s.record_plans,
            f"exp-{stamp}-{s.set}-{s.config}-{s.controller}-{s.seed}",
            timeout=max(300.0, 60.0 * s.duration),
        )
        for s in todo
    ]
    skipped = len(specs) - len(todo)
    if skipped:
        log.warning("%s: %d runs already done (--resume), %d to run", label, skipped, len(todo))
    bar = Progress(len(specs), enabled=progress, label=f"{label}: runs")
    done = skipped

    def on_retry(i, outcome):
        log.warning(
            "run %s failed (exit %d: %s); retrying once",
            todo[i].path,
            outcome.code,
            outcome.message,
        )

    def on_done(i, outcome, used):
        nonlocal done
        done += 1
        status = "ok" if outcome.ok else "failed"
        _write_meta(
            root / todo[i].path,
            todo[i],
            inprocess,
            status,
            used,
            outcome,
            tasks[i].run_id if not inprocess else None,
        )
        if outcome.ok:
            timing.run_wall.append(outcome.wall_s)
        else:
            timing.failed += 1
            log.error(
                "run %s FAILED twice (exit %d: %s); not counted",
                todo[i].path,
                outcome.code,
                outcome.message,
            )
        bar.update(done, f"failed {timing.failed}" if timing.failed else "")

    bar.update(done)
    if tasks:
        with _executor(inprocess, max(1, min(jobs, len(tasks)))) as ex:
            run_tasks(tasks, run_task, ex, on_done=on_done, on_retry=on_retry)
    bar.close()
    timing.wall_s = time.perf_counter() - t0
    return timing


# -- results ---------------------------------------------------------------------------------


def collect(root: Path) -> tuple[list[dict], list[dict]]:
    """Read the run folders under `root`: (finished runs, failed runs).

    A finished run is a folder with experiment.json of status "ok" and summary.json; its
    record is the experiment.json fields plus "dir" and "summary".
    """
    ok, failed = [], []
    for meta_file in sorted(Path(root).rglob("experiment.json")):
        meta = json.loads(meta_file.read_text())
        meta["dir"] = meta_file.parent
        summary = meta_file.parent / "summary.json"
        if meta.get("status") == "ok" and summary.exists():
            meta["summary"] = json.loads(summary.read_text())
            ok.append(meta)
        elif meta.get("status") != "pending":
            failed.append(meta)
    return ok, failed


def _std(x: np.ndarray) -> float:
    """Sample standard deviation (ddof = 1); 0 for a single value."""
    return float(np.std(x, ddof=1)) if len(x) > 1 else 0.0


def _finite_mean(values) -> float | None:
    x = np.array([v for v in values if v is not None], float)
    return float(x.mean()) if len(x) else None


def _group_key(rec: dict) -> tuple:
    es = SETS[rec["set"]]
    return (
        list(SETS).index(rec["set"]),
        rec["robots"],
        rec["humans"],
        es.controllers.index(rec["controller"])
        if rec["controller"] in es.controllers
        else len(es.controllers),
    )


def aggregate(records: list[dict], failed: Sequence[dict] = ()) -> list[dict]:
    """One row per (set, config, controller) with RESULT_COLUMNS, in the paper's order.

    E and H are the final values of each run (mean and sample std over runs); the minimum
    distances are each run's minimum, averaged (``_mean``) and the lowest (``_min``);
    step_ms_p50 is the median of the runs' medians and step_ms_p99 the largest of their p99.
    """
    groups: dict[tuple, list[dict]] = {}
    for rec in records:
        groups.setdefault((rec["set"], rec["config"], rec["controller"]), []).append(rec)
    n_failed: dict[tuple, int] = {}
    for rec in failed:
        k = (rec["set"], rec["config"], rec["controller"])
        n_failed[k] = n_failed.get(k, 0) + 1
    rows = []
    for key in sorted(groups, key=lambda k: _group_key(groups[k][0])):
        recs = groups[key]
        sums = [r["summary"] for r in recs]
        E = np.array([s["final"]["E"] for s in sums], float)
        H = np.array([s["final"]["H"] for s in sums], float)
        Hr = np.array([s["final"].get("Hr", math.nan) for s in sums], float)
        first = recs[0]
        row = {
            "set": key[0],
            "paper_set": SETS[key[0]].paper,
            "config": key[1],
            "controller": key[2],
            "dynamics": first["summary"].get("dynamics", ""),
            "robots": first["robots"],
            "humans": first["humans"],
            "duration": first["duration"],
            "runs": len(recs),
            "failed": n_failed.get(key, 0),
            "success_rate": float(np.mean([bool(s["success"]) for s in sums])),
            "safe_rate": float(np.mean([bool(s["safe"]) for s in sums])),
            "E_mean": float(E.mean()),
            "E_std": _std(E),
            "H_mean": float(H.mean()),
            "H_std": _std(H),
            "Hr_mean": float(np.mean(Hr)),
            "Hr_std": _std(Hr),
        }
        for d in _DISTANCES:
            vals = [s["min_distances"].get(d) for s in sums]
            row[f"min_{d}_mean"] = _finite_mean(vals)
            finite = [v for v in vals if v is not None]
            row[f"min_{d}_min"] = min(finite) if finite else None
        fb = np.array([s["solver"]["fallbacks"] for s in sums], float)
        row["fallbacks_mean"] = float(fb.mean())
        row["fallbacks_total"] = int(fb.sum())
        row["missed_commands"] = int(sum(s["solver"].get("missed_commands", 0) for s in sums))
        row["step_ms_p50"] = float(np.median([s["solver"]["step_ms_p50"] for s in sums]))
        row["step_ms_p99"] = float(max(s["solver"]["step_ms_p99"] for s in sums))
        row["wall_s_mean"] = _finite_mean(r.get("wall_s") for r in recs)
        rows.append(row)
    for key, count in n_failed.items():  # configurations where every run failed
        if key not in groups:
            rows.append(
                {c: None for c in RESULT_COLUMNS}
                | {
                    "set": key[0],
                    "paper_set": SETS[key[0]].paper,
                    "config": key[1],
                    "controller": key[2],
                    "runs": 0,
                    "failed": count,
                }
            )
    return rows


def _csv_value(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return repr(v) if isinstance(v, float) else str(v)


def _f(v, digits=3) -> str:
    return (
        "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"
    )


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"


def _pm(mean, std, digits=3) -> str:
    return "-" if mean is None else f"{mean:.{digits}f} ± {std:.{digits}f}"


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def table_one(rows: list[dict]) -> list[str]:
    """Markdown lines: the paper's Table I (set C) with our values beside the paper's."""
    by = {(r["humans"], r["controller"]): r for r in rows if r["set"] == "crowd"}
    humans = sorted({h for h, _ in by})
    out = []
    for h in humans:
        p = PAPER_TABLE_I.get(h)
        hm, bl, st = by.get((h, "hmpcc")), by.get((h, "baseline")), by.get((h, "hmpcc-static"))

        def ours(r, key):
            return "-" if r is None or r.get(key) is None else f"{r[key]:.3f}"

        def rate(r):
            if r is None or not r.get("runs"):
                return "-"
            return f"{_pct(r['success_rate'])} (safe {_pct(r['safe_rate'])}, n={r['runs']})"

        out.append(
            [
                str(h),
                _f(p["E"]) if p else "-",
                ours(hm, "E_mean"),
                _f(p["H"]) if p else "-",
                ours(hm, "H_mean"),
                _pct(p["baseline"]) if p else "-",
                rate(bl),
                _pct(p["hmpcc"]) if p else "-",
                rate(hm),
                rate(st),
                ours(st, "E_mean"),
                ours(bl, "E_mean"),
            ]
        )
    header = [
        "N_h",
        "E HMPCC paper",
        "E HMPCC ours",
        "H HMPCC paper",
        "H HMPCC ours",
        "success baseline paper",
        "success baseline ours",
        "success HMPCC paper",
        "success HMPCC ours",
        "success HMPCC-static ours",
        "E HMPCC-static ours",
        "E baseline ours",
    ]
    lines = _md_table(header, out)
    ref = "; ".join(
        f"{h} humans: HMPCC E {a['E']:.3f} ({a['episodes']} episodes), baseline E "
        f"{a['baseline_E']:.3f}, collision-free {a['baseline_ok']}/10"
        for h, a in AUTHORS_CODE.items()
    )
    lines += [
        "",
        f"Reference, the authors' own code run here (DESIGN §9; their collision flag is "
        f"a D_s intrusion, i.e. our *safe*): {ref}. HMPCC never touched a human there.",
    ]
    return lines


def write_results(
    root: Path,
    rows: list[dict],
    timings: Sequence[SetTiming],
    *,
    command: str,
    mode: str,
    failed: Sequence[dict] = (),
    figures: Sequence[Path] = (),
) -> tuple[Path, Path]:
    """Write results.csv and results.md under `root`; returns their paths."""
    csv_path, md_path = root / "results.csv", root / "results.md"
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(RESULT_COLUMNS)
        for r in rows:
            w.writerow([_csv_value(r.get(c)) for c in RESULT_COLUMNS])
    md = [
        "# HMPCC experiments",
        "",
        f"`{command}` — {mode} runtime. E and H are the final values of each run, "
        "mean ± sample std over runs. *success*: no contact with an obstacle, a human or "
        "a robot and never outside the boundary; *safe*: success and never closer than "
        "D_s − 1 mm to a human or an obstacle (DESIGN §7). Minimum distances [m]: mean over "
        "runs of each run's minimum (lowest in brackets). Controller step [ms]: median of the "
        "runs' medians, largest p99.",
        "",
    ]
    header = [
        "set",
        "controller",
        "robots",
        "humans",
        "runs",
        "failed",
        "success",
        "safe",
        "E",
        "H",
        "min d robot-human",
        "min d robot-obstacle",
        "min d robot-robot",
        "fallbacks/run",
        "step ms p50",
        "step ms p99",
        "wall s/run",
    ]

    def dist(r, d):
        m = r.get(f"min_{d}_mean")
        return "-" if m is None else f"{m:.3f} ({r[f'min_{d}_min']:.3f})"

    for name, es in SETS.items():
        set_rows = [r for r in rows if r["set"] == name]
        if not set_rows:
            continue
        md += [f"## Set {es.paper} — {name} ({es.dynamics}, {set_rows[0]['duration']} s)", ""]
        md += _md_table(
            header,
            [
                [
                    f"{es.paper} {r['config']}",
                    r["controller"],
                    str(r["robots"]),
                    str(r["humans"]),
                    str(r["runs"]),
                    str(r["failed"]),
                    _pct(r["success_rate"]),
                    _pct(r["safe_rate"]),
                    _pm(r["E_mean"], r["E_std"]),
                    _pm(r["H_mean"], r["H_std"]),
                    dist(r, "robot_human"),
                    dist(r, "robot_obstacle"),
                    dist(r, "robot_robot"),
                    _f(r["fallbacks_mean"], 1),
                    _f(r["step_ms_p50"], 2),
                    _f(r["step_ms_p99"], 1),
                    _f(r["wall_s_mean"], 1),
                ]
                if r["runs"]
                else [
                    f"{es.paper} {r['config']}",
                    r["controller"],
                    str(r["robots"]),
                    str(r["humans"]),
                    "0",
                    str(r["failed"]),
                ]
                + ["-"] * 11
                for r in set_rows
            ],
        )
        md.append("")
        if name == "crowd":
            md += ["### Table I of the paper, beside ours", ""] + table_one(rows) + [""]
    md += ["## Wall time", ""]
    md += _md_table(
        ["set", "runs", "failed", "wall [s]", "wall [min]", "per run [s]"],
        [
            [
                t.name,
                str(t.runs),
                str(t.failed),
                f"{t.wall_s:.1f}",
                f"{t.wall_s / 60:.1f}",
                _f(float(np.mean(t.run_wall)) if t.run_wall else None, 1),
            ]
            for t in timings
        ],
    )
    if failed:
        md += ["", "## Failed runs (retried once, not counted)", ""]
        md += [
            f"- `{f['dir']}`: exit {f.get('exit_code')}: {f.get('message')} — re-run: "
            f"`{f.get('command')}`"
            for f in failed
        ]
    if figures:
        md += ["", "## Figures", ""] + [f"- `{p.relative_to(root)}`" for p in figures]
    md += [
        "",
        "Every run folder holds `scenario.toml` (resolved) and `experiment.json` "
        "(outcome and the command that re-runs it alone); `runs.csv` lists them all.",
    ]
    md_path.write_text("\n".join(md) + "\n")
    return csv_path, md_path


def write_manifest(root: Path, records: Sequence[dict], failed: Sequence[dict]) -> Path:
    """DIR/runs.csv: one row per run folder with its outcome and its re-run command."""
    path = root / "runs.csv"
    cols = (
        "set",
        "config",
        "controller",
        "robots",
        "humans",
        "seed",
        "status",
        "attempts",
        "exit_code",
        "wall_s",
        "dir",
        "command",
    )
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(cols)
        for r in sorted([*records, *failed], key=lambda r: str(r["dir"])):
            w.writerow(
                [
                    _csv_value(r.get(c)) if c != "dir" else str(r["dir"].relative_to(root))
                    for c in cols
                ]
            )
    return path


# -- command line ----------------------------------------------------------------------------


def _counts(text: str) -> tuple[int, ...]:
    import argparse

    try:
        out = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected counts like 6 or 4,6,8, got {text!r}") from None
    if not out or min(out) < 1:
        raise argparse.ArgumentTypeError(f"counts must be positive, got {text!r}")
    return out


def run_experiment(
    name: str,
    out: Path,
    *,
    runs: int = 10,
    duration: float | None = None,
    robots: Sequence[int] | None = None,
    jobs: int = 2,
    inprocess: bool = False,
    resume: bool = False,
    figures: bool = True,
    progress: bool = True,
    command: str = "",
) -> int:
    """Run experiment `name` into `out`, write results and figures; 0 if every run finished."""
    specs = plan_runs(name, runs, robots=robots, duration=duration)
    if jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {jobs}")
    out.mkdir(parents=True, exist_ok=True)
    # wall time per set, kept across --resume (a resumed set adds its new wall time)
    timing_file = out / "timing.json"
    saved = json.loads(timing_file.read_text()) if resume and timing_file.exists() else {}
    timings = []
    for set_name in SETS:
        set_specs = [s for s in specs if s.set == set_name]
        if not set_specs:
            continue
        t = run_set(
            out,
            set_specs,
            inprocess=inprocess,
            jobs=jobs,
            resume=resume,
            progress=progress,
            label=f"set {SETS[set_name].paper} ({set_name})",
        )
        t.wall_s += saved.get(set_name, {}).get("wall_s", 0.0)
        saved[set_name] = {"label": t.name, "runs": t.runs, "wall_s": t.wall_s}
        timing_file.write_text(json.dumps(saved, indent=2) + "\n")
        timings.append((set_name, t))
    records, failed = collect(out)
    wanted = {(s.set, s.config, s.controller, s.seed) for s in specs}
    records = [r for r in records if (r["set"], r["config"], r["controller"], r["seed"]) in wanted]
    failed = [r for r in failed if (r["set"], r["config"], r["controller"], r["seed"]) in wanted]
    for set_name, t in timings:  # from the run folders, so that resumed runs count too
        t.failed = sum(r["set"] == set_name for r in failed)
        t.run_wall = [r["wall_s"] for r in records if r["set"] == set_name and r.get("wall_s")]
    timings = [t for _, t in timings]
    rows = aggregate(records, failed)
    figs: list[Path] = []
    if figures:
        from hmpcc_launch.plots.canvas import PlotError
        from hmpcc_launch.plots.paper import experiment_figures

        try:
            figs = experiment_figures(out, records, rows)
        except PlotError as e:
            log.error("no figures: %s", e)
    write_manifest(out, records, failed)
    mode = "in-process" if inprocess else "distributed (one process per robot over Zenoh)"
    csv_path, md_path = write_results(
        out, rows, timings, command=command, mode=mode, failed=failed, figures=figs
    )
    for t in timings:
        print(f"{t.name}: {t.runs} runs, {t.failed} failed, wall {t.wall_s:.1f} s", file=sys.stderr)
    print(
        f"results in {csv_path} and {md_path}" + (f", {len(figs)} figures" if figs else ""),
        file=sys.stderr,
    )
    return 1 if failed else 0


def _command_line(args, out: Path) -> str:
    """The `launch.py experiment` command that reproduces these results."""
    return " ".join(experiment_argv(args.name, args.runs, out, duration=args.duration,
                                    robots=args.robots, inprocess=args.inprocess))


def cmd_experiment(args) -> int:
    if args.name not in EXPERIMENTS:
        print(
            f"error: unknown experiment {args.name!r}: choose one of {', '.join(EXPERIMENTS)}",
            file=sys.stderr,
        )
        return 2
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else Path("runs") / "experiments" / f"{args.name}-{stamp}"
    command = _command_line(args, out)
    try:
        return run_experiment(
            args.name,
            out,
            runs=args.runs,
            duration=args.duration,
            robots=args.robots,
            jobs=args.jobs,
            inprocess=args.inprocess,
            resume=args.resume,
            figures=not args.no_figures,
            progress=not args.quiet,
            command=command,
        )
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def cmd_plot(args) -> int:
    from hmpcc_launch.plots.canvas import PlotError
    from hmpcc_launch.plots.figures import plot_run

    run_dir = Path(args.run_dir)
    try:
        paths = plot_run(run_dir, Path(args.out) if args.out else None, gif=args.gif)
    except PlotError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0


def add_experiment_parsers(sub) -> None:
    """Register the `experiment` and `plot` subcommands on argparse subparsers `sub`."""
    p = sub.add_parser(
        "experiment",
        help="the paper's experiment sets: convex (A), maze (B), crowd (C), all",
        description="Run the paper's experiment sets (DESIGN §9): convex = A (6 double "
        "integrators, 10 s), maze = B (4, 6, 8, 10 single integrators, 15 s), crowd "
        "= C (6 unicycles, 3, 6, 9 humans, alpha 0.1, 15 s; also hmpcc-static, the "
        "no-prediction ablation), or all; hmpcc and baseline on seeds 0..N-1. "
        "Writes one run folder per run, results.csv, results.md and the figures.",
    )
    p.add_argument("name", help=f"one of {', '.join(EXPERIMENTS)}")
    p.add_argument("--runs", type=int, default=10, help="seeds per configuration (default 10)")
    p.add_argument("--out", help="output folder (default runs/experiments/<NAME>-<time>)")
    p.add_argument("--duration", type=float, help="[s] override every set's duration")
    p.add_argument(
        "--robots", type=_counts, help="robot counts replacing the sets' (e.g. 3, or 4,6)"
    )
    p.add_argument("--jobs", type=int, default=2, help="concurrent runs (default 2)")
    p.add_argument(
        "--inprocess",
        action="store_true",
        help="each run in one process (faster); default: one process per robot",
    )
    p.add_argument(
        "--resume", action="store_true", help="keep the runs of --out that already finished"
    )
    p.add_argument("--no-figures", action="store_true", help="results only, no figures")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=cmd_experiment)

    q = sub.add_parser(
        "plot",
        help="draw one run folder (trajectories, H and E, snapshots)",
        description="Draw a run folder: trajectories over the environment and "
        "density, H and E over time, the snapshots when plans.csv "
        "is present (run --record-plans), and --gif an animation.",
    )
    q.add_argument("run_dir", help="a run folder (with scenario.toml, states.csv, metrics.csv)")
    q.add_argument("--out", help="where to write the figures (default RUN_DIR/figures)")
    q.add_argument("--gif", action="store_true", help="also an animated GIF of the run")
    q.set_defaults(func=cmd_plot)
