"""Instructions per robot-step, counted by valgrind: a speed comparison the machine cannot blur.

    python benchmarks/count_instructions.py --against REF [--duration 4] [--seed 0]
    python benchmarks/count_instructions.py --scenario hall --duration 2   # this checkout only

The same VM has timed the same commit's step 10 % apart within an hour, and 4 times apart
across days (`bench_step.py`'s machine gauge), so a side-by-side timing cannot see a change of
5 %. A change that leaves every trajectory as it was (`check_states.py --against`) has both
sides do the same work in the same order, and the number of instructions they execute is
exact and repeatable. This runs the in-process closed loop that `bench_step.py` times
(`bench_step.run`: the controllers, the world and the metrics) under valgrind's callgrind, once
for one step (imports and set-up) and once for the whole duration, for this checkout and, with
``--against``, for the commit REF (checked out beside it), and prints the difference per
robot-step, split by where the instructions ran: OSQP's library, numpy's, the Python
interpreter, and the rest (shapely, libc, ...).

Instructions are not time: the interpreter spends more cycles on each than OSQP's loops do, so
this tells whether and by about how much a change saves, and `bench_step.py` the milliseconds.
Needs valgrind (``apt-get install valgrind``); a 4 s crowd run takes about a minute under it.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE))

from hmpcc.contract.scenario import load_scenario, resolve, with_overrides  # noqa: E402

# where an instruction ran, by the path of its shared object, or of its source file where
# callgrind_annotate names no object (the first part one of whose keys it holds; else "other")
PARTS = (("osqp", ("osqp",)), ("numpy", ("numpy",)), ("python", ("libpython", "/Python-3.")))
_LINE = re.compile(r"^\s*([\d,]+)\s+\(\s*[\d.]+%\)\s+(.*?)\s*$")


def counted(code: Path, scenario: str, seed: int, duration: float, out: Path) -> dict:
    """Instructions of one in-process run of ``code`` (a checkout) under callgrind, per part
    (`PARTS`, "other") and in all ("total")."""
    driver = (f"import sys; sys.path.insert(0, {str(HERE / 'benchmarks')!r}); "
              f"import bench_step; bench_step.run({scenario!r}, {seed}, {duration!r})")
    env = {**os.environ, "HMPCC_BENCH_CODE": str(code), "OMP_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1"}
    subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                    sys.executable, "-c", driver], env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    text = subprocess.run(["callgrind_annotate", "--inclusive=no", "--threshold=100", str(out)],
                          capture_output=True, text=True, check=True).stdout
    return parts_of(text)


def parts_of(text: str) -> dict:
    """Instructions per part (`PARTS`, "other") and in all ("total") from the text of
    ``callgrind_annotate --inclusive=no``: one line per function, its count first."""
    parts = {name: 0 for name, _ in PARTS} | {"other": 0, "total": 0}
    for line in text.splitlines():
        if "PROGRAM TOTALS" in line:
            parts["total"] = int(line.split()[0].replace(",", ""))
            continue
        m = _LINE.match(line)
        if not m:
            continue
        ir, where = int(m.group(1).replace(",", "")), m.group(2)
        obj = where[where.rindex("[") + 1:-1] if where.endswith("]") else where
        name = next((n for n, keys in PARTS if any(k in obj for k in keys)), "other")
        parts[name] += ir
    return parts


def per_robot_step(code: Path, scenario: str, seed: int, duration: float, tmp: Path) -> dict:
    """Instructions per robot-step of ``code``: the whole run less a one-step run."""
    s = resolve(with_overrides(load_scenario(scenario), seed=seed, duration=duration))
    full = counted(code, scenario, seed, duration, tmp / "full.out")
    one = counted(code, scenario, seed, s.dt, tmp / "one.out")
    n = (s.steps - 1) * s.robots.count
    return {k: (full[k] - one[k]) / n for k in full} | {"robot_steps": n}


def show(name: str, c: dict, ref: dict | None = None) -> None:
    """One side's line: millions of instructions per robot-step, in all and per part."""
    cells = [f"{k} {c[k] / 1e6:6.2f}" for k in ("total", *(n for n, _ in PARTS), "other")]
    line = f"  {name:22s} " + "  ".join(cells)
    if ref is not None:
        line += f"   ({c['total'] / ref['total'] - 1.0:+.1%} in all)"
    print(line, flush=True)


def main(scenario: str, seed: int, duration: float, against: str | None,
         results: str | None = None) -> None:
    if shutil.which("valgrind") is None:
        raise SystemExit("valgrind not found: apt-get install valgrind")
    print(f"{scenario}, seed {seed}, {duration} s: millions of instructions per robot-step "
          f"(controllers, world and metrics)", flush=True)
    sides = {}
    with tempfile.TemporaryDirectory(prefix="count-instructions-") as tmp:
        sides["now"] = per_robot_step(HERE, scenario, seed, duration, Path(tmp))
        if against is None:
            show("this checkout", sides["now"])
        else:
            from commit_checkout import checkout

            with checkout(against, "count-instructions-") as (tree, short):
                before = per_robot_step(tree, scenario, seed, duration, tree.parent)
            show(f"before ({short})", before)
            show("now", sides["now"], before)
            sides = {f"before ({short})": before, **sides}
    if results:
        write_results(results, scenario, seed, duration, against, sides)


def write_results(name: str, scenario: str, seed: int, duration: float, against, sides) -> None:
    """The counts as docs/results/<name>.json (rendered by `make results`)."""
    from hmpcc_launch.results_io import MACHINE, write_table

    command = (f"python benchmarks/count_instructions.py --scenario {scenario} --seed {seed} "
               f"--duration {duration}" + (f" --against {against}" if against else ""))
    columns = ["scenario", "code", "robot-steps", "in all [M]",
               *(f"{n} [M]" for n, _ in PARTS), "other [M]"]
    rows = [[scenario, code, c["robot_steps"], *(round(c[k] / 1e6, 2) for k in
                                                 ("total", *(n for n, _ in PARTS), "other"))]
            for code, c in sides.items()]
    path = write_table(name, command, MACHINE, columns, rows, section="speed", order=1,
                       title="The controller step in instructions")
    print(f"wrote {path}")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="crowd", help="a built-in scenario (default crowd)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=4.0, help="[s] of the counted run")
    p.add_argument("--against", metavar="REF", help="a commit to count side by side")
    p.add_argument("--results", metavar="NAME",
                   help="also write the table docs/results/NAME.json (`make results`)")
    a = p.parse_args()
    main(a.scenario, a.seed, a.duration, a.against, a.results)
