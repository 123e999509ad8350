"""Real zenoh sessions on tcp/127.0.0.1: one listening peer (the world) and two clients (robots).

Every test gets its own free port; multicast scouting is off (session_config sees to it).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from hmpcc.contract import protocol as p
from hmpcc.contract.messages import Command, SolverStats
from hmpcc.transport.zenoh_io import (
    DEFAULT_ENDPOINT,
    LEASE_MS,
    add_zenoh_args,
    alive_keys,
    config_from_args,
    get_one,
    open_session,
    session_config,
    wait_alive,
)

ROOT = Path(__file__).resolve().parents[1]
PROBE = b"probe"
PATIENCE = 10.0  # [s] bound for things that must happen at all (not a speed requirement)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def conf(c: zenoh.Config, key: str):
    return json.loads(c.get_json(key))


def wait_until(predicate, timeout=PATIENCE, interval=0.01):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


def recv_within(sub, timeout=PATIENCE):
    """The next sample of a channel subscriber (probes skipped), or None after ``timeout`` [s]."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        sample = sub.try_recv()
        if sample is not None and sample.payload.to_bytes() != PROBE:
            return sample
        if sample is None:
            time.sleep(0.002)
    return None


@pytest.fixture
def net():
    """(endpoint, world peer, client a, client b), closed afterwards."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    world = open_session(session_config("peer", listen=[endpoint]))
    a = open_session(session_config("client", connect=[endpoint]))
    b = open_session(session_config("client", connect=[endpoint]))
    yield endpoint, world, a, b
    for s in (b, a, world):
        s.close()


def _synced(publisher_session, sub, key):
    """Put probes until the subscriber's declaration has reached the router; `recv_within`
    skips the probes still in flight."""
    return wait_until(
        lambda: publisher_session.put(key, PROBE) or sub.try_recv() is not None, interval=0.02
    )


# -- configuration -----------------------------------------------------------------------------


def test_session_config_fixes_topology():
    c = session_config("client")
    assert conf(c, "mode") == "client"
    assert conf(c, "connect/endpoints") == [DEFAULT_ENDPOINT]
    assert conf(c, "listen/endpoints") == []
    assert conf(c, "scouting/multicast/enabled") is False
    assert conf(c, "scouting/gossip/enabled") is False
    assert conf(c, "transport/link/tx/lease") == LEASE_MS == 1000
    w = session_config("peer")
    assert conf(w, "listen/endpoints") == [DEFAULT_ENDPOINT] and conf(w, "connect/endpoints") == []
    # a world joining a router listens only where told (never on tcp/[::]:0, zenoh's default)
    w2 = session_config("peer", connect=["tcp/10.0.0.1:7447"])
    assert conf(w2, "listen/endpoints") == [] and conf(w2, "mode") == "peer"
    r = session_config("router", listen=["tcp/0.0.0.0:7448"])
    assert conf(r, "listen/endpoints") == ["tcp/0.0.0.0:7448"] and conf(r, "mode") == "router"
    assert conf(session_config("router"), "listen/endpoints") == [DEFAULT_ENDPOINT]
    assert conf(session_config("client", lease_ms=None), "transport/link/tx/lease") == 10000
    t = session_config("client", connect_timeout_ms=1500)
    assert conf(t, "connect/timeout_ms") == 1500


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mode": "bogus"}, "mode must be"),
        ({"mode": "client", "listen": ["tcp/127.0.0.1:7000"]}, "does not listen"),
        ({"mode": "client", "connect": "tcp/127.0.0.1:7000"}, "not a str"),
        ({"mode": "client", "connect": ["localhost"]}, "tcp/HOST:PORT"),
        ({"mode": "client", "lease_ms": 0}, "lease_ms"),
        ({"mode": "client", "connect_timeout_ms": -5}, "connect_timeout_ms"),
    ],
)
def test_session_config_rejects(kwargs, match):
    with pytest.raises(ValueError, match=match):
        session_config(**kwargs)


def test_config_file_is_the_base(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text(
        textwrap.dedent("""\
        { mode: "peer",
          connect: { endpoints: { client: ["tcp/127.0.0.1:7999"], peer: [] } },
          scouting: { multicast: { enabled: true } },
          transport: { link: { tx: { lease: 3000, batch_size: 32768 } } } }
    """)
    )
    c = session_config("client", config_file=f)
    assert conf(c, "mode") == "client"  # the topology's mode wins over the file's
    assert conf(c, "connect/endpoints") == ["tcp/127.0.0.1:7999"]  # the file's, for clients
    assert conf(c, "transport/link/tx/batch_size") == 32768  # untouched settings survive
    assert conf(c, "scouting/multicast/enabled") is False
    assert conf(c, "transport/link/tx/lease") == 1000
    assert (
        conf(session_config("client", config_file=f, lease_ms=None), "transport/link/tx/lease")
        == 3000
    )
    cli = session_config("client", connect=["tcp/127.0.0.1:7111"], config_file=f)
    assert conf(cli, "connect/endpoints") == ["tcp/127.0.0.1:7111"]  # flags beat the file
    bad = tmp_path / "bad.json5"
    bad.write_text("{ bogus_key: 1 }")
    with pytest.raises(ValueError, match="bad.json5"):
        session_config("client", config_file=bad)
    with pytest.raises(ValueError, match="missing.json5"):
        session_config("client", config_file=tmp_path / "missing.json5")


def test_add_zenoh_args():
    parser = argparse.ArgumentParser()
    add_zenoh_args(parser)
    args = parser.parse_args(
        [
            "-e",
            "tcp/127.0.0.1:1",
            "--connect",
            "tcp/127.0.0.1:2",
            "-l",
            "tcp/127.0.0.1:3",
            "-c",
            "f.json5",
        ]
    )
    assert args.connect == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert args.listen == ["tcp/127.0.0.1:3"] and args.config == "f.json5"
    none = parser.parse_args([])
    assert none.connect is None and none.listen is None and none.config is None
    assert conf(config_from_args(none, "client"), "connect/endpoints") == [DEFAULT_ENDPOINT]
    assert conf(config_from_args(none, "peer"), "listen/endpoints") == [DEFAULT_ENDPOINT]
    with pytest.raises(SystemExit):  # the topology fixes the mode: there is no flag for it
        parser.parse_args(["--mode", "peer"])


def test_open_session_says_where_nothing_listens():
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nobody listens here
    with pytest.raises(ConnectionError, match=endpoint.replace(".", r"\.")):
        open_session(session_config("client", connect=[endpoint]))


# -- traffic -----------------------------------------------------------------------------------


def test_pubsub_between_clients_through_the_listener(net):
    _, world, a, b = net
    k = p.keys("ps")
    sub = b.declare_subscriber(k.cmd_any, zenoh.handlers.FifoChannel(1000))
    assert _synced(a, sub, k.cmd(9))
    rng = np.random.default_rng(3)
    sent = []
    for i in range(50):
        cmd = Command(
            robot=i % 3,
            step=i,
            u=rng.normal(size=2),
            plan=rng.normal(size=(10, 2)),
            prediction_ids=np.array([1]),
            prediction_means=rng.normal(size=(1, 10, 2)),
            prediction_covs=rng.normal(size=(1, 10, 2, 2)),
            stats=SolverStats(solve_ms=float(i)),
        )
        sent.append(cmd)
        a.put(k.cmd(cmd.robot), p.encode_command(cmd))
    for cmd in sent:  # all of them, in order, bit for bit
        sample = recv_within(sub)
        assert sample is not None and str(sample.key_expr) == k.cmd(cmd.robot)
        back = p.decode_command(sample.payload.to_bytes())
        assert back.step == cmd.step and back.u.tobytes() == cmd.u.tobytes()
        assert back.prediction_covs.tobytes() == cmd.prediction_covs.tobytes()
    # and the world (the listening peer) reaches a client, as `sense` does
    sense = a.declare_subscriber(k.sense(0), zenoh.handlers.FifoChannel(10))
    assert _synced(world, sense, k.sense(0))
    world.put(k.sense(0), b"view")
    assert recv_within(sense).payload.to_bytes() == b"view"


def test_liveliness_token_of_a_client_is_seen_by_another(net):
    endpoint, _, a, b = net
    k = p.keys("lv")
    # c watches with a subscriber (as the world does); b only queries (as `launch.py list` does):
    # a client that mixes both sees its liveliness gets come back empty now and then (zenoh 1.10)
    with open_session(session_config("client", connect=[endpoint])) as c:
        events = c.liveliness().declare_subscriber(
            k.alive_robot_any, zenoh.handlers.FifoChannel(10), history=True
        )
        with a.liveliness().declare_token(k.alive_robot(3)):
            assert wait_alive(b, k.alive_robot(3), PATIENCE)
            assert alive_keys(b, k.alive_robot_any) == [k.alive_robot(3)]
            put = recv_within(events)
            assert put.kind == zenoh.SampleKind.PUT and p.parse_robot_id(str(put.key_expr)) == 3
        gone = recv_within(events)  # leaving the with block undeclares the token
        assert gone is not None and gone.kind == zenoh.SampleKind.DELETE
        assert str(gone.key_expr) == k.alive_robot(3)
    assert wait_until(lambda: alive_keys(b, k.alive_robot_any) == [])
    assert wait_alive(b, k.alive_robot(4), 0.3) is False


def test_a_killed_process_loses_its_token(net):
    endpoint, _, _, b = net
    k = p.keys("kill")
    events = b.liveliness().declare_subscriber(
        k.alive_robot_any, zenoh.handlers.FifoChannel(10), history=True
    )
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from hmpcc.transport.zenoh_io import open_session, session_config
        s = open_session(session_config("client", connect=[{endpoint!r}]))
        token = s.liveliness().declare_token({k.alive_robot(5)!r})
        print("ready", flush=True)
        time.sleep(60)
    """)
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        put = recv_within(events)
        assert put.kind == zenoh.SampleKind.PUT and str(put.key_expr) == k.alive_robot(5)
        os.kill(child.pid, signal.SIGKILL)
        gone = recv_within(events)
        assert gone is not None and gone.kind == zenoh.SampleKind.DELETE
    finally:
        child.kill()
        child.wait()


