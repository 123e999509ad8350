"""`launch.py certs DIR`: a certificate authority and one certificate per role of the fleet.

Writes ``DIR/ca.pem`` and ``DIR/<role>.pem`` + ``DIR/<role>.key`` for every role of
`hmpcc.transport.secure.ROLES` (world, robot, operator, router).  Each certificate names its
role in its subject common name (what the access control matches).  The certificates of the
roles that listen (world, router) are for TLS servers and clients and carry the subject
alternative names that TLS checks when a client connects: ``localhost``, ``127.0.0.1``,
``::1`` and every ``--host`` given (a name or an address of the host that listens); the robot's
and the operator's are for TLS clients only (so they cannot pose as the world).  Keys are
ECDSA P-256, written owner-only (0600).  The CA's private key is not kept: running ``certs``
again issues a new, complete set (``--force``), which every host then needs.

``--robots N`` also writes robot I's own certificate ``DIR/robot-<I>.pem`` + ``.key`` for
I = 0..N-1 (common name ``hmpcc-robot-<I>``, a TLS client): the access control gives it the
rights of robot I alone (`hmpcc.transport.secure`).  The world's host keeps every
``robot-<I>.pem`` (not the keys): those files say which ids have their own certificate.

Uses the ``cryptography`` package (the ``secure`` extra: ``pip install -e '.[secure]'``).
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from hmpcc.transport.secure import CA_FILE, ROLES, robot_role, role_name

LOOPBACK = ("localhost", "127.0.0.1", "::1")
SERVER_ROLES = ("world", "router")  # the roles whose sessions listen
CA_NAME = "hmpcc-fleet-ca"
MAX_ROBOT_CERTS = 256  # as many as a scenario has robots (limits.MAX_ROBOTS)


class CertsError(Exception):
    """What `write_certs` refused to do, for the user."""


def _crypto():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise CertsError("`certs` needs the cryptography package: "
                         "pip install -e '.[secure]' (or pip install cryptography)") from None
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def _san(x509, hosts: Sequence[str]):
    names = []
    for h in dict.fromkeys([*LOOPBACK, *hosts]):  # in order, without repeats
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _key_usage(x509, ca: bool):
    return x509.KeyUsage(digital_signature=True, content_commitment=False,
                         key_encipherment=False, data_encipherment=False, key_agreement=False,
                         key_cert_sign=ca, crl_sign=ca, encipher_only=False, decipher_only=False)


def _write(path: Path, data: bytes, private: bool) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def write_certs(directory: str | Path, hosts: Sequence[str] = (), days: int = 365,
                force: bool = False, robots: int = 0) -> list[Path]:
    """Write the CA and every role's certificate and key into `directory` (created); the paths
    written.  `hosts`: extra subject alternative names; `days`: validity; `robots`: also one
    certificate per robot id 0..robots-1; refuses to replace an existing set unless `force`."""
    x509, hashes, serialization, ec, eku, oid = _crypto()
    d = Path(directory)
    if days < 1:
        raise CertsError(f"--days must be at least 1, got {days}")
    if type(robots) is not int or not 0 <= robots <= MAX_ROBOT_CERTS:
        raise CertsError(f"--robots must be an int in [0, {MAX_ROBOT_CERTS}], got {robots!r}")
    for h in hosts:
        if not h or any(c.isspace() for c in h) or "/" in h:
            raise CertsError(f"--host must be a host name or an address, got {h!r}")
    if (d / CA_FILE).exists() and not force:
        raise CertsError(f"{d / CA_FILE} exists: use --force to replace the whole set")
    d.mkdir(parents=True, exist_ok=True)
    for old in d.glob("robot-*.pem"):  # a new CA: per-robot certificates of the old one go
        old.unlink()
        old.with_suffix(".key").unlink(missing_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)
    pem = serialization.Encoding.PEM

    def name(cn):
        return x509.Name([x509.NameAttribute(oid.COMMON_NAME, cn)])

    def builder(subject, public_key):
        return (x509.CertificateBuilder().subject_name(subject).issuer_name(name(CA_NAME))
                .public_key(public_key).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end))

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (builder(name(CA_NAME), ca_key.public_key())
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(_key_usage(x509, ca=True), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                         critical=False)
          .sign(ca_key, hashes.SHA256()))
    written = [d / CA_FILE]
    _write(written[0], ca.public_bytes(pem), private=False)
    for role in (*ROLES, *(robot_role(i) for i in range(robots))):
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (builder(name(role_name(role)), key.public_key())
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(_key_usage(x509, ca=False), critical=True)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                    ca_key.public_key()), critical=False))
        if role in SERVER_ROLES:  # may listen: a TLS server's purpose and the names it serves
            cert = cert.add_extension(x509.ExtendedKeyUsage([eku.SERVER_AUTH, eku.CLIENT_AUTH]),
                                      critical=False).add_extension(_san(x509, hosts),
                                                                    critical=False)
        else:  # a client only: TLS refuses it as a server, so it cannot pose as the world
            cert = cert.add_extension(x509.ExtendedKeyUsage([eku.CLIENT_AUTH]), critical=False)
        cert = cert.sign(ca_key, hashes.SHA256())
        key_bytes = key.private_bytes(pem, serialization.PrivateFormat.PKCS8,
                                      serialization.NoEncryption())
        _write(d / f"{role}.pem", cert.public_bytes(pem), private=False)
        _write(d / f"{role}.key", key_bytes, private=True)
        written += [d / f"{role}.pem", d / f"{role}.key"]
    return written


def cmd_certs(args) -> int:
    """The adapter of ``launch.py certs``."""
    try:
        paths = write_certs(args.dir, hosts=args.host or (), days=args.days, force=args.force,
                            robots=args.robots)
    except CertsError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0


def add_certs_parser(sub) -> None:
    """Register ``certs DIR [--host H]... [--days N] [--force]`` on argparse subparsers."""
    p = sub.add_parser(
        "certs", help="write a certificate authority and the fleet's certificates (--secure)",
        description="Write DIR/ca.pem and DIR/<role>.pem + DIR/<role>.key for the roles "
        f"{', '.join(ROLES)}, for `--secure DIR` (mutual TLS and access control by certificate "
        "name). Copy to each host ca.pem and the files of the roles it runs: a robot host "
        "needs only ca.pem, robot.pem and robot.key.")
    p.add_argument("dir", help="folder to write (created)")
    p.add_argument("--host", action="append", metavar="NAME|ADDRESS",
                   help="a name or address clients use to reach the listening host, repeatable "
                        f"({', '.join(LOOPBACK)} are always included)")
    p.add_argument("--days", type=int, default=365, help="validity (default 365 days)")
    p.add_argument("--force", action="store_true", help="replace an existing set")
    p.add_argument("--robots", type=int, default=0, metavar="N",
                   help="also write robot-<I>.pem/.key for I = 0..N-1: robot I's own "
                        "certificate, with the rights of robot I alone (add --robot-id I)")
    p.set_defaults(func=cmd_certs)
