"""The wire format is pinned: one instance of every message type encodes to recorded bytes.

The bytes in ``wire_bytes.json`` were recorded from the encoders as they stood before the codec
became table-driven (schema v2); any change to a key, a key's order, a scalar's msgpack type
or an array's layout shows up here as a different payload.  The instances cover the encoders'
coercions too: numpy scalars, Python lists, empty arrays reshaped to (0, 2), ``solve_ms=None``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hmpcc.contract import protocol as p
from hmpcc.contract.messages import Command, Failure, RobotSpec, SensedView, SolverStats
from hmpcc.contract.scenario import ControllerConfig

GOLDEN = Path(__file__).with_name("wire_bytes.json")

# a controller table unlike the defaults in every kind of field (str, int, float)
CONTROLLER = ControllerConfig(
    kind="baseline",
    horizon=8,
    alpha=0.05,
    safety_distance=0.45,
    sqp_iterations=2,
    predictor="static",
    human_cov0=0.2,
    max_humans=4,
    late_ticks=5,
)
TRICKY = [0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, math.pi, 0.1]


def golden_messages(controller) -> dict:
    """name -> message, deterministic; ``controller`` is what RobotSpec.controller holds."""
    spec = RobotSpec(
        dt=0.1,
        boundary=np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 8.0], [0.0, 8.0]]),
        density_weights=np.array([0.7, 0.3]),
        density_means=np.array([[2.5, 3.0], [7.0, -0.0]]),
        density_covs=np.array([[[1.0, 0.1], [0.1, 1.0]], [[0.5, 0.0], [0.0, 0.25]]]),
        dynamics="unicycle",
        sensing_range=4.0,
        radius=0.15,
        u_min=np.array([-1.5, -2.0]),
        u_max=np.array([1.5, 2.0]),
        v_max=1.5,
        controller=controller,
        realtime=True,
    )
    stats = SolverStats(
        status="solved",
        iterations=3,
        qp_iterations=57,
        solve_ms=2.5,
        slack=1e-7,
        fallback=False,
        timings={"cell": 0.3, "qp": 1.25},
    )
    T = 3
    return {
        "sense": SensedView(
            robot=3,
            step=41,
            t=4.1,
            state=np.array(TRICKY[:4]),
            neighbor_ids=np.array([0, 5]),
            neighbors=np.array([[1.0, 2.0], [3.5, -4.25]]),
            human_ids=np.array([2, 9, 11]),
            humans=np.array([[0.5, 0.5], [1.5, 2.5], TRICKY[4:6]]),
            obstacle_ids=np.array([4, 7]),
            obstacles=(
                np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]),
                np.array([[2.0, 2.0], [3.0, 2.0], [2.5, 3.0]]),
            ),
            circles=np.array([[7.0, 7.0, 0.3]]),
        ),
        "sense_lists": SensedView(  # Python values and numpy scalars, coerced by the encoder
            robot=np.int64(2),
            step=np.int32(1),
            t=np.float64(0.1),
            state=[1, 2],
            neighbor_ids=[4],
            neighbors=[[1, 1]],
            human_ids=[],
            humans=[],
            obstacle_ids=[],
            obstacles=(),
            circles=[],
        ),
        "cmd": Command(
            robot=3,
            step=41,
            u=np.array([0.25, -0.0]),
            plan=np.arange(2.0 * T).reshape(T, 2) / 3.0,
            prediction_ids=np.array([2, 9]),
            prediction_means=np.arange(2.0 * T * 2).reshape(2, T, 2) * 0.1,
            prediction_covs=np.tile(np.array([[0.1, 0.01], [0.01, 0.2]]), (2, T, 1, 1)),
            stats=stats,
        ),
        "cmd_baseline": Command(
            robot=1,
            step=0,
            u=np.array([0.0, 1.5]),
            plan=np.zeros((0, 2)),
            prediction_ids=np.zeros(0, int),
            prediction_means=np.zeros((0, 0, 2)),
            prediction_covs=np.zeros((0, 0, 2, 2)),
            stats=SolverStats(status="closed_form", fallback=True),
        ),
        "map": spec,
        "join_request_any": p.JoinRequest(),
        "join_request_pose": p.JoinRequest(at=np.array([1.5, 2.5, -0.0]), host="host-a"),
        "join_reply": p.JoinReply(robot=6, state=np.array([1.0, 2.0, 0.5]), spec=spec),
        "error": p.ErrorReply("no free pose within 100 tries"),
        "state": p.WorldState(
            step=12,
            t=1.2,
            robot_ids=np.array([0, 1, 4]),
            robot_states=np.arange(9.0).reshape(3, 3),
            human_ids=np.array([0, 1]),
            humans=np.array([[1.0, 1.0], [2.0, 3.0]]),
            human_headings=np.array([math.pi, -0.5]),
            solve_ms=np.array([1.25, -1.0, 3.5]),
        ),
        "state_no_solve_ms": p.WorldState(
            step=0,
            t=0.0,
            robot_ids=np.array([2]),
            robot_states=np.array([[1.0, 2.0, 0.0]]),
            human_ids=np.zeros(0, int),
            humans=[],
            human_headings=np.zeros(0),
        ),
        "metrics": p.Metrics(
            step=12,
            t=1.2,
            H=-3.25,
            E=0.875,
            Hr=-4.0,
            min_robot_robot=0.5,
            min_robot_human=math.inf,
            min_robot_obstacle=0.05,
            success=False,
            safe=False,
            failures=(Failure(3, 1, "obstacle", -1), Failure(7, 2, "human", 4)),
        ),
        "control_kill": p.Control("kill", robot=4),
        "control_stop": p.Control("stop"),
        # fields added later, left out at their defaults (so the cases above kept their bytes)
        "cmd_dropped": Command(
            robot=2,
            step=7,
            u=np.array([0.5, -0.25]),
            plan=np.zeros((0, 2)),
            prediction_ids=np.zeros(0, int),
            prediction_means=np.zeros((0, 0, 2)),
            prediction_covs=np.zeros((0, 0, 2, 2)),
            stats=SolverStats(
                status="closed_form",
                dropped={"sense: step too far ahead": 2, "sense.state: wrong shape": 1},
            ),
        ),
        "error_retry": p.ErrorReply("every slot of the scenario is reserved", retry=True),
        "control_dropped": p.Control("dropped", robot=2),
    }


def test_every_message_type_is_pinned():
    names = {type(m).__name__ for m in golden_messages(CONTROLLER).values()}
    assert names == {
        "SensedView",
        "Command",
        "RobotSpec",
        "JoinRequest",
        "JoinReply",
        "ErrorReply",
        "WorldState",
        "Metrics",
        "Control",
    }
    assert set(json.loads(GOLDEN.read_text())) == set(golden_messages(CONTROLLER))


@pytest.mark.parametrize("name", sorted(golden_messages(CONTROLLER)))
def test_bytes_are_those_recorded(name):
    recorded = bytes.fromhex(json.loads(GOLDEN.read_text())[name])
    msg = golden_messages(CONTROLLER)[name]
    assert p.encode(msg) == recorded
    assert p.encode(p.decode(recorded)) == recorded  # decode then encode changes no byte


def test_a_field_added_later_is_left_out_at_its_default_and_read_back_when_absent():
    msgs = golden_messages(CONTROLLER)
    old = msgs["cmd_baseline"]
    assert b"dropped" not in p.encode(old) and b"retry" not in p.encode(msgs["error"])
    assert p.decode(p.encode(old)).stats.dropped == {}
    assert p.decode(p.encode(msgs["error"])).retry is False
    new = p.decode(p.encode(msgs["cmd_dropped"]))
    assert new.stats.dropped == {"sense: step too far ahead": 2, "sense.state: wrong shape": 1}
    assert p.decode(p.encode(msgs["error_retry"])).retry is True
