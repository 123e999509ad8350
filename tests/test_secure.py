"""The secure fleet mode: `launch.py certs DIR` and `--secure DIR` (docs/design.md §8).

Real certificates, real TLS sessions, real world and robot processes: a client without a fleet
certificate cannot open a session, a robot certificate's control messages never arrive, and a
secure lockstep run equals the in-process run byte for byte.
"""

import json
import os
import shutil
import stat
import threading
import time
from types import SimpleNamespace

import pytest

cryptography = pytest.importorskip("cryptography")  # the `secure` extra (in `dev`)

from cryptography import x509  # noqa: E402
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID  # noqa: E402

from hmpcc.contract import protocol as proto  # noqa: E402
from hmpcc.contract.scenario import dump_scenario, load_scenario, resolve, with_overrides  # noqa: E402,E501
from hmpcc.transport.secure import (  # noqa: E402
    ROLE_NAMES,
    ROLES,
    SECURE_ENDPOINT,
    access_control,
    secure_settings,
)
from hmpcc.transport.zenoh_io import open_session, session_config  # noqa: E402
from hmpcc_launch.children import robot_argv, world_argv  # noqa: E402
from hmpcc_launch.endpoints import ZenohFlags  # noqa: E402
from hmpcc_launch.inprocess import run_inprocess  # noqa: E402

from .distributed_util import (  # noqa: E402
    free_port,
    kill_all,
    launch,
    launch_bg,
    listening,
    robot_pids,
    wait_until,
    world_pids,
)


def tls(port: int) -> str:
    return f"tls/127.0.0.1:{port}"


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """A fleet's certificates written by the real `launch.py certs`."""
    d = tmp_path_factory.mktemp("fleet") / "certs"
    r = launch("certs", d, "--host", "10.1.2.3", "--host", "fleet.example", timeout=60)
    assert r.returncode == 0, r.stderr
    return d


@pytest.fixture(scope="module")
def stranger(tmp_path_factory):
    """A complete set of certificates from another certificate authority."""
    from hmpcc_launch.certs import write_certs

    d = tmp_path_factory.mktemp("stranger")
    write_certs(d)
    return d


def _cert(path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_certs_writes_a_ca_and_a_certificate_and_key_per_role(fleet):
    ca = _cert(fleet / "ca.pem")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert not (fleet / "ca.key").exists()  # the CA key is not kept
    for role in ROLES:
        cert = _cert(fleet / f"{role}.pem")
        cert.verify_directly_issued_by(ca)
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
        assert cn == ROLE_NAMES[role]
        assert stat.S_IMODE(os.stat(fleet / f"{role}.key").st_mode) == 0o600
        usage = set(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)
        if role in ("world", "router"):  # they listen: TLS server names and purpose
            san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
            names = {str(n.value) for n in san}
            assert {"localhost", "127.0.0.1", "::1", "10.1.2.3", "fleet.example"} <= names
            assert ExtendedKeyUsageOID.SERVER_AUTH in usage
        else:  # clients only: cannot pose as a TLS server of the fleet
            assert usage == {ExtendedKeyUsageOID.CLIENT_AUTH}
    r = launch("certs", fleet, timeout=60)  # an existing set is not replaced by accident
    assert r.returncode == 2 and "--force" in r.stderr


def test_secure_session_configs_take_tls_endpoints_and_the_roles_files(fleet, tmp_path):
    with pytest.raises(ValueError, match="not a tls/ endpoint"):
        session_config("client", ["tcp/127.0.0.1:7447"], secure_dir=fleet, role="robot")
    conf = session_config("client", secure_dir=fleet, role="robot")
    assert json.loads(conf.get_json("connect/endpoints")) == [SECURE_ENDPOINT]
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"]
    # only the session that listens enforces the access control
    assert "access_control" not in secure_settings("robot", fleet, listens=False)
    assert secure_settings("world", fleet, listens=True)["access_control"] == access_control()
    robot_host = tmp_path / "robot-host"  # what a robot host is given: no operator key
    robot_host.mkdir()
    for name in ("ca.pem", "robot.pem", "robot.key"):
        shutil.copy(fleet / name, robot_host / name)
    session_config("client", secure_dir=robot_host, role="robot")
    with pytest.raises(ValueError, match="operator.pem"):
        session_config("client", secure_dir=robot_host)  # a client is the operator by default
    # the launcher hands its children the folder, absolute
    args = SimpleNamespace(connect=None, listen=[tls(7000)], config=None,
                           secure=os.path.relpath(fleet))
    flags = ZenohFlags.from_args(args)
    assert flags.secure == str(fleet.resolve())
    robot = robot_argv("r", flags.for_clients())
    assert robot[robot.index("--secure") + 1] == str(fleet.resolve())
    assert robot[robot.index("--connect") + 1] == tls(7000)
    world = world_argv(tmp_path / "s.toml", tmp_path, run_id="r", start_timeout=1,
                       step_timeout=1, zenoh=flags, realtime=False, record_plans=False,
                       unbounded=False, quiet=True, verbose=0)
    assert world[world.index("--secure") + 1] == str(fleet.resolve())
    with pytest.raises(ValueError, match="ca.pem"):
        ZenohFlags.from_args(SimpleNamespace(connect=None, listen=None, config=None,
                                             secure=str(tmp_path / "nothing")))


def _refused(conf) -> bool:
    try:
        session = open_session(conf)
    except ConnectionError:
        return True
    session.close()
    return False


def _with(conf, **tls_files):
    for key, path in tls_files.items():
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(str(path)))
    return conf


