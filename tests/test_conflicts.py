"""The conflict battery: a walker comes at a robot stopped in an awkward place; it must step aside.

Every case x dynamics x alpha in {0.1, 0.01} runs in-process to its end (the cases are in
`conflict_cases.py`). Each asserts no contact and a closest distance outside D_s: all of these
cases have an escape within the robot's limits (walkers at 1 m/s, robots up to 1.5 m/s, the
walker at least 3 m off at the start), so physics never forces an intrusion here. A smaller
alpha is more conservative, and must never make the robot less safe.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from hmpcc.contract.scenario import resolve, scenario_from_dict
from hmpcc_launch.inprocess import run_inprocess

from .conflict_cases import CASES, scenario_table, variant

CONTACT = 0.1 + 0.25  # [m] robot radius + walker radius
SAFETY_DISTANCE = 0.5  # [m] D_s of every case
TOLERANCE = 1e-3  # [m] the solver's tolerance on D_s
DYNAMICS = ("unicycle", "single_integrator", "double_integrator")
ALPHAS = (0.1, 0.01)

_results: dict[tuple, float] = {}


def closest(case, dynamics: str, alpha: float, safety: str | None = None,
            escape: str | None = None) -> float:
    """The run's closest robot-walker distance [m] (memoized: the monotonicity test reuses it);
    ``safety``, ``escape``: the `controller.safety` and `controller.escape` modes (None: the
    defaults)."""
    key = (case.name, case.robots, case.walkers, dynamics, alpha, safety, escape)
    if key not in _results:
        logging.disable(logging.WARNING)
        try:
            table = scenario_table(case, dynamics, alpha, safety=safety, escape=escape)
            s = resolve(scenario_from_dict(table, case.name))
            summary = run_inprocess(s, None, progress=False)
        finally:
            logging.disable(logging.NOTSET)
        assert summary["success"] or all(f["kind"] == "human" for f in summary["failures"]), \
            summary["failures"]
        _results[key] = summary["min_distances"]["robot_human"]
    return _results[key]


@pytest.mark.parametrize("alpha", ALPHAS)
@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_robot_steps_aside(case, dynamics, alpha):
    d = closest(case, dynamics, alpha)
    assert d > CONTACT, f"{case.why}: contact at {d:.3f} m"
    assert d >= SAFETY_DISTANCE - TOLERANCE, f"{case.why}: inside D_s, {d:.3f} m"


@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_a_smaller_alpha_is_never_less_safe(case, dynamics):
    """Safety classes are monotone in alpha: whatever 0.1 keeps outside D_s, 0.01 keeps too."""
    loose, strict = closest(case, dynamics, 0.1), closest(case, dynamics, 0.01)
    if loose >= SAFETY_DISTANCE - TOLERANCE:
        assert strict >= SAFETY_DISTANCE - TOLERANCE, (loose, strict)
    assert strict > CONTACT or loose <= CONTACT, (loose, strict)


# (variant index, spread): a wide perturbation of each case (the benchmark runs many more)
VARIANTS = ((0, 2.5),)


@pytest.mark.parametrize("alpha", ALPHAS)
@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize("shaken", VARIANTS, ids=[f"v{i}x{s:g}" for i, s in VARIANTS])
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_perturbed_conflicts_are_kept_safe(case, shaken, dynamics, alpha):
    moved = variant(case, *shaken)
    assert moved.robots != case.robots and moved.walkers != case.walkers
    d = closest(moved, dynamics, alpha)
    assert d > CONTACT, f"{case.why} (perturbed {shaken}): contact at {d:.3f} m"
    assert d >= SAFETY_DISTANCE - TOLERANCE, f"{case.why} (perturbed {shaken}): {d:.3f} m"


@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_the_contingency_stage_steps_aside_too(case, dynamics):
    """`controller.safety = "contingency"` (evasive backups, the last plan and backup kept as a
    candidate) keeps every case of the battery outside D_s as well (alpha 0.1)."""
    d = closest(case, dynamics, 0.1, "contingency")
    assert d > CONTACT, f"{case.why}: contact at {d:.3f} m"
    assert d >= SAFETY_DISTANCE - TOLERANCE, f"{case.why}: inside D_s, {d:.3f} m"


@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_escapes_that_steer_away_step_aside_too(case, dynamics):
    """`controller.escape = "away"` (the safest manoeuvre's escape solve steers to where that
    manoeuvre ends, not back to the cell's centroid) keeps every case outside D_s as well
    (alpha 0.01, where it changes most)."""
    d = closest(case, dynamics, 0.01, escape="away")
    assert d > CONTACT, f"{case.why}: contact at {d:.3f} m"
    assert d >= SAFETY_DISTANCE - TOLERANCE, f"{case.why}: inside D_s, {d:.3f} m"


@pytest.mark.parametrize("name", ["corner", "wall_end"])
def test_escapes_that_steer_away_change_the_escape_solves_alone(name):
    """The away mode acts through the stage's escape solves: its run follows the default's
    until the stage first flies an escape solve (to within OSQP's tolerance: escape solves that
    do not fly still leave the solver's warm start), and departs from it after that, so the
    battery above really ran the mode."""
    case = next(c for c in CASES if c.name == name)
    runs = {}
    for escape in ("coverage", "away"):
        steps: list = []
        s = resolve(scenario_from_dict(scenario_table(case, "unicycle", 0.01, escape=escape),
                                       case.name))
        run_inprocess(s, None, progress=False,
                      observe=lambda st, steps=steps: steps.append(st.commands[0]))
        runs[escape] = steps
    gap = [float(np.abs(a.u - b.u).max())
           for a, b in zip(runs["coverage"], runs["away"], strict=True)]
    first_escape = next(k for k, c in enumerate(runs["away"]) if "(escape)" in c.stats.status)
    assert max(gap[:first_escape], default=0.0) < 0.01  # [m/s, rad/s]
    assert max(gap[first_escape:]) > 0.5
