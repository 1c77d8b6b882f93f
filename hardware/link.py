"""Connection settings and the Zenoh configurations of both ends of the link.

The robot server runs the Zenoh *router* in its own process: it listens on one
endpoint, authenticates every session by user name and password
(``transport.auth.usrpwd`` with a dictionary file of ``user:password`` lines) and
applies access-control rules by user name (``access_control``), default deny:

- the planner identity (``planner_user``) may publish and query every key under the prefix;
- monitor identities (``monitor_users``) may subscribe to the state topics and publish the e-stop;
- anyone else, and any other message, is denied. The router drops denied messages
  silently (the sender sees no error); the server counts them (:mod:`hardware.acl_log`).

The planner connects as a Zenoh *client* with its user name and password. Scouting
(multicast and gossip) is off on both ends, so nothing is discovered or announced.
An endpoint off the loopback interface must be allowed explicitly
(``allow_network``); on a real network use a ``tls/`` endpoint (hardware/README.md).
"""

from __future__ import annotations

import ipaddress
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hardware.keys import STATE_TOPICS, KeySpace, check_prefix
from stages.errors import ConfigError, UserInputError
from stages.params import get_float, reject_unknown


class LinkError(UserInputError):
    """The robot link failed: no server, refused credentials, no answer, or the link was lost (one line)."""


_ENDPOINT = re.compile(r"^(tcp|tls|quic)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):([0-9]{1,5})$")
_USER = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_LOOPBACK_NAMES = ("localhost",)


@dataclass(frozen=True)
class LinkSettings:
    """The ``hardware`` config group.

    Attributes:
        prefix: key-space prefix (a ROS 2 namespace without the leading slash).
        endpoint: where the robot server's router listens and the planner connects
            (``tcp/<host>:<port>``; ``tls/...`` on real networks).
        allow_network: the endpoint may be off the loopback interface.
        credentials: the router's ``user:password`` dictionary file (robot side).
        planner_user: the identity allowed to command the robot and clear the e-stop.
        planner_secret: a file holding the planner's ``user:password`` (planner side).
        monitor_users: identities that may watch the state topics and press the e-stop.
        connect_timeout: seconds the planner waits to connect and for the server to answer.
    """

    prefix: str
    endpoint: str
    allow_network: bool
    credentials: Path | None
    planner_user: str
    planner_secret: Path | None
    monitor_users: tuple[str, ...]
    connect_timeout: float

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> LinkSettings:
        """Validated settings from the ``hardware`` mapping (every key required).

        Raises:
            ConfigError: a value missing, of the wrong type or form (one line).
        """
        p = "hardware"
        known = {
            "prefix", "endpoint", "allow_network", "credentials", "planner_user", "planner_secret",
            "monitor_users", "connect_timeout",
        }
        reject_unknown(cfg, known, p)
        missing = sorted(known - set(cfg))
        if missing:
            raise ConfigError(f"{p}.{missing[0]} is missing")
        allow = cfg["allow_network"]
        if not isinstance(allow, bool):
            raise ConfigError(f"{p}.allow_network = {allow!r}: expected true or false")
        endpoint = check_endpoint(cfg["endpoint"], allow)
        users = cfg["monitor_users"]
        if not isinstance(users, Sequence) or isinstance(users, str):
            raise ConfigError(f"{p}.monitor_users = {users!r}: expected a list of user names")
        planner = _user(cfg["planner_user"], f"{p}.planner_user")
        monitors = tuple(_user(u, f"{p}.monitor_users") for u in users)
        if planner in monitors:
            raise ConfigError(f"{p}.monitor_users lists the planner user {planner!r}: expected other identities")
        return cls(
            prefix=check_prefix(cfg["prefix"]),
            endpoint=endpoint,
            allow_network=allow,
            credentials=_optional_path(cfg["credentials"], f"{p}.credentials"),
            planner_user=planner,
            planner_secret=_optional_path(cfg["planner_secret"], f"{p}.planner_secret"),
            monitor_users=monitors,
            connect_timeout=get_float(cfg, "connect_timeout", p, minimum=0.1, maximum=120.0),
        )

    @property
    def keys(self) -> KeySpace:
        return KeySpace(self.prefix)

    def to_config(self) -> dict[str, Any]:
        """The plain ``hardware`` mapping of these settings (inverse of :meth:`from_config`)."""
        return {
            "prefix": self.prefix,
            "endpoint": self.endpoint,
            "allow_network": self.allow_network,
            "credentials": None if self.credentials is None else str(self.credentials),
            "planner_user": self.planner_user,
            "planner_secret": None if self.planner_secret is None else str(self.planner_secret),
            "monitor_users": list(self.monitor_users),
            "connect_timeout": self.connect_timeout,
        }


