"""Check that the closed loop's trajectories did not change: hash `states.csv` of fixed runs.

Runs every built-in scenario x both controllers x seeds 0-2 (and `hmpcc-static` on crowd)
in-process through the command line, and compares the SHA-256 of each `states.csv` with the
table in `benchmarks/states_golden.json`. A restructuring must leave every hash as it was.

    python benchmarks/check_states.py            # compare (exit 1 on any difference)
    python benchmarks/check_states.py --record   # write the table from this tree

Each run goes through `launch.py run … --inprocess`, the command line users have, so the
check survives any reorganisation of the modules behind it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = Path(__file__).with_name("states_golden.json")
SCENARIOS = ("default", "convex", "maze", "crowd", "turtlebot")
CONTROLLERS = ("hmpcc", "baseline")
SEEDS = (0, 1, 2)


def _run(args: list[str], out: Path) -> str:
    cmd = [sys.executable, str(ROOT / "launch.py"), "run", *args, "--inprocess", "--quiet",
           "--out", str(out)]
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return hashlib.sha256((out / "states.csv").read_bytes()).hexdigest()


def _case(name: str, tmp: Path) -> str:
    scenario, controller, seed = name.split(":")
    out = tmp / name.replace(":", "-")
    if controller != "hmpcc-static":
        return _run([scenario, "--controller", controller, "--seed", seed], out)
    # The ablation: the resolved hmpcc scenario with the static predictor, as a file.
    _run([scenario, "--controller", "hmpcc", "--seed", seed], out.with_name(out.name + "-cv"))
    text = (out.with_name(out.name + "-cv") / "scenario.toml").read_text()
    line = re.compile(r'^predictor = "[^"]*"$', re.MULTILINE)  # the default's (kalman) line
    if len(line.findall(text)) != 1:
        raise RuntimeError("the resolved scenario has not exactly one predictor line")
    path = tmp / f"{out.name}.toml"
    path.write_text(line.sub('predictor = "static"', text))
    return _run([str(path)], out)


def cases() -> list[str]:
    names = [f"{s}:{c}:{k}" for s in SCENARIOS for c in CONTROLLERS for k in SEEDS]
    return names + [f"crowd:hmpcc-static:{k}" for k in SEEDS]


def main(record: bool, jobs: int) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        with ThreadPoolExecutor(jobs) as pool:
            hashes = dict(zip(cases(), pool.map(lambda n: _case(n, Path(tmp)), cases())))
    if record:
        GOLDEN.write_text(json.dumps(hashes, indent=1, sort_keys=True) + "\n")
        print(f"recorded {len(hashes)} runs in {GOLDEN}")
        return 0
    golden = json.loads(GOLDEN.read_text())
    changed = [n for n in cases() if golden.get(n) != hashes[n]]
    for n in changed:
        print(f"CHANGED  {n}")
    print(f"{len(hashes) - len(changed)}/{len(hashes)} runs byte-identical to {GOLDEN.name}")
    return 1 if changed else 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record", action="store_true", help="write the table from this tree")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    sys.exit(main(a.record, a.jobs))
