"""summary.json's `contacts` (who moved into whom) and `proxemics`, from hand-built closed loops
of the real world (Simulation + RunRecorder): a robot that drives into a person, a person who
walks into a standing robot; and the same numbers from a dead world's salvaged folder."""

import json

import numpy as np
import pytest

from hmpcc.contract.scenario import resolve, scenario_from_dict
from hmpcc_launch.inprocess import run_inprocess
from hmpcc_launch.salvage import salvage_run
from world.contacts import APPROACH_TOL, ContactLog
from world.recorder import RunRecorder
from world.sim import Simulation


def _scene(robot_xy, person, speed, duration=2.0):
    """One single-integrator robot and one walker going straight (turn_sigma 0) in a 10 m room."""
    return resolve(scenario_from_dict({
        "name": "contact", "seed": 0, "dt": 0.1, "duration": duration,
        "environment": {"boundary": [[-5, -5], [5, -5], [5, 5], [-5, 5]]},
        "density": {"components": [{"weight": 1.0, "mean": [0, 0], "cov": [[1, 0], [0, 1]]}]},
        "robots": {"count": 1, "dynamics": "single_integrator", "initial": [robot_xy]},
        "humans": {"count": 1, "speed": speed, "turn_sigma": 0.0, "initial": [person]},
    }, "contact.toml"))


def _drive(scenario, velocity, out):
    """The closed loop with a fixed input (velocity [m/s]) for the robot; the summary."""
    sim = Simulation(scenario)
    sim.add_robot(0, sim.slot_state(0))
    rec = RunRecorder(out, sim)
    rec.record_state()
    for _ in range(scenario.steps):
        sim.advance({0: velocity})
        rec.record_state()
    return rec.finish()


def test_a_robot_that_drives_into_a_standing_person_moved_into_it(tmp_path):
    # robot at 0 driving +x at 0.5 m/s, person standing at 1.01 m: touching (< 0.35 m) at step 14
    summary = _drive(_scene([0.0, 0.0], [1.01, 0.0, 0.0], speed=0.0), [0.5, 0.0], tmp_path)
    (contact,) = summary["contacts"]
    assert (contact["step"], contact["robot"], contact["human"], contact["by"]) == \
        (14, 0, 0, "robot")
    assert contact["robot_approach"] == pytest.approx(0.25, abs=1e-9)  # 5 steps of 5 cm
    assert contact["human_approach"] == pytest.approx(0.0, abs=1e-12)
    human_failures = [f for f in summary["failures"] if f["kind"] == "human"]
    assert [(f["step"], f["robot"], f["other"]) for f in human_failures] == [(14, 0, 0)]


def test_a_person_who_walks_into_a_standing_robot_moved_into_it(tmp_path):
    # person at 2.07 m walking at 1 m/s straight at a robot that stands at 0: distance
    # 2.07 - 0.1 k, touching from k = 18 (0.25 m); it walks through (walkers do not avoid)
    summary = _drive(_scene([0.0, 0.0], [2.07, 0.0, 3.141592653589793], speed=1.0),
                     [0.0, 0.0], tmp_path)
    (contact,) = summary["contacts"]  # one episode, not one entry per step of it
    assert (contact["step"], contact["by"]) == (18, "human")
    assert contact["robot_approach"] == 0.0
    assert contact["present_for"] == pytest.approx(1.8, abs=1e-9)  # there from step 0
    assert contact["human_approach"] == pytest.approx(0.5, abs=1e-9)
    # proxemics over the 21 recorded steps: within 1.2 m at k = 9..20, within 0.45 m at 17..20
    p = summary["proxemics"]
    assert p["robot_steps"] == 21
    assert p["personal"] == pytest.approx(12 / 21, abs=1e-12)
    assert p["intimate"] == pytest.approx(4 / 21, abs=1e-12)