def test_only_fleet_certificates_open_a_session(fleet, stranger):
    port = free_port()
    with open_session(session_config("peer", listen=[tls(port)], secure_dir=fleet,
                                     role="world")):
        assert _refused(session_config("client", [f"tcp/127.0.0.1:{port}"]))  # plain TCP
        assert _refused(session_config("client", [tls(port)], secure_dir=stranger, role="robot"))
        # trusts the fleet's CA but shows another CA's certificate, or none at all
        ours = session_config("client", [tls(port)], secure_dir=fleet, role="robot")
        assert _refused(_with(ours, connect_certificate=stranger / "robot.pem",
                              connect_private_key=stranger / "robot.key"))
        bare = session_config("client", [tls(port)])
        bare.insert_json5("transport/link/tls/root_ca_certificate",
                          json.dumps(str(fleet / "ca.pem")))
        assert not _refused(session_config("client", [tls(port)], secure_dir=fleet,
                                           role="robot"))
        assert _refused(bare)
    # a robot certificate cannot pose as the world: robots refuse a listener that shows it
    port = free_port()
    rogue = _with(session_config("peer", listen=[tls(port)], secure_dir=fleet, role="world"),
                  listen_certificate=fleet / "robot.pem", listen_private_key=fleet / "robot.key")
    with open_session(rogue):
        assert _refused(session_config("client", [tls(port)], secure_dir=fleet, role="robot"))


def _small_crowd(**kw):
    return resolve(with_overrides(load_scenario("crowd"), **kw))


def _forgeries(keys) -> list[tuple[str, bytes]]:
    """A robot certificate's attempts to end the run, remove robots or fake the world."""
    forged = [(keys.world_control, proto.encode(proto.Control(op="stop")))]
    for rid in range(3):
        forged += [(keys.world_control, proto.encode(proto.Control(op="kill", robot=rid))),
                   (keys.robot_control(rid), proto.encode(proto.Control(op="crash", robot=rid))),
                   (keys.robot_control(rid), proto.encode(proto.Control(op="leave", robot=rid))),
                   (keys.sense(rid), b"forged sense")]
    return forged + [(keys.state, b"forged state"), (keys.metrics, b"forged metrics")]


