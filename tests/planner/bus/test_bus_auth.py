"""Authenticated operator control over Zenoh: the users file, the access-control policy,
the loopback-only rule without credentials, and real sessions on 127.0.0.1 (operators
control, viewers only watch, a wrong password gets nowhere), end to end in a rehearsal.

Real sessions use OS-chosen free ports and are all closed; nothing here asserts a
duration: every wait is on a condition with a generous deadline.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

import planner.bus.config as bus_module
from planner.bus.auth import LOCAL_VIEWER, PASSWORD_ENV, BusAuth, Credentials, access_control
from planner.bus.config import BusConfig, open_zenoh, zenoh_config
from planner.bus.endpoints import free_local_endpoint, is_loopback_endpoint
from planner.bus.errors import BusAuthError, BusConfigError, BusRefusedError
from planner.bus.messages import EventMessage, RoundMessage
from planner.bus.monitor_side import (
    MessageUpdate,
    MonitorBus,
    SnapshotDone,
    discover_missions,
    may_control,
    send_control,
)
from planner.bus.options import add_zenoh_arguments, bus_config_from_args, credentials_from_args
from planner.bus.planner_side import PlannerBus
from planner.bus.tls import BusTls
from tests.planner.bus.support import PASSWORDS, USERS_TOML, private, wait_for

ROOT = Path(__file__).resolve().parents[3]
SC1 = ROOT / "missions" / "scenario1.toml"
MISSION = "scenario1"


@pytest.fixture
def users_file(tmp_path) -> Path:
    return private(tmp_path / "users.toml", USERS_TOML)


@pytest.fixture
def auth(users_file) -> BusAuth:
    return BusAuth.load(users_file)


def _planner(auth: BusAuth | None, mission: str = MISSION) -> BusConfig:
    return BusConfig(mission, "peer", listen=(free_local_endpoint(),), auth=auth,
                     credentials=auth.identity if auth else None)


def _client(planner: BusConfig, user: str | None, password: str | None = None,
            **kw) -> BusConfig:
    creds = None if user is None else Credentials(user, password or PASSWORDS[user])
    return BusConfig(planner.mission, "client", connect=planner.listen, credentials=creds,
                     connect_timeout_s=kw.pop("connect_timeout_s", 2.0), **kw)


# ----------------------------------------------------------------------------- the users file


def test_users_file_gives_users_roles_and_the_planners_identity(auth, users_file):
    """[users.NAME] tables with password and role; [planner] is the planner's identity;
    the Zenoh dictionary is ``user:password`` lines; no password in any repr."""
    assert [(u.name, u.role) for u in auth.users] == [("ops", "operator"),
                                                      ("viewer", "viewer")]
    assert auth.identity == Credentials("planner", "planner-own-pw")
    assert auth.dictionary() == (f"ops:{PASSWORDS['ops']}\nviewer:{PASSWORDS['viewer']}\n")
    assert auth.describe() == "1 operator(s), 1 viewer(s)"
    shown = repr(auth) + repr(_planner(auth)) + _planner(auth).describe()
    for secret in (*PASSWORDS.values(), "planner-own-pw"):
        assert secret not in shown
    local = auth.with_local_viewer()
    assert local.credentials_of(LOCAL_VIEWER) is not None
    assert local.with_local_viewer() is local and auth.credentials_of(LOCAL_VIEWER) is None


@pytest.mark.parametrize("text, mode, needle", [
    (USERS_TOML, 0o644, "readable by every user"),
    ("[users.ops]\npassword = \"x\"\n", 0o600, "no role"),
    ("[users.ops]\npassword = \"x\"\nrole = \"admin\"\n", 0o600, "role 'admin' is not one of"),
    ("[users.ops]\npassword = \"\"\nrole = \"viewer\"\n", 0o600, "password is empty"),
    ("[users.\"a:b\"]\npassword = \"x\"\nrole = \"viewer\"\n", 0o600, "invalid Zenoh user name"),
    ("[users.ops]\npassword = \"x\"\nrole = \"viewer\"\nlevel = 3\n", 0o600, "unknown key"),
    ("[people.ops]\npassword = \"x\"\n", 0o600, "unknown table"),
    ("users = 3\n", 0o600, "no [users.NAME] tables"),
    ("[users.ops\n", 0o600, "not TOML"),
    ("[users.ops]\npassword = \"x\"\nrole = \"viewer\"\n[planner]\nuser = \"p\"\n", 0o600,
     "[planner] needs exactly user and password"),
])
def test_a_bad_users_file_is_one_clear_error(tmp_path, text, mode, needle):
    path = tmp_path / "users.toml"
    path.write_text(text, encoding="utf-8")
    path.chmod(mode)
    with pytest.raises(BusConfigError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        BusAuth.load(path)
    with pytest.raises(BusConfigError, match="No such file"):
        BusAuth.load(tmp_path / "missing.toml")


def test_the_policy_lets_operators_control_and_viewers_only_read(auth):
    """Default deny; viewers get only the read rules; operators also get the control
    query (ingress) and its reply (egress); nobody may put on the planner's side."""
    acl = access_control(auth, BusConfig(MISSION).keys)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    policy = {tuple(p["subjects"]): set(p["rules"]) for p in acl["policies"]}
    subjects = {s["id"]: s["usernames"] for s in acl["subjects"]}
    assert subjects == {"viewers": ["viewer"], "operators": ["ops"]}
    control = {i for i, r in rules.items() if f"hazfleet/{MISSION}/control" in r["key_exprs"]}
    assert control == {"control_query", "control_reply"}
    assert rules["control_query"]["flows"] == ["ingress"]
    assert rules["control_query"]["messages"] == ["query"]
    assert rules["control_reply"]["flows"] == ["egress"]
    assert not policy[("viewers",)] & control
    assert control <= policy[("operators",)]
    assert policy[("viewers",)] <= policy[("operators",)]
    for r in rules.values():
        if "ingress" in r["flows"]:
            assert not {"put", "delete"} & set(r["messages"]), r