def _user(value: object, key: str) -> str:
    if not isinstance(value, str) or not _USER.match(value):
        raise ConfigError(f"{key} = {value!r}: expected a user name of letters, digits, '_', '.' or '-'")
    return value


def _optional_path(value: object, key: str) -> Path | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{key} = {value!r}: expected a file path or null")
    return Path(value)


def check_endpoint(endpoint: object, allow_network: bool) -> str:
    """``endpoint`` validated as ``<tcp|tls|quic>/<host>:<port>``, on loopback unless ``allow_network``.

    Raises:
        ConfigError: malformed, port out of range, or off loopback without ``allow_network``.
    """
    m = _ENDPOINT.match(endpoint) if isinstance(endpoint, str) else None
    if m is None or not 1 <= int(m.group(3)) <= 65535:
        raise ConfigError(f"hardware.endpoint = {endpoint!r}: expected tcp/<host>:<port> (or tls/, quic/)")
    host = m.group(2).strip("[]")
    if not allow_network and not is_loopback(host):
        raise ConfigError(
            f"hardware.endpoint = {endpoint!r} is not on the loopback interface: set hardware.allow_network=true "
            "to use a network (with a tls/ endpoint, see hardware/README.md)"
        )
    assert isinstance(endpoint, str)
    return endpoint


def is_loopback(host: str) -> bool:
    """The host is a loopback address (127.0.0.0/8, ::1) or ``localhost``."""
    if host in _LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# ----------------------------------------------------------------------------------------------
# Credentials


def read_dictionary(path: Path) -> dict[str, str]:
    """The ``user:password`` lines of a Zenoh usrpwd dictionary file.

    Raises:
        ConfigError: unreadable, empty, or a line not of the form ``user:password``.
    """
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"hardware credentials file {str(path)!r} cannot be read: {exc.strerror}") from None
    users: dict[str, str] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        user, sep, password = line.partition(":")
        if not sep or not _USER.match(user) or not password:
            raise ConfigError(f"{path}:{n}: expected a line 'user:password'")
        users[user] = password
    if not users:
        raise ConfigError(f"hardware credentials file {str(path)!r} has no 'user:password' line")
    return users


def read_secret(path: Path) -> tuple[str, str]:
    """(user, password) from a file holding one ``user:password`` line.

    Raises:
        ConfigError: unreadable or not exactly one such line.
    """
    users = read_dictionary(path)
    if len(users) != 1:
        raise ConfigError(f"hardware secret file {str(path)!r}: expected one 'user:password' line, found {len(users)}")
    return next(iter(users.items()))


# ----------------------------------------------------------------------------------------------
# Zenoh configurations

_NO_SCOUTING = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


#: Every message kind of Zenoh's access control.
ALL_MESSAGES = (
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
)