class Intruder:
    """A client with the robot certificate that sends `_forgeries` in a loop and records what
    it receives on ``hmpcc/**`` (a declaration the access control refuses) and on every robot's
    ``sense``; an operator client that records what the run publishes."""

    def __init__(self, fleet, port: int, keys):
        self.keys, self.forged = keys, _forgeries(keys)
        self.seen = {"operator": [], "intruder": []}  # (key, payload) received
        self.stop, self.sent = threading.Event(), 0
        self._confs = [session_config("client", [tls(port)], secure_dir=fleet, role=role,
                                      connect_timeout_ms=20000) for role in ("operator", "robot")]

    def _record(self, who):
        return lambda s: self.seen[who].append((str(s.key_expr), s.payload.to_bytes()))

    def __enter__(self):
        self._op, self._bad = (open_session(c) for c in self._confs)
        self._subs = [self._op.declare_subscriber(self.keys.all, self._record("operator")),
                      self._bad.declare_subscriber("hmpcc/**", self._record("intruder")),
                      self._bad.declare_subscriber(f"{self.keys.prefix}/robot/*/sense",
                                                   self._record("intruder"))]
        self._thread = threading.Thread(target=self._spam)
        self._thread.start()
        return self

    def _spam(self):
        while not self.stop.is_set():
            for key, payload in self.forged:
                self._bad.put(key, payload)
                self.sent += 1
            time.sleep(0.002)

    def __exit__(self, *exc):
        self.stop.set()
        self._thread.join()
        for sub in self._subs:
            sub.undeclare()
        self._op.close()
        self._bad.close()

    def operator_kinds(self) -> set:
        return {proto.key_kind(k) for k, _ in self.seen["operator"]}

    def got_through(self) -> list:
        """Forged messages that reached the operator (every one the run's session passed on)."""
        return [kv for kv in self.seen["operator"] if kv in self.forged]

    def read(self) -> list[tuple[str, bytes]]:
        """What the intruder received from others (its own puts come back locally)."""
        return [kv for kv in self.seen["intruder"] if kv not in self.forged]


def test_a_secure_lockstep_run_through_a_router_equals_the_inprocess_run(fleet, tmp_path):
    """`run --secure --connect ROUTER`: the world and its robots (started by `run` with their
    own certificates) behind `router --secure`, a robot certificate forging control from
    before step 0 to the end."""
    s = _small_crowd(seed=5, duration=2.0, robots=3, humans=2)
    dump_scenario(s, tmp_path / "s.toml")
    run_inprocess(s, tmp_path / "ref", progress=False)
    run_id, port, out = "secure-eq", free_port(), tmp_path / "run"
    router = launch_bg("router", "--listen", tls(port), "--secure", fleet)
    try:
        assert wait_until(lambda: listening(port), 60), "the router never listened"
        with Intruder(fleet, port, proto.keys(run_id)) as intruder:
            r = launch("run", tmp_path / "s.toml", "--run-id", run_id, "--connect", tls(port),
                       "--secure", fleet, "--out", out, "--quiet", "--start-timeout", "60",
                       timeout=180)
    finally:
        router.stop()
        kill_all(robot_pids(run_id) + world_pids(run_id))
    assert r.returncode == 0, r.stderr
    assert (out / "states.csv").read_bytes() == (tmp_path / "ref" / "states.csv").read_bytes()
    assert (out / "metrics.csv").read_bytes() == (tmp_path / "ref" / "metrics.csv").read_bytes()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == s.steps and summary["solver"]["missed_commands"] == 0
    assert intruder.sent > 100 and intruder.got_through() == []
    kinds = intruder.operator_kinds()
    assert {"state", "metrics", "sense", "cmd"} <= kinds  # the operator reads everything
    assert not kinds & {"world_control", "robot_control"}
    # what a robot certificate still reads: every robot's sense, nothing else
    read = intruder.read()
    assert {proto.key_kind(k) for k, _ in read} == {"sense"}
    assert {proto.parse_robot_id(k) for k, _ in read} == {0, 1, 2}


