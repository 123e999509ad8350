"""The Zenoh flags of a launcher command (``--connect``, ``--listen``, ``--config``), parsed once.

cli turns the flags of `hmpcc.transport.zenoh_io.add_zenoh_args` into a `ZenohFlags`; the
commands pass it on to a session, or back to a child process as flags.
"""

from __future__ import annotations

from dataclasses import dataclass

from hmpcc.transport.zenoh_io import DEFAULT_ENDPOINT, session_config


@dataclass(frozen=True, slots=True)
class ZenohFlags:
    """Endpoints and config file as given on the command line (empty: not given)."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config: str | None = None  # a zenoh JSON5 file

    def argv(self) -> list[str]:
        """The same flags for a child's command line: every --connect, every --listen, --config."""
        flags = []
        for e in self.connect:
            flags += ["--connect", e]
        for e in self.listen:
            flags += ["--listen", e]
        if self.config:
            flags += ["--config", str(self.config)]
        return flags

    def session_config(self, mode: str, **kwargs):
        """The zenoh.Config of `session_config` for these flags (kwargs: lease_ms,
        connect_timeout_ms); no zenoh import here, only hmpcc_launch.tools imports it."""
        return session_config(mode, self.connect, self.listen, self.config, **kwargs)

    def clients_connect(self) -> list[str]:
        """Where a client of this session connects: --connect if given, else where it listens
        (DEFAULT_ENDPOINT by default), a wildcard host replaced by loopback."""
        if self.connect:
            return list(self.connect)
        out = []
        for e in self.listen or [DEFAULT_ENDPOINT]:
            proto, _, addr = e.partition("/")
            host, _, port = addr.rpartition(":")
            if host in ("0.0.0.0", "[::]", ""):
                host = "127.0.0.1"
            out.append(f"{proto}/{host}:{port}")
        return out

    def tool_connect(self) -> list[str]:
        """Where a tool (a client) connects: --connect, else DEFAULT_ENDPOINT."""
        return list(self.connect or [DEFAULT_ENDPOINT])