def test_a_queryable_answers_a_get(net):
    _, world, a, _ = net
    k = p.keys("q")
    spec_like = p.ErrorReply("unused")
    seen = []

    def on_join(query: zenoh.Query) -> None:
        req = p.decode_join_request(query.payload.to_bytes())
        seen.append(req.host)
        if req.at is None:
            query.reply(k.join, p.encode_join_reply(p.ErrorReply("no free pose")))
        else:
            query.reply(k.join, p.encode(p.Control("kill", robot=int(req.at[0]))))

    with world.declare_queryable(k.join, on_join):
        got = get_one(a, k.join, p.encode_join_request(p.JoinRequest(np.array([7.0, 1.0]), "h1")))
        assert p.decode_control(got) == p.Control("kill", robot=7)
        refusal = p.decode_join_reply(get_one(a, k.join, p.encode_join_request(p.JoinRequest())))
        assert refusal == p.ErrorReply("no free pose")
        assert seen == ["h1", ""]
    with world.declare_queryable(k.map, lambda q: q.reply_err(p.encode(spec_like))):
        assert get_one(a, k.map, timeout=2.0) is None  # an error reply is not an answer


def _returns_within(fn, limit):
    out = []
    t = threading.Thread(target=lambda: out.append(fn()), daemon=True)
    t.start()
    t.join(limit)
    assert not t.is_alive(), "the call hung"
    return out[0]


