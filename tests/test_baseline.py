"""The baseline's repulsion follows the authors' law g(d) / (d - D_s), held beyond D_s's edge."""

import numpy as np
import pytest

from agents.baseline import BaselineLaw
from hmpcc.contract.scenario import ControllerConfig


@pytest.mark.parametrize("d, speed", [(0.6, 9.78), (0.75, 3.48), (1.0, 1.13), (2.1, 0.0)])
def test_repulsion_from_a_human_is_the_authors_law(d, speed):
    law = BaselineLaw(ControllerConfig(kind="baseline"), "single_integrator", [-1.5] * 2, [1.5] * 2,
                      1.5)
    p = np.array([5.0, 5.0])
    v = law.desired_velocity(p, p, (), np.zeros((0, 3)), np.array([[5.0 + d, 5.0]]))
    assert v[1] == 0.0 and v[0] <= 0.0  # straight away from the human
    assert abs(v[0]) == pytest.approx(speed, rel=0.01)


@pytest.mark.parametrize("d", [0.5, 0.3, 0.05])
def test_inside_the_safety_distance_the_repulsion_saturates_the_input_away(d):
    law = BaselineLaw(ControllerConfig(kind="baseline"), "single_integrator", [-1.5] * 2, [1.5] * 2,
                      1.5)
    p = np.array([5.0, 5.0])
    centroid = np.array([7.0, 5.0])  # coverage pulls toward the human
    v = law.desired_velocity(p, centroid, (), np.zeros((0, 3)), np.array([[5.0 + d, 5.0]]))
    assert law.input(p, v)[0] == -1.5
