"""Who may use the bus: users and roles, credentials, password files, Zenoh access control.

A planner given a users file (:meth:`BusAuth.load`, TOML; docs/bus.md,
"Authentication and access control") lets in only those users; :func:`access_control`
turns their roles into the Zenoh policy of the planner's session (viewers read,
operators also send control requests). A client authenticates with
:class:`Credentials` (its password from a file, :func:`read_password_file`, or
:data:`PASSWORD_ENV`). Secrets files must be private to their owner
(:func:`check_private_file`).
"""

from __future__ import annotations

import logging
import os
import re
import secrets
import stat
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from planner.bus.errors import BusConfigError
from planner.bus.keys import KeySpace

log = logging.getLogger("planner.bus")  # one logger name for the whole bus, as before the split

#: where a client's Zenoh password may come from besides ``--zenoh-password-file`` (never
#: the command line, where every user of the machine can read it)
PASSWORD_ENV = "HAZFLEET_ZENOH_PASSWORD"

BusRole = Literal["operator", "viewer"]
ROLES: tuple[BusRole, ...] = ("operator", "viewer")

#: the viewer a rehearsal adds for its own dashboard (a random password, in memory only)
LOCAL_VIEWER = "hazfleet-local-viewer"

_USER = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.@-]{0,63}$")


def check_user(name: object, what: str = "Zenoh user name") -> str:
    """Return ``name`` if it can be a Zenoh user name (no ``:``, no spaces), else raise."""
    if not isinstance(name, str) or not _USER.match(name):
        raise BusConfigError(f"invalid {what} {name!r}: use 1-64 letters, digits, '_', '.', "
                             "'@' or '-', starting with a letter or digit")
    return name


def _check_password(password: object, whose: str) -> str:
    if not isinstance(password, str) or not password:
        raise BusConfigError(f"{whose}: the password is empty")
    if password != password.strip() or any(c in password for c in "\r\n\0"):
        raise BusConfigError(f"{whose}: a password may not hold line breaks or begin or end "
                             "with white space")
    if len(password) > 256:
        raise BusConfigError(f"{whose}: the password is longer than 256 characters")
    return password


@dataclass(frozen=True)
class Credentials:
    """A Zenoh user name and password (the password never appears in ``repr``)."""

    user: str
    password: str = field(repr=False)

    def __post_init__(self) -> None:
        check_user(self.user)
        _check_password(self.password, f"user {self.user!r}")


@dataclass(frozen=True)
class BusUser:
    """One user the planner lets in, and what they may do (see :func:`access_control`)."""

    name: str
    password: str = field(repr=False)
    role: BusRole = "viewer"

    def __post_init__(self) -> None:
        check_user(self.name)
        _check_password(self.password, f"user {self.name!r}")
        if self.role not in ROLES:
            raise BusConfigError(f"user {self.name!r}: role {self.role!r} is not one of "
                                 f"{', '.join(ROLES)}")


def check_private_file(path: Path, what: str) -> None:
    """Refuse a secrets file everyone may read; warn when its group may."""
    try:
        mode = path.stat().st_mode
    except OSError as error:
        raise BusConfigError(f"{what} {path}: {error.strerror or error}") from None
    if mode & stat.S_IROTH:
        raise BusConfigError(f"{what} {path} is readable by every user of this machine: "
                             f"chmod 600 {path}")
    if mode & (stat.S_IRGRP | stat.S_IWGRP):
        log.warning("%s %s is readable by its group (chmod 600 keeps it private)", what, path)