def test_the_tools_work_with_the_operator_certificate_only(fleet, tmp_path):
    """`run --secure` listening itself, `add`/`list`/`echo`/`kill` as the operator, a robot
    certificate forging control all along, the operator's stop ending the run."""
    s = _small_crowd(seed=3, duration=2.0, robots=1, humans=1)
    dump_scenario(s, tmp_path / "s.toml")
    run_id, port, out = "secure-tools", free_port(), tmp_path / "run"
    flags = ["--run-id", run_id, "--connect", tls(port), "--secure", fleet]
    robot_host = tmp_path / "robot-host"
    robot_host.mkdir()
    for name in ("ca.pem", "robot.pem", "robot.key"):
        shutil.copy(fleet / name, robot_host / name)
    p = launch_bg("run", tmp_path / "s.toml", "--run-id", run_id, "--listen", tls(port),
                  "--secure", fleet, "--out", out, "--quiet", "--world-only", "--duration", "0")
    try:
        assert wait_until(lambda: listening(port), 120), "the world never listened"
        with Intruder(fleet, port, proto.keys(run_id)) as intruder:
            r = launch("add", *flags, "--log", tmp_path / "robot.log", timeout=120)
            assert r.returncode == 0 and "joined robot 0" in r.stdout, r.stderr
            r = launch("list", *flags, timeout=60)
            assert r.returncode == 0 and "robot 0" in r.stdout, r.stderr
            r = launch("echo", f"hmpcc/{run_id}/world/metrics", "--count", "1", *flags,
                       timeout=60)
            assert r.returncode == 0 and " metrics {" in r.stdout, r.stderr
            # a robot host has no operator certificate: its tools cannot even connect
            r = launch("kill", "0", "--run-id", run_id, "--connect", tls(port),
                       "--secure", robot_host, timeout=60)
            assert r.returncode != 0 and "operator.pem" in r.stderr
            assert intruder.got_through() == []  # (the operator's kill sends a real "leave")
            r = launch("kill", "0", *flags, timeout=60)  # robot 0 outlived every forged crash
            assert r.returncode == 0 and "robot 0 is gone" in r.stdout, r.stderr
        conf = session_config("client", [tls(port)], secure_dir=fleet)
        with open_session(conf) as op:  # the operator's stop ends the run
            op.put(proto.keys(run_id).world_control, proto.encode(proto.Control(op="stop")))
            _, stderr = p.communicate(timeout=60)
    finally:
        kill_all(robot_pids(run_id) + world_pids(run_id))
    assert p.returncode == 0, stderr
    assert json.loads((out / "summary.json").read_text())["steps"] > 0
    assert intruder.sent > 100


def test_run_secure_listening_itself_equals_the_inprocess_run(fleet, tmp_path):
    """The default secure topology: `run --secure` listens, its robots connect with the robot
    certificate."""
    s = _small_crowd(seed=2, duration=1.0, robots=2, humans=1)
    dump_scenario(s, tmp_path / "s.toml")
    run_inprocess(s, tmp_path / "ref", progress=False)
    r = launch("run", tmp_path / "s.toml", "--run-id", "secure-direct", "--listen",
               tls(free_port()), "--secure", fleet, "--out", tmp_path / "run", "--quiet",
               timeout=180)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "run" / "states.csv").read_bytes() == \
        (tmp_path / "ref" / "states.csv").read_bytes()


# -- per-robot certificates (issue 26) ----------------------------------------------------------


@pytest.fixture(scope="module")
def robot_fleet(tmp_path_factory):
    """A fleet with one certificate per robot id 0..2 (`certs DIR --robots 3`)."""
    d = tmp_path_factory.mktemp("robot-fleet") / "certs"
    r = launch("certs", d, "--robots", "3", timeout=60)
    assert r.returncode == 0, r.stderr
    return d


def test_certs_robots_writes_one_client_certificate_per_robot(robot_fleet):
    from hmpcc.transport.secure import robot_ids
    from hmpcc_launch.distributed import _own_certificates

    ca = _cert(robot_fleet / "ca.pem")
    for i in range(3):
        cert = _cert(robot_fleet / f"robot-{i}.pem")
        cert.verify_directly_issued_by(ca)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == \
            f"hmpcc-robot-{i}"
        usage = set(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)
        assert usage == {ExtendedKeyUsageOID.CLIENT_AUTH}
        assert stat.S_IMODE(os.stat(robot_fleet / f"robot-{i}.key").st_mode) == 0o600
    assert robot_ids(robot_fleet) == [0, 1, 2]
    flags = ZenohFlags(secure=str(robot_fleet))
    assert _own_certificates(flags, 3) == [0, 1, 2]  # `run --secure` gives each its own
    assert _own_certificates(flags, 4) == [None] * 4  # not every robot has one: the shared
    rules = access_control([1])["rules"]
    put = next(r for r in rules if r["id"] == "robot-1-ingress-put")
    assert put["key_exprs"] == ["hmpcc/*/robot/1/cmd"]


def _join_request() -> bytes:
    import msgpack

    return msgpack.packb({"v": 2, "type": "join_request", "at": None, "host": "rogue"})