def access_rules(link: LinkSettings, users: Sequence[str] = ()) -> dict[str, Any]:
    """The router's ``access_control`` section (default deny, by user name).

    ``users`` are the dictionary's user names: those neither planner nor monitor get an explicit
    deny-all rule (the default would drop their messages too, but without a per-message decision in
    the log, so :mod:`hardware.acl_log` could not count them).
    """
    keys = link.keys
    planner_keys = [f"{link.prefix}/**"]
    state_keys = [keys.key(t) for t in STATE_TOPICS]
    rules: list[dict[str, Any]] = [
        {
            "id": "planner_in",
            "messages": ["put", "query", "declare_subscriber"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": planner_keys,
        },
        {
            "id": "planner_out",
            # The router's own subscriber and queryable declarations must reach the planner: a client sends a
            # declared publisher's messages only once it knows of a matching subscriber.
            "messages": ["put", "reply", "declare_subscriber", "declare_queryable"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": planner_keys,
        },
    ]
    subjects: list[dict[str, Any]] = [{"id": "planner", "usernames": [link.planner_user]}]
    policies: list[dict[str, Any]] = [{"rules": ["planner_in", "planner_out"], "subjects": ["planner"]}]
    if link.monitor_users:
        rules += [
            {
                "id": "monitor_watch",
                "messages": ["declare_subscriber"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": state_keys,
            },
            {
                "id": "monitor_receive",
                "messages": ["put"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": state_keys,
            },
            {
                "id": "monitor_estop",
                "messages": ["put"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [keys.estop],
            },
            {
                "id": "monitor_estop_route",
                "messages": ["declare_subscriber"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": [keys.estop],
            },
        ]
        subjects.append({"id": "monitors", "usernames": list(link.monitor_users)})
        policies.append(
            {
                "rules": ["monitor_watch", "monitor_receive", "monitor_estop", "monitor_estop_route"],
                "subjects": ["monitors"],
            }
        )
    others = sorted(set(users) - {link.planner_user} - set(link.monitor_users))
    if others:
        rules.append(
            {
                "id": "deny_all",
                "messages": list(ALL_MESSAGES),
                "flows": ["ingress", "egress"],
                "permission": "deny",
                "key_exprs": ["**"],
            }
        )
        subjects.append({"id": "others", "usernames": others})
        policies.append({"rules": ["deny_all"], "subjects": ["others"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(link: LinkSettings) -> dict[str, Any]:
    """The robot server's Zenoh configuration (router, one listener, usrpwd auth, access control).

    Raises:
        ConfigError: no credentials file configured, or it does not name the planner user.
    """
    if link.credentials is None:
        raise ConfigError(
            "hardware.credentials = null: the robot server needs a user:password dictionary file "
            "(every session authenticates; see hardware/README.md)"
        )
    users = read_dictionary(link.credentials)
    if link.planner_user not in users:
        raise ConfigError(
            f"hardware.credentials {str(link.credentials)!r} has no entry for planner user {link.planner_user!r}"
        )
    return {
        "mode": "router",
        "listen": {"endpoints": [link.endpoint]},
        "connect": {"endpoints": []},
        "scouting": _NO_SCOUTING,
        "adminspace": {"enabled": False},
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(Path(link.credentials).resolve())}}},
        "access_control": access_rules(link, list(users)),
    }


def client_config(link: LinkSettings, user: str, password: str, timeout: float | None = None) -> dict[str, Any]:
    """A client session's Zenoh configuration: connect to the endpoint only, authenticated, no scouting."""
    ms = int(1000 * (link.connect_timeout if timeout is None else timeout))
    return {
        "mode": "client",
        "connect": {"endpoints": [link.endpoint], "timeout_ms": ms, "exit_on_failure": True},
        "listen": {"endpoints": []},
        "scouting": _NO_SCOUTING,
        "transport": {"auth": {"usrpwd": {"user": user, "password": password}}},
    }


def zenoh_config(config: Mapping[str, Any]) -> Any:
    """A ``zenoh.Config`` of a configuration mapping."""
    import zenoh

    return zenoh.Config.from_json5(json.dumps(config))