def test_get_with_nothing_answering_returns_none(net):
    _, world, a, _ = net
    k = p.keys("none")
    assert _returns_within(lambda: get_one(a, k.map, timeout=0.5), 0.5 + PATIENCE) is None
    held = []  # a queryable that takes queries and never answers
    with world.declare_queryable(k.join, held.append):
        assert _returns_within(lambda: get_one(a, k.join, timeout=0.5), 0.5 + PATIENCE) is None
        assert len(held) == 1
        for q in held:
            q.drop()


def test_clients_have_no_link_to_each_other(net):
    endpoint, world, a, b = net
    k = p.keys("topo")
    # traffic in every direction first, so that any lazily opened link would exist by now
    sub = b.declare_subscriber(k.state, zenoh.handlers.FifoChannel(100))
    assert _synced(a, sub, k.state)
    with a.liveliness().declare_token(k.alive_robot(1)):
        assert wait_alive(b, k.alive_robot(1), PATIENCE)
        wz = str(world.zid())
        for me, other in ((a, b), (b, a)):
            assert [str(z) for z in me.info.peers_zid()] == [wz]
            assert me.info.routers_zid() == []
            links = me.info.links()
            assert len(links) == 1 and str(links[0].zid) == wz and links[0].dst == endpoint
            assert str(other.zid()) not in {str(t.zid) for t in me.info.transports()}
        clients = {str(t.zid): t.whatami for t in world.info.transports()}
        assert clients == {str(a.zid()): zenoh.WhatAmI.CLIENT, str(b.zid()): zenoh.WhatAmI.CLIENT}


def test_peers_with_gossip_do_link_directly():
    """The control for the test above: its check detects a robot-to-robot link when there is one
    (peer mode, gossip on, each listening on loopback)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"

    def peer(connect=(), listen=()):
        c = zenoh.Config()
        c.insert_json5("mode", '"peer"')
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
        c.insert_json5("scouting/multicast/enabled", "false")
        return zenoh.open(c)

    with (
        peer(listen=[endpoint]),
        peer([endpoint], ["tcp/127.0.0.1:0"]) as a,
        peer([endpoint], ["tcp/127.0.0.1:0"]) as b,
    ):
        assert wait_until(lambda: str(b.zid()) in {str(z) for z in a.info.peers_zid()})
        assert len(a.info.links()) >= 2


def test_helpers_leave_nothing_that_hangs_exit(net):
    """A callback subscriber left declared hangs interpreter exit in zenoh 1.10; the helpers
    undeclare theirs, so a process that uses them and never closes its session still exits."""
    endpoint, world, _, _ = net
    k = p.keys("exit")
    with world.liveliness().declare_token(k.alive_world):
        script = textwrap.dedent(f"""
            import sys
            sys.path.insert(0, {str(ROOT)!r})
            from hmpcc.transport.zenoh_io import (alive_keys, get_one, open_session,
                                                  session_config, wait_alive)
            s = open_session(session_config("client", connect=[{endpoint!r}]))
            print(wait_alive(s, {k.alive_world!r}, 10.0), alive_keys(s, {k.alive_world!r}),
                  get_one(s, {k.map!r}, timeout=0.2))
        """)
        done = subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, timeout=60
        )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", f"['{k.alive_world}']", "None"]