def test_robot_certificates_cannot_squat_steer_or_join_as_another(robot_fleet, tmp_path):
    """A secure world-only run: robot 2's certificate squats robots 0 and 1's tokens, asks to
    join as anyone, forges robot 0's commands and listens to every sense; the shared robot
    certificate forges robot 0's commands for the current step with the run's instance.  The
    robots then `add --robot-id I` with their own certificates: the run starts, none of the
    forgeries is applied, and it equals the in-process run."""
    import msgpack

    from hmpcc.transport.zenoh_io import get_one

    s = _small_crowd(seed=4, duration=1.5, robots=2, humans=1)
    dump_scenario(s, tmp_path / "s.toml")
    run_inprocess(s, tmp_path / "ref", progress=False)
    run_id, port, out = "per-robot", free_port(), tmp_path / "run"
    keys = proto.keys(run_id)
    p = launch_bg("run", tmp_path / "s.toml", "--run-id", run_id, "--listen", tls(port),
                  "--secure", robot_fleet, "--out", out, "--quiet", "--world-only",
                  "--start-timeout", "120")
    sessions, seen, forged = [], [], [0]
    try:
        assert wait_until(lambda: listening(port), 120), "the world never listened"
        rogue, shared = (open_session(session_config("client", [tls(port)],
                                                     secure_dir=robot_fleet, role=role,
                                                     connect_timeout_ms=20000))
                         for role in ("robot-2", "robot"))
        sessions += [rogue, shared]
        assert wait_until(lambda: get_one(shared, keys.map, timeout=1.0) is not None, 60)
        instance = msgpack.unpackb(get_one(shared, keys.map), raw=False)["instance"]
        tokens = [rogue.liveliness().declare_token(keys.alive_robot(i)) for i in (0, 1)]
        assert get_one(rogue, keys.join, _join_request(), timeout=1.0) is None
        assert get_one(rogue, keys.join_as(0), _join_request(), timeout=1.0) is None

        def forge(sample):
            m = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            cmd = {"v": 2, "type": "cmd", "robot": 0, "step": m["step"],
                   "u": {"dtype": "<f8", "shape": [2], "data": bytes(16)},
                   "plan": {"dtype": "<f8", "shape": [0, 2], "data": b""},
                   "prediction_ids": {"dtype": "<i8", "shape": [0], "data": b""},
                   "prediction_means": {"dtype": "<f8", "shape": [0, 0, 2], "data": b""},
                   "prediction_covs": {"dtype": "<f8", "shape": [0, 0, 2, 2], "data": b""},
                   "stats": {"status": "solved", "iterations": 0, "qp_iterations": 0,
                             "solve_ms": 0.0, "slack": 0.0, "fallback": False, "timings": {}},
                   "instance": instance}
            for who in (shared, rogue):
                who.put(keys.cmd(0), msgpack.packb(cmd))
            forged[0] += 2

        subs = [shared.declare_subscriber(keys.sense(0), forge),
                rogue.declare_subscriber(f"{keys.prefix}/robot/*/sense",
                                         lambda sample: seen.append(str(sample.key_expr)))]
        for i in (0, 1):
            r = launch("add", "--run-id", run_id, "--connect", tls(port), "--secure",
                       robot_fleet, "--robot-id", str(i), timeout=120)
            assert r.returncode == 0 and f"joined robot {i}" in r.stdout, r.stderr
        _, stderr = p.communicate(timeout=180)
        for x in (*subs, *tokens):
            x.undeclare()
    finally:
        for x in sessions:
            x.close()
        kill_all(robot_pids(run_id) + world_pids(run_id))
    assert p.returncode == 0, stderr
    assert (out / "states.csv").read_bytes() == (tmp_path / "ref" / "states.csv").read_bytes()
    summary = json.loads((out / "summary.json").read_text())
    drops = summary["dropped_messages"]["world"]
    assert forged[0] > 10 and drops["cmd: without the ticket of the robot's membership"] > 0
    assert seen == []  # robot 2's certificate receives no other robot's sense
    assert summary["robots_left"] == []


def test_run_secure_gives_each_robot_its_own_certificate(robot_fleet, tmp_path):
    s = _small_crowd(seed=2, duration=1.0, robots=2, humans=1)
    dump_scenario(s, tmp_path / "s.toml")
    run_inprocess(s, tmp_path / "ref", progress=False)
    r = launch("run", tmp_path / "s.toml", "--run-id", "secure-own", "--listen",
               tls(free_port()), "--secure", robot_fleet, "--out", tmp_path / "run", "--quiet",
               timeout=180)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "run" / "states.csv").read_bytes() == \
        (tmp_path / "ref" / "states.csv").read_bytes()
