"""The Zenoh flags of a launcher command (``--connect``, ``--listen``, ``--config``,
``--secure``), parsed once.

cli turns the flags of `hmpcc.transport.zenoh_io.add_zenoh_args` into a `ZenohFlags` (`from_args`);
the commands pass it on to a session, or back to a child process as flags.  With ``--secure DIR``
every session shows the certificate of its role (`hmpcc.transport.secure`): a tool's client is
the operator, the world the world, a robot the robot, a router the router.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from hmpcc.transport.secure import CA_FILE, SECURE_ENDPOINT, check_tls_endpoints
from hmpcc.transport.zenoh_io import DEFAULT_ENDPOINT, session_config


@dataclass(frozen=True, slots=True)
class ZenohFlags:
    """Endpoints, config file and secure folder as given on the command line (empty: not
    given)."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config: str | None = None  # a zenoh JSON5 file
    secure: str | None = None  # the certificates folder of the secure fleet mode (absolute)

    @classmethod
    def from_args(cls, args) -> ZenohFlags:
        """The flags of `add_zenoh_args` in parsed ``args``; the secure folder made absolute
        (children run in the repository root).  ValueError for --secure with a non-tls/
        endpoint or a folder without ca.pem (each session checks its role's files)."""
        flags = cls(tuple(args.connect or ()), tuple(args.listen or ()), args.config,
                    getattr(args, "secure", None))
        if flags.secure is None:
            return flags
        check_tls_endpoints(flags.connect, "connect")
        check_tls_endpoints(flags.listen, "listen")
        folder = Path(flags.secure).expanduser().resolve()
        if not (folder / CA_FILE).is_file():
            raise ValueError(f"--secure {flags.secure}: no {CA_FILE} there "
                             f"(write the fleet's certificates with `launch.py certs DIR`)")
        return dataclasses.replace(flags, secure=str(folder))

    @property
    def default_endpoint(self) -> str:
        return DEFAULT_ENDPOINT if self.secure is None else SECURE_ENDPOINT

    def argv(self) -> list[str]:
        """The same flags for a child's command line: every --connect, every --listen, --config,
        --secure."""
        flags = []
        for e in self.connect:
            flags += ["--connect", e]
        for e in self.listen:
            flags += ["--listen", e]
        if self.config:
            flags += ["--config", str(self.config)]
        if self.secure:
            flags += ["--secure", str(self.secure)]
        return flags

    def session_config(self, mode: str, role: str | None = None, **kwargs):
        """The zenoh.Config of `session_config` for these flags; `role` with --secure defaults
        to the mode's (a client is the operator); kwargs: lease_ms, connect_timeout_ms.  No
        zenoh import here, only hmpcc_launch.tools imports it."""
        return session_config(mode, self.connect, self.listen, self.config,
                              secure_dir=self.secure, role=role, **kwargs)

    def for_clients(self) -> ZenohFlags:
        """The flags of a child client (a robot) of this session: `clients_connect`, the same
        config file and secure folder."""
        return ZenohFlags(connect=tuple(self.clients_connect()), config=self.config,
                          secure=self.secure)

    def for_tool_child(self) -> ZenohFlags:
        """The flags of a child client started by a tool (`add`): `tool_connect`, the same
        config file and secure folder."""
        return ZenohFlags(connect=tuple(self.tool_connect()), config=self.config,
                          secure=self.secure)

    def clients_connect(self) -> list[str]:
        """Where a client of this session connects: --connect if given, else where it listens
        (`default_endpoint` by default), a wildcard host replaced by loopback."""
        if self.connect:
            return list(self.connect)
        out = []
        for e in self.listen or [self.default_endpoint]:
            proto, _, addr = e.partition("/")
            host, _, port = addr.rpartition(":")
            if host in ("0.0.0.0", "[::]", ""):
                host = "127.0.0.1"
            out.append(f"{proto}/{host}:{port}")
        return out

    def tool_connect(self) -> list[str]:
        """Where a tool (a client) connects: --connect, else `default_endpoint`."""
        return list(self.connect or [self.default_endpoint])
