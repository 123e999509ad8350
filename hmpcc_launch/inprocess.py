"""The whole closed loop in one process: the same Simulation and controllers the processes run."""

from __future__ import annotations

import time
from pathlib import Path

from agents.controller import make_controller
from hmpcc.contract.scenario import Scenario
from hmpcc.progress import Progress
from world.recorder import RunRecorder
from world.sim import Simulation


def run_inprocess(scenario: Scenario, out: str | Path | None, *, record_plans: bool = False,
                  progress: bool = True) -> dict:
    """Run a resolved scenario to its end; write the run outputs to `out`; return the summary."""
    wall0 = time.perf_counter()
    sim = Simulation(scenario)
    for rid in range(scenario.robots.count):
        sim.add_robot(rid, sim.slot_state(rid))
    spec = sim.spec()
    controllers = {rid: make_controller(rid, spec) for rid in sorted(sim.robots)}
    rec = RunRecorder(out, sim, record_plans=record_plans)
    rec.record_state()
    bar = Progress(scenario.steps, enabled=progress)
    for _ in range(scenario.steps):
        views = sim.sense_all()
        commands = {rid: controllers[rid].step(views[rid]) for rid in sorted(sim.robots)}
        rec.record_commands(sim.step, commands)
        sim.advance({rid: c.u for rid, c in commands.items()})
        row = rec.record_state()
        bar.update(sim.step, f"H {row['H']:.3f}  E {row['E']:.3f}")
    bar.close()
    wall = time.perf_counter() - wall0
    robot_steps = max(1, scenario.steps * scenario.robots.count)
    return rec.finish({"mode": "inprocess", "wall_s": wall,
                       "wall_ms_per_robot_step": 1e3 * wall / robot_steps})
