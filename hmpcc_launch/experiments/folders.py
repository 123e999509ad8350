"""The run folders of an experiment: prepared (`prepare_run`), recorded (`write_meta`), read back
(`collect`).  A folder's ``experiment.json`` holds its outcome and the command re-running it."""

from __future__ import annotations

import json
from pathlib import Path

from hmpcc.contract.scenario import dump_scenario, load_scenario
from hmpcc_launch.batch.runner import RunOutcome
from hmpcc_launch.children import run_argv
from hmpcc_launch.experiments.catalog import SETS
from hmpcc_launch.experiments.planning import RunSpec, make_scenario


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
    write_meta(run_dir, spec, inprocess, "pending", 0, None, None)
    return True


def rerun_command(run_dir: Path, inprocess: bool, record_plans: bool) -> list[str]:
    """The command that re-runs one run folder alone (the same scenario, the same outputs)."""
    return run_argv(run_dir / "scenario.toml", run_dir, inprocess=inprocess,
                    record_plans=record_plans, recorded=True)


def write_meta(
    run_dir: Path,
    spec: RunSpec,
    inprocess: bool,
    status: str,
    attempts: int,
    outcome: RunOutcome | None,
    run_id: str | None,
) -> None:
    """RUN_DIR/experiment.json: the run, its status (pending | ok | failed) and outcome."""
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
