"""The whole closed loop in one process: the same Simulation and controllers the processes run."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.controller import error_command, make_controller
from hmpcc.contract.messages import Command
from hmpcc.contract.scenario import Scenario
from hmpcc.progress import Progress
from world.recorder import RunRecorder
from world.sim import Simulation


@dataclass(frozen=True, slots=True)
class Stepped:
    """One step of the closed loop, as an observer of `run_inprocess` sees it: the views and
    commands of control step ``step``, the robots' states and the crowd (ids, xy [m]) they were
    computed at, and the simulation and run recorder after the step was advanced and recorded."""

    step: int
    views: dict
    commands: dict[int, Command]
    robots: dict[int, np.ndarray]
    crowd_ids: np.ndarray
    crowd_xy: np.ndarray
    sim: Simulation
    recorder: RunRecorder


class ControllerFailed(RuntimeError):
    """A robot's controller raised: the run ended after that step, its summary (written, with
    ``success: false``, the failure of kind controller_error and the ``error``) is `summary`;
    the controller's exception is the cause."""

    def __init__(self, summary: dict):
        super().__init__(summary["error"])
        self.summary = summary


def run_inprocess(scenario: Scenario, out: str | Path | None, *, record_plans: bool = False,
                  progress: bool = True, keep_going: bool = False,
                  observe: Callable[[Stepped], None] | None = None) -> dict:
    """Run a resolved scenario to its end; write the run outputs to `out`; return the summary.
    ``observe``, if given, is called after every step with that step (`Stepped`): it looks
    and never changes the run.

    A robot whose controller raises gets the stop input for that step (as a robot process
    does, `agents.controller.error_command`); the run then ends after the step and raises
    `ControllerFailed`, or with `keep_going` goes on (the summary still says success false).
    """
    wall0 = time.perf_counter()
    sim = Simulation(scenario)
    for rid in range(scenario.robots.count):
        sim.add_robot(rid, sim.slot_state(rid))
    spec = sim.spec()
    controllers = {rid: make_controller(rid, spec) for rid in sorted(sim.robots)}
    rec = RunRecorder(out, sim, record_plans=record_plans)
    rec.record_state()
    bar = Progress(scenario.steps, enabled=progress)
    first_error: BaseException | None = None
    for _ in range(scenario.steps):
        views = sim.sense_all()
        commands: dict[int, Command] = {}
        for rid in sorted(sim.robots):
            try:
                commands[rid] = controllers[rid].step(views[rid])
            except Exception as e:  # noqa: BLE001 - a failure of the run, recorded
                first_error = first_error or e
                commands[rid] = error_command(views[rid], spec, e)
        rec.record_commands(sim.step, commands)
        before = None if observe is None else (
            sim.step, {rid: x.copy() for rid, x in sim.robots.items()},
            sim.crowd.ids.copy(), sim.crowd.xy.copy())
        sim.advance({rid: c.u for rid, c in commands.items()})
        row = rec.record_state()
        if before is not None:
            observe(Stepped(before[0], views, commands, *before[1:], sim, rec))
        bar.update(sim.step, f"H {row['H']:.3f}  E {row['E']:.3f}")
        if first_error is not None and not keep_going:
            break
    bar.close()
    wall = time.perf_counter() - wall0
    robot_steps = max(1, sim.step * scenario.robots.count)
    summary = rec.finish({"mode": "inprocess", "wall_s": wall,
                          "wall_ms_per_robot_step": 1e3 * wall / robot_steps})
    if first_error is not None and not keep_going:
        raise ControllerFailed(summary) from first_error
    return summary
