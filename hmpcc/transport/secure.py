"""The secure fleet mode: mutual TLS and access control by certificate name (docs/design.md §8).

``launch.py certs DIR`` writes a certificate authority ``DIR/ca.pem`` and one certificate and
key per role, ``DIR/<role>.pem`` + ``DIR/<role>.key``; every certificate's subject common name is
``ROLE_NAMES[role]``.  ``--secure DIR`` on a command turns its Zenoh session into a TLS session
that shows its role's certificate and trusts only certificates signed by ``DIR/ca.pem``
(`secure_settings`).  The session that listens (the world, or ``launch.py router``) also
enforces `access_control`: every message on one of its links must be allowed for the
certificate name on that link, anything else is dropped (default deny).

What each role may do, on the keys of any run (``hmpcc/*/…``):

- world: publish ``sense``, ``robot/*/control`` (a "leave" for `kill`), ``world/state`` and
  ``world/metrics``; answer ``world/join``, ``world/join/*`` and ``world/map``; hold
  ``alive/world``; receive commands, ``world/control`` and the robots' tokens.
- robot: publish ``robot/*/cmd`` only, hold ``alive/robot/*`` only, query ``world/join`` and
  ``world/map``; receive ``sense`` and ``robot/*/control`` and watch ``alive/world``.
- operator (the launcher's tools): publish ``world/control`` and ``robot/*/control``, query
  ``world/map``; receive everything (``echo``, ``hz``, ``list``).
- router: a relay of the fleet (a multi-host run): everything on ``hmpcc/**``.
- robot I (``robot-<I>.pem``, `robot_role`, written by ``certs DIR --robots N``): the robot
  rights for id I alone: publish ``robot/I/cmd``, hold ``alive/robot/I``, query
  ``world/join/I`` (a join as id I, nothing else) and ``world/map``; receive ``robot/I/sense``
  and ``robot/I/control``.  So it can neither steer another robot, nor hold another's token,
  nor use up ids.

Zenoh's access control matches a link's certificate name, not a payload: the shared robot
certificate (``robot.pem``) has the rights of every robot id (the wildcard ``*`` in
``robot/*/cmd``): it can publish a command on another robot's key (the world keeps only
commands that carry that robot's ticket from its join reply, which a shared-certificate link
never sees), hold any robot id's token, read any robot's ``sense`` and ask to join (an id
each).  A per-robot certificate is what binds an id to a certificate.  The listening session
grants the per-robot rights for the ids whose certificate ``DIR/robot-<I>.pem`` it finds (the
certificates only: their keys stay on the robots' hosts).

No zenoh import here: these are plain settings, applied by `hmpcc.transport.zenoh_io`.
"""

from __future__ import annotations

import re
from pathlib import Path

ROLES = ("world", "robot", "operator", "router")
ROLE_NAMES = {role: f"hmpcc-{role}" for role in ROLES}  # certificate subject common names
CA_FILE = "ca.pem"
_ROBOT_ROLE = re.compile(r"robot-(0|[1-9][0-9]{0,5})")  # robot-<I>: robot I's own certificate
SECURE_ENDPOINT = "tls/127.0.0.1:7447"  # the default endpoint with --secure

# Key expressions of every run (hmpcc/<run>/…), as in hmpcc.contract.protocol.Keys.
_RUN = "hmpcc/*"
SENSE, CMD, ROBOT_CONTROL = (f"{_RUN}/robot/*/{leaf}" for leaf in ("sense", "cmd", "control"))
STATE, METRICS, MAP, JOIN, WORLD_CONTROL = (
    f"{_RUN}/world/{leaf}" for leaf in ("state", "metrics", "map", "join", "control"))
ALIVE_ROBOT, ALIVE_WORLD = f"{_RUN}/alive/robot/*", f"{_RUN}/alive/world"
JOIN_AS = f"{_RUN}/world/join/*"  # a join as one given id (robot I's certificate: join/I)
ANY = "**"