def test_a_robot_that_backs_off_or_creeps_was_walked_into(tmp_path):
    """Backing away, or closing in by less than APPROACH_TOL over the 0.5 s, is "human"."""
    walker = [2.07, 0.0, 3.141592653589793]
    backing = _drive(_scene([0.0, 0.0], walker, speed=1.0, duration=3.0), [-0.2, 0.0],
                     tmp_path / "a")
    creep = 0.8 * APPROACH_TOL / 0.5  # [m/s] below the tolerance over the window
    creeping = _drive(_scene([0.0, 0.0], walker, speed=1.0), [creep, 0.0], tmp_path / "b")
    for summary in (backing, creeping):
        assert [c["by"] for c in summary["contacts"]] == ["human"]
    assert backing["contacts"][0]["robot_approach"] == pytest.approx(-0.1, abs=1e-9)


def test_two_episodes_with_the_same_person_are_two_contacts(tmp_path):
    # the robot drives through a standing person and back: out of contact in between
    s = _scene([0.0, 0.0], [1.0, 0.0, 0.0], speed=0.0, duration=6.0)
    sim = Simulation(s)
    sim.add_robot(0, sim.slot_state(0))
    rec = RunRecorder(tmp_path, sim)
    rec.record_state()
    for k in range(s.steps):
        sim.advance({0: [1.0, 0.0] if k < 25 else [-1.0, 0.0]})
        rec.record_state()
    contacts = rec.finish()["contacts"]
    assert [c["by"] for c in contacts] == ["robot", "robot"]
    assert contacts[0]["step"] < contacts[1]["step"]


def test_a_salvaged_folder_has_the_worlds_contacts_and_proxemics(tmp_path):
    s = resolve(scenario_from_dict({
        "name": "crowd-ish", "seed": 1, "dt": 0.1, "duration": 6.0,
        "environment": {"boundary": [[-3, -3], [3, -3], [3, 3], [-3, 3]]},
        "density": {"random_components": 1},
        "robots": {"count": 3, "dynamics": "single_integrator"},
        "controller": {"kind": "baseline"},
        "humans": {"count": 6, "speed": 1.0},
    }, "small.toml"))
    summary = run_inprocess(s, tmp_path, progress=False)
    assert summary["proxemics"]["personal"] > 0.0  # a crowded room: people come close
    (tmp_path / "summary.json").unlink()
    salvaged = salvage_run(tmp_path, s, "killed", "lockstep")
    assert salvaged["steps"] == s.steps
    assert salvaged["contacts"] == summary["contacts"]
    assert salvaged["proxemics"] == summary["proxemics"]
    assert json.loads((tmp_path / "summary.json").read_text())["contacts"] == summary["contacts"]


def test_a_person_who_appears_beside_a_moving_robot_is_measured_from_where_they_appeared():
    """A recorded track can begin next to a robot: the robot's motion before the person was
    there is not a move into them; from their first step on, it is."""
    log = ContactLog(robot_radius=0.1, human_radius=0.25, dt=0.1)
    for k in range(10):  # the robot drives +x at 1 m/s; nobody there
        log.update(k, [0], [[0.1 * k, 0.0]], [], np.zeros((0, 2)))
    log.update(10, [0], [[1.0, 0.0]], [7], [[1.2, 0.0]])  # appears 0.2 m ahead: in contact
    # another appears standing at (1.6, 0.1) at step 11 (0.51 m away) and is reached at step 13
    for k in range(11, 14):
        log.update(k, [0], [[0.1 * k, 0.0]], [7, 8], [[0.1 * k + 0.2, 0.0], [1.6, 0.1]])
    first, second = log.contacts
    assert (first["step"], first["human"], first["by"]) == (10, 7, "human")
    assert first["robot_approach"] == 0.0
    assert (second["step"], second["human"], second["by"]) == (13, 8, "robot")
    # the 0.2 m driven since step 11 (not the 0.5 m of the window), along the unit gap
    assert second["robot_approach"] == pytest.approx(0.2 * 0.3 / np.hypot(0.3, 0.1), abs=1e-9)
    # how long each had been in the run: 0 s (appeared touching), 0.2 s (steps 11 to 13)
    assert first["present_for"] == 0.0
    assert second["present_for"] == pytest.approx(0.2, abs=1e-12)
