"""The escape oracle: reachability with perfect foresight says which conflicts had an escape."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
from escape_oracle import CrowdPaths, escapable, every_robot_escapes  # noqa: E402

BOX = [[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]]
DT, SPEED, DS = 0.1, 1.5, 0.5


def ring(n: int, r0: float, speed: float, steps: int, skip=()) -> np.ndarray:
    """(steps, n, 2): n people on a circle about the origin closing in at ``speed``; the
    indices in ``skip`` are left out of the run (NaN)."""
    angles = 2 * np.pi * np.arange(n) / n
    r = np.maximum(r0 - speed * DT * np.arange(steps), 0.0)
    xy = np.stack([r[:, None] * np.cos(angles), r[:, None] * np.sin(angles)], axis=-1)
    xy[:, list(skip)] = np.nan
    return xy


def solve(people, start=(0.0, 0.0), obstacles=()):
    return escapable(start, people, BOX, obstacles, speed=SPEED, dt=DT, safety_distance=DS,
                     radius=0.1)


def test_a_closing_ring_traps_the_robot_when_it_must_and_only_then():
    # 16 people from 3 m at 1 m/s: the gaps (under 2 D_s wide) close before the robot gets
    # there, so it is caught in the middle when the ring shrinks to D_s, at 2.5 s
    assert solve(ring(16, 3.0, 1.0, 40)) == pytest.approx(2.5, abs=0.15)
    # one person fewer, on the robot's axis: a gap it reaches in time
    assert solve(ring(16, 3.0, 1.0, 40, skip=[0])) is None
    # nobody: nothing to escape
    assert solve(ring(16, 3.0, 1.0, 40, skip=range(16))) is None


def test_a_person_on_the_start_is_lost_at_once_and_walls_count():
    assert solve(np.zeros((5, 1, 2))) == 0.0
    # a person coming along the wall at a robot in the corner, the corner walled in by
    # obstacles within 2 D_s of it: no way out
    corner = (-4.8, -4.8)
    walker = np.stack([np.linspace(0.0, -4.8, 50), np.full(50, -4.8)], axis=1)[:, None]
    walls = ([[-4.0, -5.0], [-3.9, -5.0], [-3.9, -3.9], [-4.0, -3.9]],
             [[-5.0, -4.0], [-3.9, -4.0], [-3.9, -3.9], [-5.0, -3.9]])
    assert solve(walker, corner) is None  # the open corner: it steps out in time
    assert solve(walker, corner, walls) is not None


def test_every_case_of_the_battery_has_an_escape():
    """conflict_cases promises an escape within the robot's limits in every case: an ideal
    single integrator that knew the walkers' paths keeps outside D_s in each (robots alone)."""
    from hmpcc.contract.scenario import resolve, scenario_from_dict
    from hmpcc_launch.inprocess import run_inprocess

    from .conflict_cases import CASES, SAFETY_DISTANCE, scenario_table

    for case in CASES:
        s = resolve(scenario_from_dict(scenario_table(case, "single_integrator", 0.1,
                                                      "baseline"), case.name))
        crowd = CrowdPaths()
        run_inprocess(s, None, progress=False, observe=crowd)
        assert crowd.people.shape == (s.steps + 1, len(case.walkers), 2)
        assert s.controller.safety_distance == SAFETY_DISTANCE
        assert every_robot_escapes(s, case.robots, crowd.people, SPEED), case.name


def test_the_command_line_judges_a_runs_contacts_from_before_them(tmp_path, capsys):
    # the baseline standing between two walkers (the pincer): touched at 2.9 s by both; at the
    # contact it is lost, 2 s before it could have stepped aside; bench_humans' column counts
    # the run contact-free but for the unavoidable only from 0 s before
    import escape_oracle

    from hmpcc.contract.scenario import resolve, scenario_from_dict
    from hmpcc_launch.inprocess import run_inprocess

    from .conflict_cases import CASES, scenario_table

    pincer = next(c for c in CASES if c.name == "pincer")
    s = resolve(scenario_from_dict(scenario_table(pincer, "single_integrator", 0.1,
                                                  "baseline")))
    run = tmp_path / "runs" / "pincer"
    summary = run_inprocess(s, run, progress=False)
    assert len(summary["contacts"]) == 2
    assert escape_oracle.main([str(tmp_path / "runs"), "--lead", "0", "2",
                               "--intrusions"]) == 0
    out = capsys.readouterr().out
    assert "contacts: 0 of 2 escapable for an ideal robot starting 0 s before" in out
    assert "contacts: 2 of 2 escapable for an ideal robot starting 2 s before" in out
    assert "intrusions: 2 of 2 escapable for an ideal robot starting 2 s before" in out
    assert "runs with one: 1, 0 with one so escapable (1 of 1 free" in out
    assert "runs with one: 1, 1 with one so escapable (0 of 1 free" in out
    with pytest.raises(SystemExit):  # no run folder: an error that says so
        escape_oracle.main([str(tmp_path / "nothing")])
    # what bench_humans' oracle column counts: lost from the contact on, escapable from 2 s
    assert escape_oracle.free_but_unavoidable(run, lead=0.0)
    assert not escape_oracle.free_but_unavoidable(run, lead=2.0)
    import bench_humans

    rows = [{"population": "walkers", "noise": "0.0", "occlusion": "False",
             "controller": "baseline", "contacts": n, "run_dir": str(run)} for n in ("2", "0")]
    with open(tmp_path / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    assert bench_humans.unavoidable_counts(tmp_path) == {("walkers", 0.0, False, "baseline"): 1}


def test_a_folder_that_cannot_be_read_is_skipped_with_a_reason(tmp_path, capsys):
    import escape_oracle

    bad = tmp_path / "cut-short"
    bad.mkdir()
    (bad / "summary.json").write_text('{"contacts": [{"step": 3, "robot": 0, "human": 1}]}')
    assert escape_oracle.main([str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    assert "skipped, cannot read it" in err and "scenario.toml" in err
    assert "0 runs (1 more skipped)" in out