# ----------------------------------------------------------------------------- open only on loopback


@pytest.mark.parametrize("endpoint, local", [
    ("tcp/127.0.0.1:7447", True), ("tcp/127.9.8.7:1", True), ("tcp/[::1]:7447", True),
    ("tcp/localhost:7447", True), ("unixsock-stream//tmp/z.sock", True),
    ("tcp/0.0.0.0:7447", False), ("tcp/[::]:7447", False), ("tcp/10.0.0.2:7447", False),
    ("tls/planner.example:7447", False), ("udp/192.168.1.5:7447", False),
])
def test_loopback_endpoints(endpoint, local):
    assert is_loopback_endpoint(endpoint) is local


def test_without_credentials_the_planner_listens_on_loopback_only(auth, caplog):
    """The default is 127.0.0.1; listening beyond loopback or scouting without users is
    refused, unless --zenoh-insecure (which warns at open); with users it is allowed."""
    assert BusConfig(MISSION).listen == ("tcp/127.0.0.1:7447",)
    with pytest.raises(BusConfigError, match="without --zenoh-auth"):
        BusConfig(MISSION, listen=("tcp/0.0.0.0:7447",))
    with pytest.raises(BusConfigError, match="multicast scouting without --zenoh-auth"):
        BusConfig(MISSION, multicast_scouting=True)
    BusConfig(MISSION, listen=("tcp/0.0.0.0:7447",), auth=auth)
    BusConfig(MISSION, listen=("tcp/0.0.0.0:7447",), insecure=True)
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    with pytest.raises(BusConfigError, match="without --zenoh-auth"):
        bus_config_from_args(parser.parse_args(["--zenoh-listen", "tcp/0.0.0.0:7447"]), "m",
                             "peer")
    # a client never listens and may connect anywhere
    BusConfig(MISSION, "client", connect=("tcp/10.0.0.2:7447",))
    with pytest.raises(BusConfigError, match="lets nobody in"):
        BusConfig(MISSION, "client", auth=auth)
    # --zenoh-insecure: opened, loudly
    port = free_local_endpoint().rsplit(":", 1)[1]
    with caplog.at_level("WARNING", logger="planner.bus"):
        with PlannerBus(BusConfig(MISSION, listen=(f"tcp/0.0.0.0:{port}",), insecure=True)):
            pass
    assert any("no authentication" in r.getMessage() for r in caplog.records)