# role -> flow -> zenoh ACL message -> key expressions.  "ingress": what a link of that role
# may send to the listening session; "egress": what that session may send down the link.
# Measured (zenoh 1.10.2): a declared publisher sends only while it knows a matching subscriber,
# so the declarations of the subscribers a role publishes to go down its link (egress
# declare_subscriber); liveliness tokens and the answers to liveliness queries both travel as
# "liveliness_token".
PERMISSIONS: dict[str, dict[str, dict[str, list[str]]]] = {
    "world": {
        "ingress": {
            "put": [SENSE, ROBOT_CONTROL, STATE, METRICS],
            "declare_queryable": [JOIN, JOIN_AS, MAP],
            "reply": [JOIN, JOIN_AS, MAP],
            "liveliness_token": [ALIVE_WORLD],
            "declare_subscriber": [CMD, WORLD_CONTROL],
            "declare_liveliness_subscriber": [ALIVE_ROBOT],
            "liveliness_query": [ALIVE_ROBOT],
        },
        "egress": {
            "put": [CMD, WORLD_CONTROL],
            "query": [JOIN, JOIN_AS, MAP],
            "liveliness_token": [ALIVE_ROBOT],
            "declare_subscriber": [SENSE, ROBOT_CONTROL, STATE, METRICS],
        },
    },
    "robot": {
        "ingress": {
            "put": [CMD],
            "liveliness_token": [ALIVE_ROBOT],
            "query": [JOIN, MAP],
            "declare_subscriber": [SENSE, ROBOT_CONTROL],
            "declare_liveliness_subscriber": [ALIVE_WORLD],
            "liveliness_query": [ALIVE_WORLD],
        },
        "egress": {
            "put": [SENSE, ROBOT_CONTROL],
            "reply": [JOIN, MAP],
            "liveliness_token": [ALIVE_WORLD],
            "declare_queryable": [JOIN, MAP],
            "declare_subscriber": [CMD],
        },
    },
    "operator": {
        "ingress": {
            "put": [WORLD_CONTROL, ROBOT_CONTROL],
            "query": [MAP],
            "declare_subscriber": [ANY],
            "declare_liveliness_subscriber": [ANY],
            "liveliness_query": [ANY],
        },
        "egress": {
            "put": [ANY],
            "delete": [ANY],
            "reply": [MAP],
            "liveliness_token": [ANY],
            "declare_queryable": [MAP],
            "declare_subscriber": [WORLD_CONTROL, ROBOT_CONTROL],
        },
    },
    "router": {
        flow: {m: ["hmpcc/**"] for m in (
            "put", "delete", "query", "reply", "declare_subscriber", "declare_queryable",
            "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")}
        for flow in ("ingress", "egress")
    },
}


def robot_role(robot: int) -> str:
    """The role of robot `robot`'s own certificate (``robot-<I>``)."""
    if type(robot) is not int or not 0 <= robot <= 999_999:
        raise ValueError(f"a robot id is an int in [0, 999999], got {robot!r}")
    return f"robot-{robot}"


def role_name(role: str) -> str:
    """The certificate subject common name of a role (``hmpcc-robot-3`` for robot-3)."""
    return ROLE_NAMES.get(role) or f"hmpcc-{role}"


def _robot_permissions(robot: int) -> dict[str, dict[str, list[str]]]:
    """The robot rights (`PERMISSIONS["robot"]`) narrowed to robot id `robot`."""
    own = f"{_RUN}/robot/{robot}"
    return {
        "ingress": {
            "put": [f"{own}/cmd"],
            "liveliness_token": [f"{_RUN}/alive/robot/{robot}"],
            "query": [f"{_RUN}/world/join/{robot}", MAP],
            "declare_subscriber": [f"{own}/sense", f"{own}/control"],
            "declare_liveliness_subscriber": [ALIVE_WORLD],
            "liveliness_query": [ALIVE_WORLD],
        },
        # the world declares its subscriber and queryable with wildcards (robot/*/cmd,
        # world/join/*): those declarations must go down the link, or robot I's publisher would
        # know no subscriber and never send (they grant robot I nothing)
        "egress": {
            "put": [f"{own}/sense", f"{own}/control"],
            "reply": [f"{_RUN}/world/join/{robot}", MAP],
            "liveliness_token": [ALIVE_WORLD],
            "declare_queryable": [JOIN_AS, MAP],
            "declare_subscriber": [CMD],
        },
    }


