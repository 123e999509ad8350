"""The contract's key expressions and the drop counter of invalid messages."""

from __future__ import annotations

import logging
import threading

import numpy as np
import pytest
import zenoh

from hmpcc.contract import protocol as p

# -- keys --------------------------------------------------------------------------------------


@pytest.mark.parametrize("run", ["default", "exp-1.a_b", "X"])
def test_keys_parse_ids_back(run):
    k = p.keys(run)
    for rid in (0, 7, 123456):
        for key, kind in (
            (k.sense(rid), "sense"),
            (k.cmd(rid), "cmd"),
            (k.robot_control(rid), "robot_control"),
            (k.alive_robot(rid), "alive_robot"),
        ):
            assert key.startswith(f"hmpcc/{run}/")
            assert p.parse_robot_id(key) == rid
            assert p.parse_robot_id(key, run=run) == rid
            assert p.parse_robot_id(key, run=run + "x") is None
            assert p.key_kind(key) == kind
            zenoh.KeyExpr(key)  # a valid concrete key expression
    for key, kind in (
        (k.state, "state"),
        (k.metrics, "metrics"),
        (k.map, "map"),
        (k.join, "join"),
        (k.world_control, "world_control"),
        (k.alive_world, "alive_world"),
    ):
        assert p.parse_robot_id(key) is None and p.key_kind(key) == kind
    assert k.sense(3) == f"hmpcc/{run}/robot/3/sense"
    assert k.alive_robot(3) == f"hmpcc/{run}/alive/robot/3"
    assert k.world_control == f"hmpcc/{run}/world/control"


def test_wildcards_match_what_they_should():
    k, other = p.keys("a"), p.keys("b")
    cmd_any, alive_any, everything = (
        zenoh.KeyExpr(x) for x in (k.cmd_any, k.alive_robot_any, k.all)
    )
    assert cmd_any.includes(k.cmd(5)) and cmd_any.includes(k.cmd(0))
    assert not cmd_any.includes(k.sense(5)) and not cmd_any.includes(other.cmd(5))
    assert alive_any.includes(k.alive_robot(2)) and not alive_any.includes(k.alive_world)
    for key in (k.sense(1), k.cmd(1), k.state, k.join, k.alive_world, k.alive_robot(9)):
        assert everything.includes(key) and not zenoh.KeyExpr(other.all).includes(key)
    assert p.parse_robot_id(k.cmd_any) is None and p.key_kind(k.cmd_any) is None


def test_bad_keys_and_ids():
    for key in (
        "hmpcc/default/robot/07/cmd",
        "hmpcc/default/robot/-1/cmd",
        "hmpcc/default/robot/x/cmd",
        "hmpcc/default/robot/1/other",
        "other/default/robot/1/cmd",
        "hmpcc/default/robot/1/cmd/extra",
        "hmpcc/default/robot//cmd",
        "hmpcc/default/robot/+1/cmd",
        "hmpcc/default",
        "hmpcc/default/alive/robot/1/x",
        "hmpcc/default/robot/99999999999999999999/cmd",
        "hmpcc/a b/robot/1/cmd",
        "",
    ):
        assert p.parse_robot_id(key) is None, key
        assert p.key_kind(key) is None, key
    for run in ("", "a/b", "a*", "a b", "$x", "x" * 65, 3):
        with pytest.raises(ValueError):
            p.keys(run)
    for rid in (-1, True, 1.0, "1", None):
        with pytest.raises(ValueError):
            p.keys().sense(rid)
    assert p.keys().cmd(np.int64(4)) == "hmpcc/default/robot/4/cmd"


# -- DropCounter -------------------------------------------------------------------------------


def test_drop_counter_counts_and_logs_once_per_n(caplog):
    log = logging.getLogger("test.drops")
    drops = p.DropCounter(log, every=100)
    err = None
    try:
        p.decode_command(b"\xc1")
    except p.ProtocolError as e:
        err = e
    with caplog.at_level(logging.WARNING, logger="test.drops"):
        for _ in range(250):
            drops.drop(err, "hmpcc/x/robot/1/cmd")
        for _ in range(3):
            drops.drop("late")
    assert drops.counts == {"not msgpack": 250, "late": 3}
    assert drops.total == 253
    messages = [r.getMessage() for r in caplog.records if r.name == "test.drops"]
    assert sum("not msgpack" in m for m in messages) == 3  # the 1st, 101st and 201st
    assert sum("late" in m for m in messages) == 1
    with pytest.raises(ValueError):
        p.DropCounter(every=0)


def test_drop_counter_is_thread_safe():
    drops = p.DropCounter(logging.getLogger("test.drops.threads"), every=10**9)
    threads = [
        threading.Thread(target=lambda: [drops.drop("r") for _ in range(2000)]) for _ in range(4)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert drops.counts == {"r": 8000}


def test_drop_counter_decodes_or_counts_the_drop():
    drops = p.DropCounter(logging.getLogger("test.drops.decoded"))
    good = p.encode(p.Control(op="stop"))
    assert drops.decoded(p.decode_control, good, "k").op == "stop"
    assert drops.decoded(p.decode_control, b"\xc1", "k") is None  # 0xc1: never msgpack
    assert drops.decoded(p.decode_control, p.encode(p.Metrics(
        step=0, t=0.0, H=0.0, E=0.0, Hr=0.0, min_robot_robot=1.0, min_robot_human=1.0,
        min_robot_obstacle=1.0, success=True, safe=True, failures=())), "k") is None
    assert drops.total == 2