def test_client_password_comes_from_a_file_or_the_environment(tmp_path):
    """--zenoh-user with --zenoh-password-file (first line) or $HAZFLEET_ZENOH_PASSWORD;
    a user with neither, or a password file with no user, is a usage error."""
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser, listen=False)
    pw = private(tmp_path / "pw", "s3cret pass\nignored\n")
    args = parser.parse_args(["--zenoh-user", "ops", "--zenoh-password-file", str(pw)])
    assert credentials_from_args(args, {}) == Credentials("ops", "s3cret pass")
    args = parser.parse_args(["--zenoh-user", "ops"])
    assert credentials_from_args(args, {PASSWORD_ENV: "from-env"}) == \
        Credentials("ops", "from-env")
    with pytest.raises(BusConfigError, match="needs a password"):
        credentials_from_args(args, {})
    with pytest.raises(BusConfigError, match="needs --zenoh-user"):
        credentials_from_args(parser.parse_args(["--zenoh-password-file", str(pw)]), {})
    assert credentials_from_args(parser.parse_args([]), {PASSWORD_ENV: "x"}) is None
    z = zenoh_config(BusConfig(MISSION, "client", credentials=Credentials("ops", "pw")))
    assert json.loads(z.get_json("transport/auth/usrpwd/user")) == "ops"


def test_the_dictionary_file_is_private_and_removed_once_zenoh_read_it(auth, monkeypatch):
    """The planner's usrpwd dictionary is written 0600 in a 0700 directory for
    zenoh.open to read, and is gone when open returns (Zenoh read it; clients still get
    in afterwards)."""
    seen: list[tuple[str, int, int, str]] = []
    real_open = zenoh.open

    def spying_open(config):
        path = json.loads(config.get_json("transport/auth/usrpwd/dictionary_file"))
        seen.append((path, stat.S_IMODE(os.stat(path).st_mode),
                     stat.S_IMODE(os.stat(os.path.dirname(path)).st_mode),
                     Path(path).read_text()))
        return real_open(config)

    monkeypatch.setattr(bus_module.zenoh, "open", spying_open)
    cfg = _planner(auth)
    session = open_zenoh(cfg)
    try:
        monkeypatch.setattr(bus_module.zenoh, "open", real_open)
        (path, mode, dir_mode, text), = seen
        assert (mode, dir_mode) == (0o600, 0o700) and text == auth.dictionary()
        assert not os.path.exists(path) and not os.path.exists(os.path.dirname(path))
        client = open_zenoh(_client(cfg, "viewer"))
        client.close()
    finally:
        session.close()
    with pytest.raises(BusConfigError, match="dictionary file"):
        zenoh_config(cfg)


# ----------------------------------------------------------------------------- real sessions


@pytest.mark.asyncio
async def test_operators_control_viewers_watch_wrong_passwords_get_nowhere(auth):
    """One planner with users: the operator's control is answered; the viewer's never
    reaches the handler and is reported as refused (no permission); a wrong password,
    an unknown user and no credentials fail at open as authentication failures; the
    viewer's monitor gets the snapshot and live state, and its own puts reach nobody."""
    cfg = _planner(auth)
    calls: list[tuple[str, str | None, str]] = []
    with PlannerBus(cfg) as bus:
        bus.serve_control(lambda a, v, w: calls.append((a, v, w)) or None)
        bus.publish_round(1, "sensing", total_rounds=5)
        ack = await send_control(_client(cfg, "ops"), "pause")
        assert ack == {"accepted": True, "action": "pause", "vehicle": None, "reason": ""}
        assert calls == [("pause", None, "ops")]
        with pytest.raises(BusRefusedError, match="refused: no permission for user 'viewer'"):
            await send_control(_client(cfg, "viewer"), "resume")
        for who, password in (("ops", "wrong"), ("viewer", PASSWORDS["ops"]),
                              ("nobody", "x")):
            with pytest.raises(BusAuthError, match=f"authentication failed: .* user '{who}'"):
                await send_control(_client(cfg, who, password), "resume")
        with pytest.raises(BusAuthError, match="requires authentication"):
            await send_control(_client(cfg, None), "resume")
        assert calls == [("pause", None, "ops")]  # nothing else reached the planner
        assert await discover_missions(cfg.listen, timeout_s=2.0,
                                       credentials=Credentials("viewer",
                                                               PASSWORDS["viewer"])) == [MISSION]

        # the viewer watches: snapshot on join, then live messages
        async with MonitorBus(_client(cfg, "viewer")) as viewer, \
                MonitorBus(_client(cfg, "ops")) as ops:
            got: dict[str, list] = {"viewer": [], "ops": []}

            async def drain(name, mon):
                async for update in mon.updates():
                    got[name].append(update)

            tasks = [asyncio.create_task(drain("viewer", viewer)),
                     asyncio.create_task(drain("ops", ops))]
            try:
                await wait_for(lambda: any(isinstance(u, SnapshotDone) and u.received
                                           for u in got["viewer"]), 10.0, "viewer snapshot")
                # a viewer's raw session: its put on a data key and a fake planner token
                raw = open_zenoh(_client(cfg, "viewer"))
                try:
                    raw.put(cfg.keys.round, json.dumps({"forged": True}))
                    token = raw.liveliness().declare_token(cfg.keys.alive_planner + "x")
                    bus.publish_round(2, "sensing")

                    def round2(name):
                        return any(isinstance(u, MessageUpdate)
                                   and isinstance(u.message, RoundMessage)
                                   and u.message.round == 2 for u in got[name])

                    await wait_for(lambda: round2("viewer") and round2("ops"), 10.0,
                                   "round 2 at both monitors")
                    token.undeclare()
                finally:
                    raw.close()
                forged = [u for u in got["ops"] if "forged" in repr(u)
                          or getattr(u, "key", "").endswith("alive/plannerx")]
                assert not forged
            finally:
                for t in tasks:
                    t.cancel()
                await asyncio.gather(*tasks, return_exceptions=True)


