"""Zenoh sessions as every process of the project opens them (DESIGN §3, Topology).

The world (or ``launch.py router``) is the only session that listens, on explicit endpoints;
robots and the launcher's tools are clients that connect to it.  Multicast scouting and gossip
are off everywhere, so a client has exactly one transport link, to the session it connected to,
and two robots never have a link to each other.  The link lease is ~1 s (zenoh's default is
10 s): a process that hangs without closing its socket (SIGSTOP, a frozen host) loses its
liveliness tokens ~1 s later.  A process that dies (kill -9) loses them at once, when the kernel
closes its socket.  The lease a session *announces* is what its peer uses to time it out, so
every process sets it.  ``secure_dir`` (``--secure DIR``) turns on the secure fleet mode of
`hmpcc.transport.secure`: tls/ links only, mutual TLS, access control in the session that listens.

Pitfalls in zenoh 1.10 (measured, see tests/test_zenoh_io.py and benchmarks/bench_zenoh.py):

- A callback subscriber or queryable still declared when the interpreter exits, on a session
  that was never closed, hangs the exit.  Open sessions in ``with`` blocks (or close them).
- ``Session.close()`` of a listening session waits while a TCP connection that never completes
  the zenoh handshake (a port probe) is pending: up to ``transport/unicast/accept_timeout``
  (10 s by default; measured 9.9 s, 0.9 s with 1000 ms), and it may then raise
  ``zenoh.ZError("close operation timed out")``.
- ``session.get`` gives a ``Reply`` whose ``err`` payload is ``"Timeout"`` when a queryable took
  the query but did not answer in time; with no queryable at all it returns no reply at once.
- A client given listen endpoints does listen; `session_config` refuses that.
- A liveliness get from a client that holds (or held) a liveliness subscriber sometimes comes
  back empty although the token exists; keep watching (subscriber) and listing (get) on
  different sessions, or retry (`wait_alive` polls, `alive_keys` unions two gets).

Limits.  Every session caps a whole zenoh message at `ZENOH_MAX_MESSAGE` (zenoh's
``transport/link/rx/max_message_size``, 1 GiB by default): a larger one is dropped while it is
reassembled, so one sender cannot make a receiver hold a gigabyte; each message type has its
own, smaller limit, checked before it is decoded (`hmpcc.contract.protocol.MAX_BYTES`).

Floods of connections are outside what a session can refuse by itself: zenoh keeps at most
``transport/unicast/accept_pending`` (100) handshakes pending, each up to ``accept_timeout``
(10 s), and ``max_sessions`` (1000) sessions.  A deployment that faces untrusted networks
lowers these in its ``--config`` file (e.g. accept_timeout 2000 ms, max_sessions a few times
the fleet) and limits connections per source address in the host's firewall (docs/design.md
§8, "Floods").

Only this module and the node modules import zenoh.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh

from hmpcc.transport.secure import SECURE_ENDPOINT, check_tls_endpoints, secure_settings

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
LEASE_MS = 1000  # [ms] link lease announced to the other side (zenoh's default: 10000)
MODES = ("client", "peer", "router")
ZENOH_MAX_MESSAGE = 16 * 2**20  # [bytes] the largest zenoh message a session reassembles
DEFAULT_ROLES = {"client": "operator", "peer": "world", "router": "router"}  # with secure_dir


def _endpoints(values, what: str) -> list[str]:
    if isinstance(values, str):
        raise ValueError(f"{what} endpoints must be a list of str, not a str: {values!r}")
    out = list(values or ())
    for e in out:
        if not isinstance(e, str) or "/" not in e:
            raise ValueError(f"{what} endpoint must look like 'tcp/HOST:PORT', got {e!r}")
    return out


def _file_endpoints(conf: zenoh.Config, key: str, mode: str) -> list[str]:
    """The endpoints a config file set for ``mode`` (empty when it left zenoh's default)."""
    value = conf.get_json(key)
    if value == zenoh.Config().get_json(key):
        return []
    value = json.loads(value)
    if isinstance(value, dict):  # zenoh allows per-mode lists: {router: [...], peer: [...]}
        value = value.get(mode, [])
    return list(value or [])


def session_config(
    mode: str,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | Path | None = None,
    lease_ms: int | None = LEASE_MS,
    connect_timeout_ms: int | None = None,
    secure_dir: str | Path | None = None,
    role: str | None = None,
) -> zenoh.Config:
    """The configuration of one session of the project's topology.

    mode:     "client" (robots, tools), "peer" (the world), "router" (``launch.py router``)
    connect:  endpoints to connect to; a client with none (here and in the file) connects to
              DEFAULT_ENDPOINT
    listen:   endpoints to listen on; a router with none listens on DEFAULT_ENDPOINT, and so does a
              peer that also connects nowhere; a client never listens (ValueError)
    config_file: a zenoh JSON5 file used as the base (TLS, auth, buffers, ...); its endpoints
              apply where the arguments give none; mode, scouting and the lease are ours
    lease_ms: [ms] link lease, None keeps the file's (or zenoh's) value
    connect_timeout_ms: [ms] how long opening retries an endpoint that does not answer yet;
              None fails at once (zenoh's default)
    secure_dir: the secure fleet mode (`hmpcc.transport.secure`): mutual TLS with the files of
              this folder, tls/ endpoints only (the defaults become SECURE_ENDPOINT), and access
              control by certificate name in a session that listens
    role:     whose certificate the session shows with secure_dir: "world", "robot",
              "operator" or "router" (None: DEFAULT_ROLES[mode]; a robot says "robot")
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    connect = _endpoints(connect, "connect")
    listen = _endpoints(listen, "listen")
    if config_file is not None:
        try:
            conf = zenoh.Config.from_file(str(config_file))
        except zenoh.ZError as e:
            raise ValueError(f"cannot read zenoh config {config_file}: {e}") from None
        file_mode = conf.get_json("mode")
        if file_mode not in ("null", json.dumps(mode)):
            log.warning("%s: mode %s ignored, this session is a %s", config_file, file_mode, mode)
        connect = connect or _file_endpoints(conf, "connect/endpoints", mode)
        listen = listen or _file_endpoints(conf, "listen/endpoints", mode)
    else:
        conf = zenoh.Config()
    default = DEFAULT_ENDPOINT if secure_dir is None else SECURE_ENDPOINT
    if mode == "client":
        if listen:
            raise ValueError(f"a client session does not listen (got listen {listen})")
        connect = connect or [default]
    elif not listen and (mode == "router" or not connect):
        listen = [default]
    settings = {
        "mode": mode,
        "connect/endpoints": connect,
        "listen/endpoints": listen,  # explicit, so a peer never listens on tcp/[::]:0
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        # zenoh keeps every peer's shared-memory segment mapped for ever (eclipse-zenoh/zenoh
        # #2787, #1700): ~20 MB of RSS in the world per robot process that ever joined; our
        # messages are small, and a robot on another host cannot share memory anyway
        "transport/shared_memory/enabled": False,
        "transport/link/rx/max_message_size": ZENOH_MAX_MESSAGE,
    }
    if lease_ms is not None:
        if type(lease_ms) is not int or lease_ms <= 0:
            raise ValueError(f"lease_ms must be a positive int, got {lease_ms!r}")
        settings["transport/link/tx/lease"] = lease_ms
    if connect_timeout_ms is not None:
        if type(connect_timeout_ms) is not int or connect_timeout_ms <= 0:
            raise ValueError(f"connect_timeout_ms must be a positive int, got {connect_timeout_ms}")
        settings["connect/timeout_ms"] = connect_timeout_ms
    if secure_dir is not None:
        check_tls_endpoints(connect, "connect")
        check_tls_endpoints(listen, "listen")
        role = role or DEFAULT_ROLES[mode]
        settings.update(secure_settings(role, secure_dir, listens=bool(listen)))
    for key, value in settings.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(config: zenoh.Config) -> zenoh.Session:
    """Open a session (use it as a ``with`` block); ConnectionError says where nothing answered."""
    try:
        return zenoh.open(config)
    except zenoh.ZError as e:
        mode = json.loads(config.get_json("mode") or "null")
        connect = json.loads(config.get_json("connect/endpoints"))
        listen = json.loads(config.get_json("listen/endpoints"))
        where = f"connect {connect}" if mode == "client" else f"listen {listen}, connect {connect}"
        raise ConnectionError(f"cannot open a zenoh {mode} session ({where}): {e}") from None


def add_zenoh_args(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """Add ``--connect/-e``, ``--listen/-l`` (repeatable), ``--config/-c`` and ``--secure`` to
    ``parser``.

    No ``--mode``: the topology fixes each session's mode.  Use `config_from_args` after parsing.
    """
    group = parser.add_argument_group("zenoh")
    group.add_argument(
        "--connect",
        "-e",
        dest="connect",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help=f"endpoint to connect to, repeatable (clients default to {DEFAULT_ENDPOINT})",
    )
    group.add_argument(
        "--listen",
        "-l",
        dest="listen",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help=f"endpoint to listen on, repeatable (the world defaults to {DEFAULT_ENDPOINT})",
    )
    group.add_argument(
        "--config",
        "-c",
        dest="config",
        metavar="FILE",
        default=None,
        help="a zenoh JSON5 configuration file to start from",
    )
    group.add_argument(
        "--secure",
        dest="secure",
        metavar="DIR",
        default=None,
        help="secure fleet mode: mutual TLS with the certificates of DIR (`launch.py certs DIR`)"
        f" and access control by certificate name; tls/ endpoints (default {SECURE_ENDPOINT})",
    )
    return group


def config_from_args(args: argparse.Namespace, mode: str, role: str | None = None,
                     **kwargs) -> zenoh.Config:
    """`session_config` from the flags of `add_zenoh_args`; `role` is whose certificate the
    session shows with ``--secure`` (kwargs: lease_ms, ...)."""
    return session_config(mode, args.connect or (), args.listen or (), args.config,
                          secure_dir=getattr(args, "secure", None), role=role, **kwargs)


def wait_alive(session: zenoh.Session, keyexpr: str, timeout: float, poll: float = 0.02) -> bool:
    """Wait up to ``timeout`` [s] for a liveliness token matching ``keyexpr``; True if one is
    (or becomes) alive.

    Polls ``liveliness().get`` every ``poll`` [s] rather than declaring a subscriber: declaring
    and undeclaring liveliness subscribers makes later liveliness gets of a client flaky (see
    `alive_keys`), and a callback subscriber left declared hangs interpreter exit.
    """
    end = time.monotonic() + timeout
    while True:
        left = end - time.monotonic()
        if alive_keys(session, keyexpr, timeout=max(min(left, 1.0), 0.01), attempts=1):
            return True
        if left <= 0.0:
            return False
        time.sleep(min(poll, max(left, 0.0)))


def alive_keys(
    session: zenoh.Session, keyexpr: str, timeout: float = 1.0, attempts: int = 2
) -> list[str]:
    """The keys of the liveliness tokens alive now that match ``keyexpr``, sorted.

    The union of ``attempts`` gets: in zenoh 1.10 a liveliness get from a client that also holds
    a liveliness subscriber comes back empty now and then (measured: most often in the first
    tens of ms after a token appears, ~0.1 % of gets later), though the token is there.
    """
    found = set()
    for _ in range(attempts):
        for reply in session.liveliness().get(keyexpr, timeout=timeout):
            if reply.ok is not None:
                found.add(str(reply.ok.key_expr))
    return sorted(found)


def get_one(
    session: zenoh.Session,
    selector: str,
    payload: bytes | None = None,
    timeout: float = 2.0,
) -> bytes | None:
    """The payload of the first successful reply to a query, or None when nothing answers
    within ``timeout`` [s] (no queryable, a queryable that does not reply, or only errors)."""
    for reply in session.get(selector, payload=payload, timeout=timeout):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        log.debug("query %s: error reply %r", selector, reply.err.payload.to_bytes()[:200])
    return None
