"""The start-up environment of every process (hmpcc/startup.py), set before numpy loads."""

from __future__ import annotations

import subprocess
import sys

from hmpcc.startup import THREAD_VARIABLES, ZENOH_RUNTIME, apply_startup_env


def test_defaults_fill_in_and_keep_what_is_set():
    env = apply_startup_env({"OMP_NUM_THREADS": "4", "ZENOH_RUNTIME": "(rx: (worker_threads: 2))"})
    assert env["OMP_NUM_THREADS"] == "4"
    assert all(env[v] == "1" for v in THREAD_VARIABLES[1:])
    assert env["ZENOH_RUNTIME"] == "(rx: (worker_threads: 2))"
    forced = apply_startup_env({"OMP_NUM_THREADS": "4"}, force=True)
    assert all(forced[v] == "1" for v in THREAD_VARIABLES)
    assert forced["ZENOH_RUNTIME"] == ZENOH_RUNTIME


def test_the_helper_and_the_process_entry_points_load_no_numpy_before_it():
    code = "import sys, hmpcc.startup; sys.exit('numpy' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
    for module in ("world", "agents"):
        r = subprocess.run(
            [sys.executable, "-X", "importtime", "-m", module, "--help"],
            capture_output=True,
            text=True,
        )
        assert r.returncode == 0, r.stderr
        loaded = [line.rsplit("|", 1)[-1].strip() for line in r.stderr.splitlines()]
        first_numpy = next((i for i, m in enumerate(loaded) if m.startswith("numpy")), len(loaded))
        assert loaded.index("hmpcc.startup") < first_numpy, module
