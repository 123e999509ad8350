"""The run recorder with its metrics in the background (real time, docs/design.md §10): the same
rows, in step order, after their states; a failure of the worker is not lost."""

import pytest

from agents.controller import make_controller
from hmpcc.contract.scenario import load_scenario, resolve, with_overrides
from world.recorder import CoverageWorker, RunRecorder
from world.sim import Simulation


def _record(scenario, out, background: bool) -> dict:
    """The in-process loop, recording with or without the metrics worker."""
    sim = Simulation(scenario)
    for rid in range(scenario.robots.count):
        sim.add_robot(rid, sim.slot_state(rid))
    ctrls = {rid: make_controller(rid, sim.spec()) for rid in sim.robots}
    seen = []
    rec = RunRecorder(out, sim, background_metrics=background,
                      on_metrics=lambda row, record: seen.append(record.step))
    rec.record_state()
    for _ in range(scenario.steps):
        views = sim.sense_all()
        commands = {r: ctrls[r].step(views[r]) for r in sorted(sim.robots)}
        rec.record_commands(sim.step, commands)
        sim.advance({r: c.u for r, c in commands.items()})
        rec.record_state()
    summary = rec.finish({"mode": "test"})
    assert seen == list(range(scenario.steps + 1))  # every row, in order
    return summary


def test_background_metrics_write_the_same_files_as_metrics_on_the_tick(tmp_path):
    s = resolve(with_overrides(load_scenario("crowd"), duration=1.5, robots=4, humans=3))
    inline = _record(s, tmp_path / "inline", background=False)
    worker = _record(s, tmp_path / "worker", background=True)
    for name in ("states.csv", "metrics.csv"):
        assert (tmp_path / "inline" / name).read_bytes() == \
            (tmp_path / "worker" / name).read_bytes(), name
    assert worker["final"] == inline["final"] and worker["complete"]


def test_a_failing_metrics_worker_is_raised_on_the_main_loop():
    def compute(record):
        raise ValueError("broken quadrature")

    worker = CoverageWorker(compute, backlog=2)
    worker.put(0)
    with pytest.raises(RuntimeError, match="metrics worker failed") as err:
        worker.close()
    assert isinstance(err.value.__cause__, ValueError)