@pytest.mark.asyncio
async def test_the_control_check_tells_operators_from_viewers_and_journals_nothing(auth):
    """``hazfleet/M/control/check`` (what the live map asks before it offers controls):
    an operator's monitor gets ``may control``, a viewer's query is dropped by access
    control (no), and on an open loopback bus anyone may; before the planner takes
    control nobody is told yes. The check never reaches the control handler."""
    cfg = _planner(auth)
    calls: list[tuple[str, str | None, str]] = []
    with PlannerBus(cfg) as bus:
        async with MonitorBus(_client(cfg, "ops")) as ops, \
                MonitorBus(_client(cfg, "viewer")) as viewer:
            assert await ops.may_control(timeout_s=1.0) is False  # no control served yet
            bus.serve_control(lambda a, v, w: calls.append((a, v, w)) or None)
            assert await ops.may_control() is True
            assert await viewer.may_control() is False
            ack = await ops.send_control("pause", who="ops (web)")
            assert ack["accepted"] is True
            with pytest.raises(BusRefusedError, match="no permission for user 'viewer'"):
                await viewer.send_control("resume")
    assert calls == [("pause", None, "ops (web)")]
    open_cfg = _planner(None)
    with PlannerBus(open_cfg) as bus:
        bus.serve_control(lambda a, v, w: None)
        session = open_zenoh(_client(open_cfg, None))
        try:
            assert await may_control(session, open_cfg.keys) is True
        finally:
            session.close()