@dataclass(frozen=True)
class BusAuth:
    """Who may connect to the planner's session, and as what.

    ``users``: each one's name, password and role (``operator``: read everything and
    control; ``viewer``: read state, events, snapshot and liveliness only). From them
    the planner's session gets a Zenoh ``usrpwd`` dictionary (written to a private
    temporary file only while ``zenoh.open`` reads it) and an access-control policy
    (:func:`access_control`). ``identity``: the planner's own credentials, used only
    when it connects (``--zenoh-connect``) to a peer that requires them.
    """

    users: tuple[BusUser, ...]
    identity: Credentials | None = None
    source: str = ""

    def __post_init__(self) -> None:
        users = tuple(self.users)
        if not users:
            raise BusConfigError(f"{self.source or 'Zenoh users'}: no users")
        names = [u.name for u in users]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise BusConfigError(f"{self.source or 'Zenoh users'}: user(s) listed twice: "
                                 f"{', '.join(twice)}")
        object.__setattr__(self, "users", users)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> BusAuth:
        """Read a users file (TOML; see docs/bus.md)::

            [users.alice]
            password = "..."
            role = "operator"      # or "viewer"

            [planner]              # optional: the planner's own identity
            user = "planner"
            password = "..."

        Raises :class:`BusConfigError` (one line) for a missing, unreadable, malformed or
        world-readable file.
        """
        path = Path(path)
        what = "Zenoh users file"
        check_private_file(path, what)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as error:
            raise BusConfigError(f"{what} {path}: {error.strerror or error}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
            raise BusConfigError(f"{what} {path}: not TOML: {error}") from None
        unknown = set(data) - {"users", "planner"}
        if unknown:
            raise BusConfigError(f"{what} {path}: unknown table(s) "
                                 f"{', '.join(sorted(unknown))} (expected [users.NAME] and "
                                 "[planner])")
        table = data.get("users")
        if not isinstance(table, dict) or not table:
            raise BusConfigError(f"{what} {path}: no [users.NAME] tables")
        users = []
        for name, entry in table.items():
            if not isinstance(entry, dict):
                raise BusConfigError(f"{what} {path}: users.{name} is not a table")
            extra = set(entry) - {"password", "role"}
            if extra:
                raise BusConfigError(f"{what} {path}: users.{name}: unknown key(s) "
                                     f"{', '.join(sorted(extra))} (password, role)")
            if "role" not in entry:
                raise BusConfigError(f"{what} {path}: users.{name}: no role "
                                     f"({' or '.join(ROLES)})")
            try:
                users.append(BusUser(name, entry.get("password", ""), entry["role"]))
            except BusConfigError as error:
                raise BusConfigError(f"{what} {path}: {error}") from None
        identity = None
        if "planner" in data:
            entry = data["planner"]
            if not isinstance(entry, dict) or set(entry) != {"user", "password"}:
                raise BusConfigError(f"{what} {path}: [planner] needs exactly user and "
                                     "password")
            try:
                identity = Credentials(entry["user"], entry["password"])
            except BusConfigError as error:
                raise BusConfigError(f"{what} {path}: planner: {error}") from None
        return cls(tuple(users), identity, source=str(path))

    def names(self, role: BusRole) -> list[str]:
        return [u.name for u in self.users if u.role == role]

    def dictionary(self) -> str:
        """The Zenoh ``usrpwd`` dictionary: ``user:password`` lines."""
        return "".join(f"{u.name}:{u.password}\n" for u in self.users)

    def with_local_viewer(self) -> BusAuth:
        """These users plus :data:`LOCAL_VIEWER` with a fresh random password (a
        rehearsal's own dashboard); the same object if it is there already."""
        if LOCAL_VIEWER in (u.name for u in self.users):
            return self
        user = BusUser(LOCAL_VIEWER, secrets.token_urlsafe(24), "viewer")
        return replace(self, users=(*self.users, user))

    def credentials_of(self, name: str) -> Credentials | None:
        for u in self.users:
            if u.name == name:
                return Credentials(u.name, u.password)
        return None

    def describe(self) -> str:
        ops, viewers = len(self.names("operator")), len(self.names("viewer"))
        return f"{ops} operator(s), {viewers} viewer(s)"


def access_control(auth: BusAuth, keys: KeySpace) -> dict[str, Any]:
    """The planner session's Zenoh ``access_control`` (default deny), keyed by the
    authenticated user name.

    Everyone listed (viewers and operators) may: receive the mission's puts and
    liveliness tokens, declare subscribers on ``hazfleet/M/**`` and liveliness
    subscribers on ``hazfleet/M/alive/**``, ask the snapshot (query in, reply out),
    query liveliness (``hazfleet/M/alive/**`` and ``hazfleet/*/alive/planner`` for
    discovery) and declare a monitor's token under ``hazfleet/M/alive/monitors/``.
    Operators may also query ``hazfleet/M/control`` (and ``hazfleet/M/control/check``,
    which tells a monitor it may control) and get their replies. Nobody may put
    or delete anything on the planner's side. A denied query is dropped by Zenoh: the
    asking side gets no reply (see :func:`send_control`).
    """
    p = keys.prefix

    def rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict:
        return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
                "key_exprs": key_exprs}

    read_rules = [
        rule("state_out", "egress", ["put", "declare_queryable"], [f"{p}/**"]),
        rule("alive_out", "egress", ["liveliness_token"], [f"{p}/alive/**"]),
        rule("snapshot_reply", "egress", ["reply"], [f"{p}/snapshot"]),
        rule("subscribe", "ingress", ["declare_subscriber"], [f"{p}/**"]),
        rule("subscribe_alive", "ingress", ["declare_liveliness_subscriber"],
             [f"{p}/alive/**"]),
        rule("ask_alive", "ingress", ["liveliness_query"],
             [f"{p}/alive/**", KeySpace.PLANNERS]),
        rule("snapshot_query", "ingress", ["query"], [f"{p}/snapshot"]),
        rule("monitor_token", "ingress", ["liveliness_token"], [f"{p}/alive/monitors/*"]),
    ]
    control_rules = [
        rule("control_query", "ingress", ["query"], [keys.control, keys.control_check]),
        rule("control_reply", "egress", ["reply"], [keys.control, keys.control_check]),
    ]
    subjects = []
    policies = []
    viewers, operators = auth.names("viewer"), auth.names("operator")
    if viewers:
        subjects.append({"id": "viewers", "usernames": viewers})
        policies.append({"rules": [r["id"] for r in read_rules], "subjects": ["viewers"]})
    if operators:
        subjects.append({"id": "operators", "usernames": operators})
        policies.append({"rules": [r["id"] for r in read_rules + control_rules],
                         "subjects": ["operators"]})
    return {"enabled": True, "default_permission": "deny", "rules": read_rules + control_rules,
            "subjects": subjects, "policies": policies}


def read_password_file(path: str | os.PathLike[str]) -> str:
    """The first line of ``path`` (its line break removed)."""
    path = Path(path)
    check_private_file(path, "Zenoh password file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise BusConfigError(f"Zenoh password file {path}: "
                             f"{getattr(error, 'strerror', None) or error}") from None
    return text.splitlines()[0] if text.strip() else ""
