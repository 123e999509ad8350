"""Check that the closed loop's trajectories did not change: hash `states.csv` of fixed runs.

Runs every built-in scenario x both controllers x seeds 0-2 (and `hmpcc-static` on crowd)
in-process through the command line, and compares the SHA-256 of each `states.csv` with the
table in `benchmarks/states_golden.json`. A restructuring must leave every hash as it was.

    python benchmarks/check_states.py            # compare (exit 1 on any difference)
    python benchmarks/check_states.py --record   # write the table from this tree
    python benchmarks/check_states.py --against HEAD~1 [--noisy]   # this tree against a commit

Each run goes through `launch.py run … --inprocess`, the command line users have, so the
check survives any reorganisation of the modules behind it.

The hashes depend on the environment too: another numpy or shapely, or another CPU (numpy
picks its SIMD kernels by what the CPU offers), can move the last bits of a run. The table
keeps the library versions and the CPU it was recorded with, and a check elsewhere says so.
``--against REF`` needs no table: it runs the same cases from a temporary checkout of REF,
in this environment, and compares the two (the check to use on another machine).
``--noisy`` adds crowd runs with 9 walkers and 5 cm of sensing noise (the tracker and the
safety stage's escapes at work), seeds 0-5.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.metadata
import json
import os
import re
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(os.environ.get("HMPCC_CHECK_CODE", Path(__file__).resolve().parent.parent))
GOLDEN = Path(__file__).with_name("states_golden.json")
SCENARIOS = ("default", "convex", "maze", "crowd", "turtlebot")
CONTROLLERS = ("hmpcc", "baseline")
SEEDS = (0, 1, 2)
NOISY_SEEDS = range(6)
NOISY = ("--humans", "9", "--set", "sensing.noise=0.05")
LIBRARIES = ("numpy", "scipy", "osqp", "shapely")
ENV_KEY = "_environment"  # the table's entry of the versions and CPU it was recorded with


def _run(args: list[str], out: Path) -> str:
    cmd = [sys.executable, str(ROOT / "launch.py"), "run", *args, "--inprocess", "--quiet",
           "--out", str(out)]
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return hashlib.sha256((out / "states.csv").read_bytes()).hexdigest()


def _case(name: str, tmp: Path) -> str:
    scenario, controller, seed = name.split(":")
    out = tmp / name.replace(":", "-")
    if controller == "hmpcc-noisy":
        return _run([scenario, "--controller", "hmpcc", "--seed", seed, *NOISY], out)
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


def cases(noisy: bool = False) -> list[str]:
    names = [f"{s}:{c}:{k}" for s in SCENARIOS for c in CONTROLLERS for k in SEEDS]
    names += [f"crowd:hmpcc-static:{k}" for k in SEEDS]
    return names + ([f"crowd:hmpcc-noisy:{k}" for k in NOISY_SEEDS] if noisy else [])


def environment() -> dict[str, str]:
    """The numerical libraries' versions and the CPU the runs were made with."""
    found = {name: importlib.metadata.version(name) for name in LIBRARIES}
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags"))]
        model = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model")), "")
        flags = next((ln.split(":", 1)[1].split() for ln in lines if ln.startswith("flags")), [])
        simd = "avx512" if "avx512f" in flags else "avx2" if "avx2" in flags else "no avx2"
        cpu = f"{model}, {simd}"
    except OSError:  # not Linux
        pass
    return {**found, "cpu": cpu}


def hashes(names: list[str], jobs: int) -> dict[str, str]:
    with tempfile.TemporaryDirectory() as tmp:
        with ThreadPoolExecutor(jobs) as pool:
            return dict(zip(names, pool.map(lambda n: _case(n, Path(tmp)), names)))


def against(ref: str, names: list[str], jobs: int) -> dict[str, str]:
    """The hashes of the cases run from a temporary checkout of the commit ``ref``."""
    from commit_checkout import checkout

    with checkout(ref, "check-states-") as (tree, _):
        out = tree.parent / "hashes.json"
        subprocess.run([sys.executable, __file__, "--dump", str(out), "--jobs", str(jobs),
                        *(["--noisy"] if any(":hmpcc-noisy:" in n for n in names) else [])],
                       check=True, env={**os.environ, "HMPCC_CHECK_CODE": str(tree)})
        return json.loads(out.read_text())


def main(record: bool, jobs: int, ref: str | None = None, noisy: bool = False,
         dump: Path | None = None) -> int:
    names = cases(noisy)
    now = hashes(names, jobs)
    if dump is not None:  # an --against run's other side
        dump.write_text(json.dumps(now))
        return 0
    if record:
        table = {**now, ENV_KEY: environment()}
        GOLDEN.write_text(json.dumps(table, indent=1, sort_keys=True) + "\n")
        print(f"recorded {len(now)} runs in {GOLDEN}")
        return 0
    if ref is not None:
        golden, label = against(ref, names, jobs), f"commit {ref}"
    else:
        golden, label = json.loads(GOLDEN.read_text()), GOLDEN.name
        recorded = golden.get(ENV_KEY)
        if recorded != environment():
            print(f"note: {GOLDEN.name} was recorded with {recorded or 'unrecorded versions'}, "
                  f"this environment has {environment()}: hashes can differ for that alone "
                  "(compare with a commit instead: --against REF)")
    changed = [n for n in names if golden.get(n) != now[n]]
    for n in changed:
        print(f"CHANGED  {n}")
    print(f"{len(now) - len(changed)}/{len(now)} runs byte-identical to {label}")
    return 1 if changed else 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record", action="store_true", help="write the table from this tree")
    ap.add_argument("--against", metavar="REF",
                    help="compare with the same runs from the commit REF (no table)")
    ap.add_argument("--noisy", action="store_true",
                    help="also crowd with 9 walkers and 5 cm noise, seeds 0-5")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--dump", type=Path, help=argparse.SUPPRESS)  # an --against side
    a = ap.parse_args()
    if a.noisy and not (a.against or a.dump):
        ap.error("--noisy runs are not in the table: compare them --against a commit")
    sys.exit(main(a.record, a.jobs, a.against, a.noisy, a.dump))