def robot_ids(directory: str | Path) -> list[int]:
    """The ids of the per-robot certificates ``robot-<I>.pem`` in `directory`, sorted."""
    found = []
    for p in Path(directory).expanduser().glob("robot-*.pem"):
        m = _ROBOT_ROLE.fullmatch(p.stem)
        if m and p.is_file():
            found.append(int(m.group(1)))
    return sorted(found)


def role_files(directory: str | Path, role: str) -> dict[str, Path]:
    """The absolute paths ``ca``, ``cert``, ``key`` of `role` in `directory`; ValueError names
    a missing file (children run in another folder: the paths must be absolute)."""
    if role not in ROLES and not _ROBOT_ROLE.fullmatch(str(role)):
        raise ValueError(f"role must be one of {ROLES} or robot-<id>, got {role!r}")
    d = Path(directory).expanduser().resolve()
    files = {"ca": d / CA_FILE, "cert": d / f"{role}.pem", "key": d / f"{role}.key"}
    missing = [str(p) for p in files.values() if not p.is_file()]
    if missing:
        raise ValueError(f"--secure {directory}: missing {', '.join(missing)} "
                         f"(write them with `launch.py certs {directory}`)")
    return files


def access_control(robots: list[int] | tuple[int, ...] = ()) -> dict:
    """The zenoh ``access_control`` section of the session that listens (`PERMISSIONS`, and
    the per-robot rights of each id in `robots`)."""
    rules, subjects, policies = [], [], []
    roles = {**PERMISSIONS, **{robot_role(r): _robot_permissions(r) for r in robots}}
    for role, flows in roles.items():
        ids = []
        for flow, messages in flows.items():
            for message, key_exprs in messages.items():
                ids.append(f"{role}-{flow}-{message}")
                rules.append({"id": ids[-1], "permission": "allow", "flows": [flow],
                              "messages": [message], "key_exprs": list(key_exprs)})
        subjects.append({"id": role, "cert_common_names": [role_name(role)]})
        policies.append({"id": role, "rules": ids, "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def secure_settings(role: str, directory: str | Path, listens: bool) -> dict:
    """Zenoh config settings (key path -> value) for a session of `role` with the files of
    `directory`: TLS links only, mutual authentication against ``DIR/ca.pem``, this role's
    certificate on both sides of a link, and `access_control` when the session listens."""
    f = role_files(directory, role)
    tls = "transport/link/tls/"
    settings = {
        "transport/link/protocols": ["tls"],  # no plain tcp link, even from a --config file
        tls + "root_ca_certificate": str(f["ca"]),
        tls + "enable_mtls": True,
        tls + "verify_name_on_connect": True,
        tls + "connect_certificate": str(f["cert"]),
        tls + "connect_private_key": str(f["key"]),
    }
    if listens:
        settings[tls + "listen_certificate"] = str(f["cert"])
        settings[tls + "listen_private_key"] = str(f["key"])
        settings["access_control"] = access_control(robot_ids(directory))
    return settings


def check_tls_endpoints(endpoints, what: str) -> None:
    """ValueError unless every endpoint is a ``tls/`` one (the secure mode has no other)."""
    for e in endpoints:
        if not e.startswith("tls/"):
            raise ValueError(f"--secure: {what} endpoint {e!r} is not a tls/ endpoint "
                             f"(e.g. {SECURE_ENDPOINT})")
