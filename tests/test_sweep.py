"""`launch.py sweep` and the batch engine (issue 23): real runs, a real Dask scheduler.

One small local sweep (the crowd scenario cut down: 2 robots, 1 or 2 walkers, 1.5 s; hmpcc and
the baseline on 2 seeds, 8 runs) is the reference.  A scheduler and two workers run as
subprocesses on 127.0.0.1 (`dask scheduler`, `dask worker`), and the same sweep on them must
give the same rows; so must one that loses a worker to SIGKILL while it runs.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from hmpcc_launch.batch import folders, grid, tables
from hmpcc_launch.cli import main
from tests.distributed_util import free_port, wait_until

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = str(ROOT / "launch.py")
SWEEP = ["crowd", "--seeds", "2", "--grid", "humans.count=1,2", "--controllers",
         "hmpcc,baseline", "--set", "robots.count=2", "--set", "duration=1.5", "--quiet"]
RUNS = 2 * 2 * 2  # cells x controllers x seeds
TIMED = {"step_ms_p50", "step_ms_p99", "wall_s"}  # the columns that are not deterministic


def launch(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, LAUNCH, *map(str, args)], capture_output=True,
                          text=True, cwd=ROOT, timeout=timeout)


def read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def deterministic(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMED} for r in rows]


def state_files(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("states.csv")}


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "local"
    r = launch("sweep", *SWEEP, "--jobs", 2, "--out", out)
    assert r.returncode == 0, r.stderr
    return out, r


class Cluster:
    """A Dask scheduler and its workers, each a subprocess on 127.0.0.1 (no nanny: a SIGKILL
    of a worker's pid is the worker gone)."""

    def __init__(self, workers: int):
        from distributed import Client

        self.address = f"tcp://127.0.0.1:{free_port()}"
        self.env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.scheduler = self._start("distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                     "--port", self.address.rsplit(":", 1)[1], "--no-dashboard")
        self.workers = {}
        self.client = Client(self.address, timeout=60)
        for i in range(workers):
            self.add_worker(f"w{i}")

    def _start(self, module: str, *args) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-m", module, *args], cwd=ROOT, env=self.env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def add_worker(self, name: str) -> None:
        self.workers[name] = self._start(
            "distributed.cli.dask_worker", self.address, "--host", "127.0.0.1", "--nthreads",
            "1", "--no-nanny", "--no-dashboard", "--name", name)
        self.client.wait_for_workers(len(self.workers), timeout=120)

    def address_of(self, name: str) -> str:
        found = [a for a, w in self.client.scheduler_info()["workers"].items()
                 if w["name"] == name]
        return found[0]

    def close(self) -> None:
        self.client.close()
        for p in [*self.workers.values(), self.scheduler]:
            if p.poll() is None:
                p.terminate()
        for p in [*self.workers.values(), self.scheduler]:
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture(scope="module")
def cluster():
    pytest.importorskip("distributed")
    c = Cluster(workers=2)
    yield c
    c.close()


def test_a_sweep_writes_rows_cells_and_run_folders(local):
    out, r = local
    rows = read_rows(out / "runs.csv")
    assert list(rows[0]) == ["humans.count", *tables.RUN_COLUMNS, *tables.TRAILING]
    assert [(x["humans.count"], x["controller"], x["seed"]) for x in rows] == [
        (h, c, s) for h in "12" for c in ("hmpcc", "baseline") for s in "01"]
    for row in rows:
        summary = json.loads((out / row["dir"] / "summary.json").read_text())
        assert row["status"] == "ok" and float(row["E"]) == summary["final"]["E"]
        assert float(row["closest_human"]) == summary["min_distances"]["robot_human"]
        assert row["success"] == str(summary["success"]).lower()
        assert int(row["contacts"]) == tables.contact_counts(summary)[0]
        assert summary["steps"] == 15
    cells = read_rows(out / "cells.csv")
    assert [(c["humans.count"], c["controller"], c["runs"]) for c in cells] == [
        (h, c, "2") for h in "12" for c in ("hmpcc", "baseline")]
    for c in cells:
        members = [x for x in rows if (x["humans.count"], x["controller"])
                   == (c["humans.count"], c["controller"])]
        free = sum(int(x["contacts"]) == 0 for x in members)
        assert int(c["contact_free"]) == free
        lo, hi = tables.wilson(free, 2)
        assert (float(c["contact_free_lo"]), float(c["contact_free_hi"])) == (lo, hi)
        assert float(c["E_mean"]) == pytest.approx(sum(float(x["E"]) for x in members) / 2,
                                                   rel=1e-12)
    table = (out / "cells.md").read_text()
    assert "| humans.count | controller | runs |" in table and table.count("\n| 2 | ") == 2
    assert "| humans.count | controller |" in r.stdout  # printed at the end


def test_a_run_folder_reproduces_its_run(local, tmp_path):
    out, _ = local
    folder = out / "humans.count=2" / "hmpcc" / "seed01"
    meta = json.loads((folder / "sweep.json").read_text())
    assert (meta["cell"], meta["controller"], meta["seed"]) == ({"humans.count": 2}, "hmpcc", 1)
    r = launch("run", folder / "scenario.toml", "--inprocess", "--quiet", "--out",
               tmp_path / "again")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "again" / "states.csv").read_bytes() == (folder / "states.csv").read_bytes()


def test_the_cluster_gives_the_local_rows(local, cluster, tmp_path):
    """Two identical sweeps at once on one scheduler: neither takes the other's results."""
    out, _ = local
    sweeps = [subprocess.Popen([sys.executable, LAUNCH, "sweep", *SWEEP, "--cluster",
                                cluster.address, "--out", str(tmp_path / name)], cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
              for name in ("c1", "c2")]
    errors = [p.communicate(timeout=300)[1] for p in sweeps]
    assert [p.returncode for p in sweeps] == [0, 0], errors
    for name in ("c1", "c2"):
        assert deterministic(read_rows(tmp_path / name / "runs.csv")) == \
            deterministic(read_rows(out / "runs.csv"))
        assert state_files(tmp_path / name) == state_files(out)
        assert (tmp_path / name / "cells.csv").read_text() == (out / "cells.csv").read_text()


def test_a_worker_killed_mid_sweep_costs_only_its_runs(local, cluster, tmp_path):
    out, _ = local
    cluster.add_worker("victim")
    victim = cluster.address_of("victim")
    sweep = subprocess.Popen([sys.executable, LAUNCH, "sweep", *SWEEP, "--cluster",
                              cluster.address, "--out", str(tmp_path / "k")], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        busy = wait_until(lambda: cluster.client.processing().get(victim), timeout=120,
                          every=0.01)
        assert busy, "the victim worker never took a run"
        os.kill(cluster.workers.pop("victim").pid, signal.SIGKILL)
        _, err = sweep.communicate(timeout=300)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()
    assert sweep.returncode == 0, err
    rows = read_rows(tmp_path / "k" / "runs.csv")
    assert len(rows) == RUNS and {x["status"] for x in rows} == {"ok"}
    assert deterministic(rows) == deterministic(read_rows(out / "runs.csv"))
    assert state_files(tmp_path / "k") == state_files(out)


def _pool_workers(pid: int) -> list[int]:
    """The spawned pool processes among the children of `pid`."""
    kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    return [int(k) for k in kids
            if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]


def test_a_local_worker_killed_mid_sweep_costs_only_its_runs(local, tmp_path):
    out, _ = local
    target = tmp_path / "p"
    sweep = subprocess.Popen([sys.executable, LAUNCH, "sweep", *SWEEP, "--jobs", "2", "--out",
                              str(target)], cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(lambda: any(target.rglob("summary.json")), timeout=120, every=0.01)
        workers = _pool_workers(sweep.pid)
        assert workers, "no pool worker found"
        os.kill(workers[0], signal.SIGKILL)
        _, err = sweep.communicate(timeout=300)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()
    assert sweep.returncode == 0, err
    assert "retrying once" in err  # the killed worker's run (and its pool's) ran again
    assert deterministic(read_rows(target / "runs.csv")) == \
        deterministic(read_rows(out / "runs.csv"))
    assert state_files(target) == state_files(out)


def test_resume_after_an_interrupted_sweep_runs_only_what_is_missing(local, tmp_path):
    out, _ = local
    target = tmp_path / "r"
    # SIGINT at its default: a suite started in the background (`cmd &`, no job control)
    # inherits it ignored, and the sweep would never see the interrupt
    sweep = subprocess.Popen([sys.executable, LAUNCH, "sweep", *SWEEP, "--jobs", "1", "--out",
                              str(target)], cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    def finished() -> list[Path]:
        return [p.parent for p in target.rglob("sweep.json")
                if folders.read_run(p.parent).get("status") == "ok"]

    try:
        assert wait_until(lambda: len(finished()) >= 2, timeout=120, every=0.01)
        sweep.send_signal(signal.SIGINT)
        _, err = sweep.communicate(timeout=120)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()
    assert sweep.returncode == 130, err
    kept = {p: (p / "summary.json").stat().st_mtime_ns for p in finished()}
    assert 2 <= len(kept) < RUNS
    r = launch("sweep", *SWEEP, "--jobs", 2, "--out", target, "--resume")
    assert r.returncode == 0, r.stderr
    assert f"{len(kept)} runs already done (--resume), {RUNS - len(kept)} to run" in r.stderr
    assert f"{RUNS - len(kept)} runs run, 0 failed" in r.stderr
    assert {p: (p / "summary.json").stat().st_mtime_ns for p in kept} == kept  # not re-run
    assert deterministic(read_rows(target / "runs.csv")) == \
        deterministic(read_rows(out / "runs.csv"))
    assert state_files(target) == state_files(out)


@pytest.mark.parametrize("flags, words", [
    (["--grid", "humans.cont=1,2"], ["humans.cont", "unknown key"]),
    (["--grid", "humans.count=1,x"], ["humans.count", "'x'", "integer"]),
    (["--grid", "controller.alpha=0.1,2.0"], ["controller.alpha", "2.0"]),
    (["--grid", "humans.count="], ["humans.count", "empty"]),
    (["--grid", "humans.count=1,,2"], ["humans.count", "empty"]),
    (["--grid", "seed=1,2"], ["seed", "--seeds"]),
    (["--grid", "humans.count=1", "--grid", "humans.count=2"], ["humans.count", "twice"]),
    (["--grid", "controller.kind=hmpcc,baseline"], ["controller.kind", "--controllers"]),
    (["--seeds", "5-2"], ["--seeds", "5-2"]),
    (["--controllers", "nosuch"], ["--controllers", "nosuch"]),
])
def test_bad_grids_are_refused_before_any_run(tmp_path, capsys, flags, words):
    out = tmp_path / "bad"
    assert main(["sweep", "crowd", "--quiet", "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, err
    assert not out.exists()


def test_a_folder_another_sweep_holds_is_refused(tmp_path, capsys):
    out = tmp_path / "busy"
    with folders.hold(out):
        assert main(["sweep", "convex", "--seeds", "1", "--quiet", "--out", str(out)]) == 2
    assert "another sweep is writing there now" in capsys.readouterr().err
    assert not (out / "runs.csv").exists()


def test_an_experiment_runs_on_the_cluster(cluster, tmp_path):
    """In-process here, and on the cluster both in-process and distributed (each run a
    `launch.py run` of its own on a worker, one process per robot): the same trajectories."""
    args = ["experiment", "convex", "--runs", 1, "--duration", 1.0, "--robots", 2,
            "--no-figures", "--quiet"]
    here = launch(*args, "--inprocess", "--out", tmp_path / "here")
    assert here.returncode == 0, here.stderr
    for mode in ("inprocess", "distributed"):
        flags = ["--inprocess"] if mode == "inprocess" else []
        there = launch(*args, *flags, "--out", tmp_path / mode, "--cluster", cluster.address)
        assert there.returncode == 0, there.stderr
        for ctrl in ("hmpcc", "baseline"):
            run = Path("convex", "n2", ctrl, "seed00")
            meta = json.loads((tmp_path / mode / run / "experiment.json").read_text())
            assert (meta["mode"], meta["status"]) == (mode, "ok")
            assert (tmp_path / mode / run / "states.csv").read_bytes() == \
                (tmp_path / "here" / run / "states.csv").read_bytes()


def test_an_unreachable_cluster_is_a_clear_error(tmp_path, capsys):
    pytest.importorskip("distributed")
    address = f"tcp://127.0.0.1:{free_port()}"
    from hmpcc_launch.batch import engine

    old, engine.CONNECT_TIMEOUT = engine.CONNECT_TIMEOUT, 2.0
    try:
        code = main(["sweep", "convex", "--seeds", "1", "--quiet", "--cluster", address,
                     "--out", str(tmp_path / "x")])
    finally:
        engine.CONNECT_TIMEOUT = old
    assert code == 2 and f"--cluster {address}: no Dask scheduler" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_run_ids_and_default_folders_are_unique():
    from hmpcc_launch.batch.command import default_out
    from hmpcc_launch.batch.runner import unique_run_id

    assert len({unique_run_id("sweep") for _ in range(1000)}) == 1000
    assert default_out("crowd") != default_out("crowd")
    assert default_out("my/scen.toml").parent == Path("runs", "sweeps")


def test_seeds_values_and_folders():
    assert grid.parse_seeds("3") == (0, 1, 2) and grid.parse_seeds("5-7") == (5, 6, 7)
    for bad in ("0", "x", "3-1", "-2"):
        with pytest.raises(ValueError, match="--seeds"):
            grid.parse_seeds(bad)
    assert grid.split_values('[1, 2],[3, 4],"a,b"') == ["[1, 2]", "[3, 4]", '"a,b"']
    axis = grid.parse_axis("robots.u_max=[1, 1],[2, 2]")
    assert axis == grid.Axis("robots.u_max", ([1, 1], [2, 2]))
    assert grid.cell_folder([("humans.count", 9), ("controller.alpha", 0.01)]) == \
        "humans.count=9_controller.alpha=0.01"
    a = grid.cell_folder([("controller.predictor", "a/b")])
    b = grid.cell_folder([("controller.predictor", "a-b")])
    assert a != b and "/" not in a  # unsafe characters never merge two cells


def test_wilson_and_contact_counts():
    z2 = 1.96**2
    assert tables.wilson(0, 10) == pytest.approx((0.0, z2 / (10 + z2)), abs=1e-12)
    assert tables.wilson(5, 10) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert tables.wilson(0, 0) == (0.0, 1.0)
    with_by = {"contacts": [{"by": "robot"}, {"by": "human"}, {"by": "robot"}], "failures": []}
    assert tables.contact_counts(with_by) == (3, 2)
    old = {"failures": [{"kind": "human"}, {"kind": "obstacle"}, {"kind": "human"}]}
    assert tables.contact_counts(old) == (2, 0)


def test_the_engine_retries_a_failed_run_once():
    from concurrent.futures import ThreadPoolExecutor

    from hmpcc_launch.batch.engine import run_tasks
    from hmpcc_launch.batch.runner import RunOutcome

    calls: dict[str, int] = {}

    def worker(name):
        calls[name] = calls.get(name, 0) + 1
        if name == "raises":
            raise RuntimeError("worker died")
        ok = name == "good" or (name == "flaky" and calls[name] == 2)
        return RunOutcome(ok, 0 if ok else 1, "" if ok else "boom", 0.0)

    retried, done = [], []
    with ThreadPoolExecutor(2) as pool:
        res = run_tasks(["good", "flaky", "bad", "raises"], worker, pool,
                        on_retry=lambda i, o: retried.append(i),
                        on_done=lambda i, o, n: done.append(i))
    assert [(o.ok, n) for o, n in res] == [(True, 1), (True, 2), (False, 2), (False, 2)]
    assert res[3][0].message == "RuntimeError: worker died"
    assert calls == {"good": 1, "flaky": 2, "bad": 2, "raises": 2}
    assert sorted(retried) == [1, 2, 3] and sorted(done) == [0, 1, 2, 3]


def test_shipped_files_stay_inside_their_folder(tmp_path):
    from hmpcc_launch.batch.runner import RunOutcome, write_files

    good = RunOutcome(True, 0, "", 1.0, (("summary.json", b"{}"), ("sub/a.csv", b"x")))
    assert write_files(tmp_path, good).ok and (tmp_path / "sub" / "a.csv").read_bytes() == b"x"
    bad = RunOutcome(True, 0, "", 1.0, (("../escape.txt", b"x"),))
    got = write_files(tmp_path / "run", bad)
    assert not got.ok and "outside its run folder" in got.message
    assert not (tmp_path / "escape.txt").exists()