def _cli(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    full_env = {k: v for k, v in os.environ.items() if k != PASSWORD_ENV}
    full_env.update(env or {})
    return subprocess.run([sys.executable, "-m", "planner.cli", "-vv", *argv], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, env=full_env)


def test_hazfleet_control_reports_refusals_and_bad_passwords(auth, tmp_path):
    """``hazfleet control``: exit 0 for an operator; exit 1 with "refused: no permission"
    for a viewer and "authentication failed" for a wrong password (the planner's handler
    never sees either); exit 2 for a user without a password. No password in the
    output."""
    cfg = _planner(auth)
    ops_pw = private(tmp_path / "ops.pw", PASSWORDS["ops"] + "\n")
    calls: list[tuple[str, str | None, str]] = []
    base = ("control", "--mission", MISSION, "--zenoh-connect", cfg.listen[0], "--timeout", "3")
    with PlannerBus(cfg) as bus:
        bus.serve_control(lambda a, v, w: calls.append((a, v, w)) or None)
        ok = _cli(*base[:1], "pause", *base[1:], "--zenoh-user", "ops",
                  "--zenoh-password-file", str(ops_pw))
        assert ok.returncode == 0, ok.stderr
        assert "pause accepted" in ok.stdout
        viewer = _cli(*base[:1], "resume", *base[1:], "--zenoh-user", "viewer",
                      env={PASSWORD_ENV: PASSWORDS["viewer"]})
        assert viewer.returncode == 1
        assert "refused: no permission" in viewer.stderr
        wrong = _cli(*base[:1], "resume", *base[1:], "--zenoh-user", "ops",
                     env={PASSWORD_ENV: "not the password"})
        assert wrong.returncode == 1 and "authentication failed" in wrong.stderr
        nopw = _cli(*base[:1], "resume", *base[1:], "--zenoh-user", "ops")
        assert nopw.returncode == 2 and "needs a password" in nopw.stderr
        once = _cli("monitor", "--mission", MISSION, "--zenoh-connect", cfg.listen[0],
                    "--once", "--timeout", "3", "--zenoh-user", "viewer",
                    env={PASSWORD_ENV: "wrong"})
        assert once.returncode == 1  # the dashboard writes its errors to its console
        assert "authentication failed" in once.stdout + once.stderr
    assert calls == [("pause", None, "ops")]
    for proc in (ok, viewer, wrong, nopw, once):
        for secret in PASSWORDS.values():
            assert secret not in proc.stdout + proc.stderr


# ----------------------------------------------------------------------------- a whole mission


def _control_cli(endpoint: str, action: str, user: str, password_file: Path,
                 *extra: str) -> subprocess.CompletedProcess:
    return _cli("control", action, *extra, "--mission", MISSION, "--zenoh-connect", endpoint,
                "--zenoh-user", user, "--zenoh-password-file", str(password_file),
                "--timeout", "5")


@pytest.mark.asyncio
@pytest.mark.timeout(300)
async def test_operator_pauses_between_rounds_and_resumes_viewers_change_nothing(
        auth, tmp_path):
    """A rehearsal whose bus lets in an operator and a viewer. In round 1 the viewer's
    pause is refused and changes nothing; the operator's ``hazfleet control pause``
    holds the mission after the round it lands in (no next round starts); while it
    holds, the viewer's pause and resume (``hazfleet control``, exit 1, "refused: no
    permission") and the operator's wrong password (exit 1, "authentication failed")
    leave it paused, and the operator's recall of a vehicle the mission lacks is
    refused with the reason; the operator's resume goes on to the end. The viewer's
    monitor sees it on the events topic; the journal records every command that
    reached the planner, accepted or refused, and nothing from the viewer."""
    from hazmodel.scenario import load_scenario
    from planner.mission.journal import JournalReader
    from planner.mission.stages import Stage
    from planner.service.rehearsal import RehearsalOptions, rehearse

    pw = {u: private(tmp_path / f"{u}.pw", PASSWORDS[u] + "\n") for u in PASSWORDS}
    bad = private(tmp_path / "bad.pw", "guess\n")
    journal = tmp_path / "journal.sqlite"
    events: list[EventMessage] = []
    steps: list[str] = []
    tasks: list[asyncio.Task] = []
    failures: list[BaseException] = []

    async def collect(cfg: BusConfig) -> None:
        async with MonitorBus(_client(cfg, "viewer", connect_timeout_s=5.0)) as mon:
            async for update in mon.updates():
                if isinstance(update, MessageUpdate) and isinstance(update.message,
                                                                    EventMessage):
                    events.append(update.message)
                    if update.message.kind == "mission_finished":
                        return

    async def cli(*args) -> subprocess.CompletedProcess:
        return await asyncio.to_thread(_control_cli, *args)

    async def operate(service, cfg: BusConfig) -> None:
        m = service.machine
        endpoint = cfg.listen[0]
        try:
            with pytest.raises(BusRefusedError, match="no permission"):
                await send_control(_client(cfg, "viewer"), "pause")
            assert m.paused is False  # it never reached the planner
            ok = await cli(endpoint, "pause", "ops", pw["ops"])
            assert ok.returncode == 0 and "pause accepted" in ok.stdout, ok.stderr
            await wait_for(lambda: m.stage is Stage.PAUSED, 120.0, "the pause after a round")
            held = len(m.records)
            steps.append("paused")
            for action in ("pause", "resume"):
                viewer = await cli(endpoint, action, "viewer", pw["viewer"])
                assert viewer.returncode == 1, viewer.stderr
                assert "refused: no permission" in viewer.stderr
            wrong = await cli(endpoint, "resume", "ops", bad)
            assert wrong.returncode == 1 and "authentication failed" in wrong.stderr, \
                wrong.stderr
            unknown = await cli(endpoint, "recall", "ops", pw["ops"], "uav9")
            assert unknown.returncode == 1 and "no vehicle 'uav9'" in unknown.stderr
            assert m.stage is Stage.PAUSED and m.paused and len(m.records) == held
            steps.append("still paused")
            ok = await cli(endpoint, "resume", "ops", pw["ops"])
            assert ok.returncode == 0, ok.stderr
            await wait_for(lambda: len(m.records) > held or m.ended is not None, 120.0,
                           "the round after the resume")
            steps.append("resumed")
        except BaseException as error:  # reported after the rehearsal
            failures.append(error)
            raise

    def on_start(service, _fleet, bus_cfg):
        loop = asyncio.get_running_loop()
        tasks.append(loop.create_task(collect(bus_cfg)))
        started = []

        def on_event(kind, info):
            if kind == "round_started" and info["round"] == 1 and not started:
                started.append(1)
                tasks.append(loop.create_task(operate(service, bus_cfg)))
        service.add_listener(on_event)

    result = await rehearse(load_scenario(SC1),
                            RehearsalOptions(seed=0, speedup=1000.0, zenoh_auth=auth,
                                             journal=journal),
                            on_start=on_start)
    await asyncio.wait_for(asyncio.gather(*tasks, return_exceptions=True), 60)
    if failures:
        raise failures[0]
    assert steps == ["paused", "still paused", "resumed"]
    ended = result.outcome.ended
    assert ended is not None and ended.reason != "aborted by the operator"

    with JournalReader(journal) as reader:
        ops = [(e.round, json.loads(e.body)) for e in reader.events() if e.kind == "operator"]
        published = [(a.round, json.loads(a.body)) for a in reader.actions()
                     if a.kind == "publish"]
    assert [(o["action"], o["vehicle"], o["who"], bool(o["refused"])) for _, o in ops] == [
        ("pause", None, "ops", False), ("recall", "uav9", "ops", True),
        ("resume", None, "ops", False)]
    said = [(r, b["fields"]["kind"], b["fields"]["message"]) for r, b in published
            if b["topic"] == "event" and (b["fields"]["kind"].startswith("operator")
                                          or b["fields"]["kind"] == "paused")]
    assert [k for _, k, _ in said] == ["operator", "paused", "operator_refused", "operator"]
    pause_round = ops[0][0]
    assert said[1][0] == pause_round  # held after the round the pause landed in
    assert "pause (ops)" in said[0][2] and "uav9" in said[2][2]
    assert not any("viewer" in text for _, _, text in said)
    shown = [e.kind for e in events if e.kind.startswith("operator") or e.kind == "paused"]
    assert shown == ["operator", "paused", "operator_refused", "operator"]
    raw = b"".join(f.read_bytes() for f in tmp_path.glob("journal.sqlite*"))
    for secret in PASSWORDS.values():
        assert secret.encode() not in raw


def test_run_and_rehearse_take_the_users_file(users_file, tmp_path, capsys):
    """``run``/``rehearse`` read --zenoh-auth (a bad or world-readable file: one line,
    exit 2) and refuse a non-loopback listen without it; a rehearsal's dashboard joins
    as its own random viewer, known to the planner's dictionary only."""
    from hazmodel.scenario import load_scenario
    from planner.cli import main
    from planner.service.rehearsal import RehearsalOptions, _bus_config

    loose = tmp_path / "loose.toml"
    loose.write_text(USERS_TOML)
    loose.chmod(0o644)
    for argv, needle in (
            (["--zenoh-auth", str(loose)], "readable by every user"),
            (["--zenoh-listen", "tcp/0.0.0.0:7447"], "without --zenoh-auth"),
            (["--zenoh-multicast"], "multicast scouting without --zenoh-auth")):
        for command in (["run", str(SC1), "--connect", "udpin:127.0.0.1:0"],
                        ["rehearse", str(SC1), "--monitor", "none"]):
            assert main([*command, *argv, "--out", str(tmp_path / "out")]) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and needle in err[0], err
    auth = BusAuth.load(users_file)
    cfg = _bus_config(load_scenario(SC1), RehearsalOptions(zenoh_auth=auth, monitor="tui"))
    viewer = cfg.auth.credentials_of(LOCAL_VIEWER)
    assert viewer is not None and cfg.auth.names("operator") == ["ops"]
    assert f"{LOCAL_VIEWER}:{viewer.password}\n" in cfg.auth.dictionary()
    assert viewer.password not in USERS_TOML
    plain = _bus_config(load_scenario(SC1), RehearsalOptions(zenoh_auth=auth))
    assert plain.auth is auth and plain.credentials == auth.identity


# ----------------------------------------------------------------------------- TLS


def _certificates(directory: Path) -> dict[str, str]:
    """A CA, a certificate for 127.0.0.1/localhost signed by it (server and client use),
    another for a client, and an unrelated CA; PEM files, keys 0600."""
    pytest.importorskip("cryptography")  # in the test extra
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def build(cn: str, issuer: x509.Name, key, sign_key, ca: bool) -> x509.Certificate:
        b = (x509.CertificateBuilder().subject_name(name(cn)).issuer_name(issuer)
             .public_key(key.public_key()).serial_number(x509.random_serial_number())
             .not_valid_before(now - datetime.timedelta(days=1))
             .not_valid_after(now + datetime.timedelta(days=2))
             .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
        if ca:
            b = b.add_extension(x509.KeyUsage(
                digital_signature=True, key_cert_sign=True, crl_sign=True,
                content_commitment=False, key_encipherment=False, data_encipherment=False,
                key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
        else:
            b = b.add_extension(x509.SubjectAlternativeName(
                [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                critical=False).add_extension(x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                    critical=False)
        return b.sign(sign_key, hashes.SHA256())

    files: dict[str, str] = {}

    def write(label: str, cert: x509.Certificate, key=None) -> None:
        pem = directory / f"{label}.pem"
        pem.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        files[label] = str(pem)
        if key is not None:
            path = directory / f"{label}.key"
            path.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                               serialization.PrivateFormat.PKCS8,
                                               serialization.NoEncryption()))
            path.chmod(0o600)
            files[f"{label}_key"] = str(path)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    write("ca", build("hazfleet test CA", name("hazfleet test CA"), ca_key, ca_key, True))
    other_key = ec.generate_private_key(ec.SECP256R1())
    write("other_ca", build("another CA", name("another CA"), other_key, other_key, True))
    for label in ("planner", "client"):
        key = ec.generate_private_key(ec.SECP256R1())
        write(label, build(label, name("hazfleet test CA"), key, ca_key, False), key)
    return files


@pytest.mark.asyncio
async def test_tls_endpoints_with_users_and_mutual_tls(auth, tmp_path):
    """A planner on tls/127.0.0.1:PORT with users: an operator whose client checks the
    planner's certificate against the CA is answered; with mutual TLS (the planner
    given the CA) a client without a certificate, or checking against another CA, is
    not let in (reported as an authentication failure); a viewer over TLS still only
    watches. A tls/ endpoint with no TLS files is a usage error."""
    files = _certificates(tmp_path)
    port = free_local_endpoint().rsplit(":", 1)[1]
    endpoint = f"tls/127.0.0.1:{port}"
    with pytest.raises(BusConfigError, match="needs TLS files"):
        BusConfig(MISSION, listen=(endpoint,), auth=auth)
    server_only = BusTls(cert=files["planner"], key=files["planner_key"])
    check_ca = BusTls(ca=files["ca"])
    mutual = BusTls(ca=files["ca"], cert=files["planner"], key=files["planner_key"])
    client_cert = BusTls(ca=files["ca"], cert=files["client"],
                                    key=files["client_key"])
    wrong_ca = BusTls(ca=files["other_ca"], cert=files["client"],
                                 key=files["client_key"])

    def client(user: str, tls) -> BusConfig:
        return _client(BusConfig(MISSION, "peer", listen=(endpoint,), auth=auth, tls=mutual),
                       user, tls=tls)

    planner = BusConfig(MISSION, "peer", listen=(endpoint,), auth=auth, tls=server_only)
    z = zenoh_config(planner, dictionary_file="/nonexistent")
    assert json.loads(z.get_json("transport/link/tls/listen_certificate")) == files["planner"]
    assert json.loads(z.get_json("transport/link/tls/enable_mtls")) is False
    with PlannerBus(planner) as bus:
        bus.serve_control(lambda a, v, w: None)
        ack = await send_control(client("ops", check_ca), "pause")
        assert ack["accepted"] is True
    with PlannerBus(BusConfig(MISSION, "peer", listen=(endpoint,), auth=auth,
                              tls=mutual)) as bus:
        bus.serve_control(lambda a, v, w: None)
        assert (await send_control(client("ops", client_cert), "pause"))["accepted"] is True
        with pytest.raises(BusRefusedError, match="no permission"):
            await send_control(client("viewer", client_cert), "pause")
        for tls in (check_ca, wrong_ca):
            with pytest.raises(BusAuthError, match="TLS settings"):
                await send_control(client("ops", tls), "pause")
