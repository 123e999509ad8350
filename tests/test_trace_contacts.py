"""The contact tracer: it finds the run's own contacts, with what the robot knew before them."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hmpcc.contract.scenario import resolve
from hmpcc.contract.scenario.validate import scenario_from_dict
from hmpcc_launch.inprocess import run_inprocess

from .conflict_cases import CASES, scenario_table, scenario_toml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import trace_contacts  # noqa: E402

STEPS = 5
# the baseline at a wall's end: a walker comes down onto it (two contacts in 5 s)
CASE = next(c for c in CASES if c.name == "wall_end")


def test_the_trace_finds_the_runs_contacts_with_the_steps_before():
    s = resolve(scenario_from_dict(scenario_table(CASE, "single_integrator", 0.1, "baseline")))
    summary = run_inprocess(s, None, progress=False)
    events = trace_contacts.trace(s, STEPS, intrusions=True)
    contacts = [(e.step, e.robot, e.human, e.by) for e in events if e.kind == "contact"]
    assert contacts, "the case should have contacts"
    assert contacts == [(c["step"], c["robot"], c["human"], c["by"]) for c in summary["contacts"]]
    for e in events:
        # the control steps just before the recorded step, oldest first
        assert [r["step"] for r in e.rows] == list(range(e.step - STEPS, e.step))
        assert 0.0 <= e.sensed_for <= e.step * s.dt + 1e-9
        assert e.first_sensed is not None  # no occlusion, in range: sensed from the start
        assert sum(e.sources.values()) == round(trace_contacts.RECENT / s.dt)
        assert set(e.sources) == {"closed_form"}
        assert all(r["people"][e.human]["sensed"] for r in e.rows)
    for step, robot, human, _ in contacts:  # a contact is inside D_s too, entered no later
        assert any(e.kind == "intrusion" and (e.robot, e.human) == (robot, human)
                   and e.step <= step for e in events)
    text = trace_contacts.format_event(events[0], s.dt)
    assert f"robot {events[0].robot}" in text and len(text.splitlines()) == 2 + STEPS


def test_the_command_line_writes_the_events(tmp_path, capsys):
    path = tmp_path / "wall_end.toml"
    path.write_text(scenario_toml(CASE, "single_integrator", 0.1, "baseline"))
    out = tmp_path / "events.json"
    assert trace_contacts.main([str(path), "--steps", "3", "--json", str(out)]) == 0
    events = json.loads(out.read_text())
    assert [e["kind"] for e in events] == ["contact", "contact"]
    assert "2 contacts, 0 entries inside D_s" in capsys.readouterr().out


def test_the_people_near_the_robot_are_kept_with_how_often_they_were_sensed():
    # the baseline between two walkers: each contact has the other walker near
    pincer = next(c for c in CASES if c.name == "pincer")
    s = resolve(scenario_from_dict(scenario_table(pincer, "single_integrator", 0.1,
                                                  "baseline")))
    events = trace_contacts.trace(s, STEPS, near=3.0)
    assert {e.human for e in events if e.kind == "contact"} == {0, 1}
    for e in events:
        other = 1 - e.human
        assert e.others == {other: [STEPS, STEPS]}  # within 3 m and sensed on every step
        assert all(set(r["people"]) == {0, 1} for r in e.rows)
    assert all(e.others == {} for e in trace_contacts.trace(s, STEPS))  # only with `near`
    assert "others near: person" in trace_contacts.format_event(events[0], s.dt)
