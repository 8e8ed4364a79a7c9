"""deploy/docker-compose.yml: it validates, it matches the launcher's stack, and each of
its services, run as a local process against a router with deploy/zenoh/router.json5
(TLS, a password per service, access control), does a whole recovery.

The unauthorised-command checks run on that same secured router: a session that may
not command never reaches the robot, not even when it forges the owner's name.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
import warnings
from pathlib import Path

import httpx
import pytest
import yaml

import schemas as s
from deploy.demo import wait_http
from deploy.launcher import Launcher
from deploy.secrets import make_secrets
from deploy.stack import Service, embedded_stack
from schemas import keys
from services.fabric import (
    QueryError,
    TypedPublisher,
    TypedSubscriber,
    ZenohSettings,
    open_session,
    query,
)
from tests.conftest import ROOT, free_port, queued

COMPOSE = ROOT / "deploy" / "docker-compose.yml"
ROUTER_CONF = ROOT / "deploy" / "zenoh" / "router.json5"
RID = "ghost-01"
TORCH_FREE = ROOT / "tests" / "torch_free"  # a sitecustomize that refuses torch and lerobot
READY = {"services.teleop": "standby"}


def _compose() -> str:
    exe = shutil.which("docker-compose")
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("docker-compose missing (./pnr test installs the Debian package)")
        pytest.skip("docker-compose not installed")
    return exe


@pytest.fixture(scope="module")
def secrets_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("secrets")
    make_secrets(out)
    return out


def _env_file(path: Path) -> dict[str, str]:
    return dict(line.split("=", 1) for line in path.read_text().splitlines() if "=" in line)


def compose_config(env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [_compose(), "-f", str(COMPOSE), "config"],
        capture_output=True,
        text=True,
        env={k: v for k, v in os.environ.items() if not k.startswith(("ZENOH_PW", "PNR_API"))}
        | env,
    )


def test_compose_validates_and_refuses_to_run_without_secrets(secrets_dir):
    ok = compose_config(_env_file(secrets_dir / "compose.env"))
    assert ok.returncode == 0, ok.stderr
    doc = yaml.safe_load(ok.stdout)
    assert set(doc["services"]) == {
        "zenoh", "sim_robot", "recorder", "teleop", "policy_server", "supervisor", "console"
    }  # fmt: skip
    assert doc["services"]["zenoh"]["image"].startswith("eclipse/zenoh")
    for name, svc in doc["services"].items():
        assert svc["restart"] == "unless-stopped", name
        if name != "zenoh":
            assert "healthcheck" in svc and svc["environment"], name
    assert doc["services"]["supervisor"]["ports"][0]["published"] in (8000, "8000")
    # each container gets only the secrets it needs, and no secrets folder at all
    files = {name: Path(sec["file"]).name for name, sec in doc["secrets"].items()}
    assert "ca.key" not in files.values()  # the CA's key never leaves the host
    for name, svc in doc["services"].items():
        mounts = [v if isinstance(v, str) else v.get("source", "") for v in svc.get("volumes", [])]
        assert not any("secrets" in m for m in mounts), (name, mounts)
        given = {files[x if isinstance(x, str) else x["source"]] for x in svc.get("secrets", [])}
        want = {"router.pem", "router.key", "users.txt"} if name == "zenoh" else {"ca.pem"}
        if name == "console":
            want = {"ca.pem", "operators.txt"}
        assert given == want, (name, given)
    assert all(
        "PNR_API_TOKEN" not in svc["environment"]
        for name, svc in doc["services"].items()
        if name not in ("zenoh", "supervisor")
    )
    bad = compose_config({})
    assert bad.returncode != 0 and "deploy secrets" in bad.stderr, bad.stderr


def _module_and_flags(argv: list[str]) -> tuple[str, tuple[str, ...]]:
    """`python -m MODULE [sub] --flags`: what must agree (values are paths and hosts)."""
    module = argv[argv.index("-m") + 1]
    return module, tuple(
        sorted(
            a
            for a in argv[argv.index("-m") + 2 :]
            if not a[:1].isdigit() and (a.startswith("--") or a in ("record",))
        )
    )


def test_compose_runs_what_the_launcher_runs(secrets_dir):
    doc = yaml.safe_load(compose_config(_env_file(secrets_dir / "compose.env")).stdout)
    composed = {
        _module_and_flags(svc["command"]) for n, svc in doc["services"].items() if n != "zenoh"
    }
    launched = {
        _module_and_flags(["-m", svc.module, *svc.args])
        for svc in embedded_stack(robots=1, checkpoint="ckpt")
    }
    assert composed == launched


def test_only_the_policy_server_gets_the_image_with_torch(secrets_dir):
    """Compose builds the torch-free `services` target for everything but the policy
    server, and that target installs the lock without the `policy` extra: no torch, no
    lerobot (the secured-stack test runs those services with both imports refused)."""
    doc = yaml.safe_load(compose_config(_env_file(secrets_dir / "compose.env")).stdout)
    targets = {n: svc["build"]["target"] for n, svc in doc["services"].items() if "build" in svc}
    assert targets.pop("policy_server") == "policy"
    assert set(targets.values()) == {"services"} and "supervisor" in targets
    stages = {
        line.split()[-1]: line
        for line in (ROOT / "deploy" / "Dockerfile").read_text().splitlines()
        if line.startswith("FROM ")
    }
    assert {"services", "policy", "build-services", "build-policy"} <= set(stages)
    uv = shutil.which("uv") or str(ROOT / ".tools" / "bin" / "uv")

    def locked(*extra: str) -> set[str]:
        out = subprocess.run(
            [uv, "export", "--frozen", "--no-dev", "--no-hashes", "--no-emit-project", *extra],
            cwd=ROOT, capture_output=True, text=True, check=True,
        ).stdout  # fmt: skip
        return {ln.split("==")[0] for ln in out.splitlines() if "==" in ln}

    services, policy = locked(), locked("--extra", "policy")
    assert not {"torch", "lerobot", "torchvision"} & services
    assert {"torch", "lerobot"} <= policy and services < policy


def _local(value: str, subst: dict[str, str]) -> str:
    for a, b in subst.items():
        value = value.replace(a, b)
    return value


@pytest.fixture
def secured_stack(tmp_path, secrets_dir, checkpoint):
    """Compose's services as local processes against the compose router config."""
    zport, port = free_port(), free_port()
    data = tmp_path / "data"
    shutil.copytree(checkpoint, data / "checkpoints" / "ftact")
    env = _env_file(secrets_dir / "compose.env")
    doc = yaml.safe_load(compose_config(env).stdout)
    subst = {
        "tls/zenoh:7447": f"tls/localhost:{zport}",
        "/data": str(data),
        **{  # each compose secret at /run/secrets/NAME: the file it names
            f"/run/secrets/{name}": str(secrets_dir / Path(sec["file"]).name)
            for name, sec in doc["secrets"].items()
        },
    }
    conf = tmp_path / "router.json5"
    conf.write_text(_local(ROUTER_CONF.read_text(), subst))
    services = [
        Service(
            "router",
            "deploy",
            ("router", "--listen", f"tls/127.0.0.1:{zport}"),
            env={"ZENOH_CONFIG": str(conf)},
        )
    ]
    for name, svc in doc["services"].items():
        if name == "zenoh":
            continue
        argv = [_local(a, subst) for a in svc["command"]]
        module = argv[argv.index("-m") + 1]
        if "--port" in argv:  # the supervisor's, or a free one for the console
            argv[argv.index("--port") + 1] = str(
                port if module == "services.supervisor" else free_port()
            )
        svc_env = {k: _local(str(v), subst) for k, v in svc["environment"].items()}
        if svc["build"]["target"] == "services":  # the torch-free image: no torch here either
            svc_env["PYTHONPATH"] = str(TORCH_FREE)
        services.append(
            Service(
                name,
                module,
                tuple(argv[argv.index("-m") + 2 :]),
                ready=READY.get(module, "ready"),
                env=svc_env,
            )
        )
    launcher = Launcher(services, tmp_path / "logs")
    try:
        launcher.start(ready_timeout_s=180)
        yield _secured(zport, port, env, secrets_dir, data)
    finally:
        launcher.stop()


def _secured(zport: int, port: int, env: dict, secrets_dir: Path, data: Path):
    creds = {
        u: p
        for u, p in (ln.split(":", 1) for ln in (secrets_dir / "users.txt").read_text().split())
    }

    def session(user: str, password: str | None = None):
        return open_session(
            ZenohSettings(
                mode="client",
                connect=[f"tls/localhost:{zport}"],
                tls_root_ca=secrets_dir / "ca.pem",
                username=user,
                password=creds[user] if password is None else password,
            )
        )

    return f"http://127.0.0.1:{port}", env["PNR_API_TOKEN"], session, data


MARK = 0.123  # joint targets no policy or operator would send


@pytest.mark.timeout(600)  # 150-290 s on CI's two workers: the default 300 s is for hangs
def test_compose_services_recover_on_the_secured_router(secured_stack):
    base, token, session, data = secured_stack
    with pytest.raises(Exception, match="(?i)unable to connect|connect"):
        session("console", "wrong-password").close()
    observer, intruder = session(f"recorder@{RID}"), session("console")
    try:
        seen = TypedSubscriber(
            observer, keys.cmd_joints(RID), s.JointCommand, handler="queue", capacity=100_000
        )
        status = TypedSubscriber(observer, keys.status(RID), s.RobotStatus, handler="latest")
        wait_http(base, 30)
        r = httpx.post(
            f"{base}/v1/recoveries",
            json={"robot_id": RID, "case": "fallen_bottle"},
            headers={"Authorization": f"Bearer {token}"},
            timeout=10,
        )
        assert r.status_code == 202, r.text
        rid = r.json()["id"]
        assert httpx.post(f"{base}/v1/recoveries", json={"robot_id": RID, "case": "x"},
                          timeout=5).status_code == 401  # fmt: skip
        # the intruder forges the policy's name while the policy owns the robot
        forged = TypedPublisher(intruder, keys.cmd_joints(RID), s.JointCommand)
        for _ in range(50):
            forged.put(
                s.JointCommand(
                    stamp_ns=time.time_ns(),
                    position=[MARK] * 10,
                    source=s.CommandSource.POLICY,
                    sender=keys.policy_client_id(RID),
                )
            )
            time.sleep(0.02)
        with pytest.raises(QueryError):
            claim = s.ControlRequest(
                action=s.ControlAction.CLAIM, client_id="intruder", source=s.CommandSource.TELEOP
            )
            query(intruder, keys.control(RID), claim, s.ControlReply, timeout=2.0)
        end = time.monotonic() + 240
        doc = {}
        while time.monotonic() < end:
            doc = httpx.get(
                f"{base}/v1/recoveries/{rid}",
                timeout=5,
                headers={"Authorization": f"Bearer {token}"},
            ).json()
            if doc["state"] in ("succeeded", "resolved_by_operator", "failed"):
                break
            time.sleep(0.5)
        if doc.get("state") == "failed" and "could not finish" in (doc.get("reason") or ""):
            # the operator got the handover through the secured router and drove, but the
            # scripted stand-in missed physically: its success is test_recovery_e2e's subject
            warnings.warn(f"the scripted operator could not finish: {doc['reason']}", stacklevel=1)
        else:
            assert doc.get("state") == "resolved_by_operator", _why(doc, data.parent / "logs")
        time.sleep(1.5)  # the bridge sees the release in the robot's status (on change)
        cmds = queued(seen)
        time.sleep(0.5)
        assert not queued(seen)  # the robot was taken back: nobody streams to it any more
        assert any(c.source == s.CommandSource.POLICY for c in cmds)  # the allowed path works
        assert any(c.source == s.CommandSource.TELEOP for c in cmds)  # and the handover
        assert not any(c.position[0] == MARK for c in cmds)  # the forged ones never arrived
        st = status.recv(timeout=3)
        assert st is not None and st[0].owner is None  # released: not the intruder, not teleop
        assert list((data / "episodes").glob("*.mcap"))  # the recorder, via the router
    finally:
        observer.close()
        intruder.close()


def _why(doc: dict, logs: Path) -> str:
    """What a failed recovery says, with every service's last lines: a dict's repr alone is
    cut short in pytest's report, and the reason was the part lost."""
    events = [f"{e.get('kind')} {e.get('stage')} {e.get('message')}" for e in doc.get("events", [])]
    tails = [f"--- {f.name}\n" + "\n".join(f.read_text().splitlines()[-25:])
             for f in sorted(logs.glob("*.log"))]  # fmt: skip
    return "\n".join([f"state {doc.get('state')}, reason {doc.get('reason')}", *events, *tails])


def test_deploy_secrets_rewrites_secret_files_private_even_over_open_ones(tmp_path):
    out = tmp_path / "s"
    make_secrets(out)
    for name in ("users.txt", "compose.env", "ca.key", "router.key"):
        (out / name).chmod(0o644)  # as an old version, a copy or an editor left them
    first = (out / "users.txt").read_text()
    make_secrets(out)
    for name in ("users.txt", "compose.env", "ca.key", "router.key"):
        assert (out / name).stat().st_mode & 0o777 == 0o600, name
    for name in ("ca.pem", "router.pem"):
        assert (out / name).stat().st_mode & 0o777 == 0o644, name
    assert (out / "users.txt").read_text() != first  # new passwords, not the old file
    assert not list(out.glob(".*.tmp"))


def test_the_router_config_is_the_generated_matrix():
    from deploy.acl import IDENTITIES, router_conf

    assert ROUTER_CONF.read_text() == router_conf(), "run: python -m deploy acl"
    from deploy.acl import DOCS_ARCHITECTURE, matrix_markdown

    assert matrix_markdown() in DOCS_ARCHITECTURE.read_text(), "run: python -m deploy acl"
    from deploy.acl import identities, users

    assert users() == [i.name for i in identities()]  # the secrets make exactly these
    assert {i.name for i in IDENTITIES} == {u.split("@")[0] for u in users()}


def test_each_identity_may_do_only_its_job(secured_stack):
    """What an attacker with a store password tried before deny-by-default (issue 19):
    fake liveliness tokens and queryables, forged state, VR input, policy errors and
    handover answers, each from an identity whose process does not do that."""
    from services.fabric import LivelinessWatcher

    base, token, session, data = secured_stack
    reader, console, recorder = session("reader"), session("console"), session(f"recorder@{RID}")
    try:
        watch = LivelinessWatcher(reader)
        assert watch.wait_for("sim_robot", RID, timeout=60)  # the real ones are seen
        fakes = [
            console.liveliness().declare_token(keys.alive("policy_server", "forged")),
            recorder.liveliness().declare_token(keys.alive("sim_robot", "ghost-09")),
        ]
        asked: list = []
        fake_q = console.declare_queryable(keys.control(RID), lambda q: asked.append(q))
        got: dict[str, list] = {k: [] for k in ("joints", "vr", "policy", "handover")}
        subs = [
            reader.declare_subscriber(keys.joints(RID), lambda smp: got["joints"].append(smp)),
            reader.declare_subscriber(keys.teleop_vr(RID), lambda smp: got["vr"].append(smp)),
            reader.declare_subscriber(
                keys.policy_status(RID), lambda smp: got["policy"].append(smp)
            ),
            reader.declare_subscriber(
                keys.handover_response(RID), lambda smp: got["handover"].append(smp)
            ),
        ]
        time.sleep(1.0)
        marker = b'"forged"'
        console.put(keys.joints(RID), b'{"forged": 1}')  # state only the robot publishes
        recorder.put(keys.teleop_vr(RID), b'{"forged": 2}')  # VR only teleop/console send
        console.put(keys.policy_status(RID), b'{"forged": "error"}')  # a forced escalation
        recorder.put(keys.handover_response(RID), b'{"forged": "finished"}')
        sup = session("supervisor")  # the one identity that claims control
        try:
            reply = query(sup, keys.control(RID), s.ControlRequest(action="query"),
                          s.ControlReply, timeout=5.0)  # fmt: skip
            assert reply.ok  # answered by the robot, not by the console's fake queryable
        finally:
            sup.close()
        time.sleep(2.0)
        for what, samples in got.items():
            forged = [x for x in samples if marker in x.payload.to_bytes()]
            assert not forged, f"a forged {what} message arrived"
        assert got["joints"]  # while the robot's own stream flows to the reader
        assert not asked  # the fake queryable never saw a query
        assert not watch.is_alive("policy_server", "forged")
        assert not watch.is_alive("sim_robot", "ghost-09")
        assert watch.is_alive("policy_server", "policy-server")
        with pytest.raises(QueryError):  # and the read-only identity may not even ask
            query(reader, keys.control(RID), s.ControlRequest(action="query"), s.ControlReply,
                  timeout=2.0)  # fmt: skip
        for sub in subs:
            sub.undeclare()
        fake_q.undeclare()
        for tok in fakes:
            tok.undeclare()
        watch.close()
    finally:
        for z in (reader, console, recorder):
            z.close()


def test_fuzz_from_every_identity_stops_nothing(secured_stack, tmp_path):
    """test_fuzz's payloads on every key and queryable, from each store identity in turn,
    through the secured router: what the ACL lets through is refused and counted by the
    service it reaches, and no service dies or restarts (issue 19)."""
    import random

    from deploy.acl import users
    from services.fabric import LivelinessWatcher
    from tests.samples import all_messages
    from tests.test_fuzz import _latest_status, crafted

    base, token, session, data = secured_stack
    rng = random.Random(19)
    samples = {type(m): m for m in all_messages()}
    reader = session("reader")
    try:
        watch = LivelinessWatcher(reader)
        assert watch.wait_for("sim_robot", RID, timeout=60)
        before = _latest_status(reader).rejected_commands
        for user in users():
            z = session(user)
            try:
                for topic in keys.TOPICS:
                    payloads = crafted(topic.model, samples[topic.model])[:25]
                    payloads += [rng.randbytes(rng.randint(1, 2000)) for _ in range(5)]
                    for p in payloads:
                        z.put(topic.key(RID), p)
                for key_of, req_model, _reply in keys.QUERYABLES.values():
                    for p in crafted(req_model, samples[req_model])[:3]:
                        list(z.get(key_of(RID), payload=p, timeout=0.5))
            finally:
                z.close()
        time.sleep(2.0)
        for kind, ident in (("sim_robot", RID), ("recorder", RID), ("teleop", RID),
                            ("policy_server", "policy-server")):  # fmt: skip
            assert watch.is_alive(kind, ident), f"{kind} {ident} is gone"
        auth = {"Authorization": f"Bearer {token}"}
        assert httpx.get(f"{base}/v1/robots", headers=auth, timeout=10).status_code == 200
        after = _latest_status(reader)
        assert after.rejected_commands > before  # teleop's and the policy's bad commands
        restarted = [f.name for f in (tmp_path / "logs").glob("*.log")
                     if "restart 1" in f.read_text()]  # fmt: skip
        assert not restarted, restarted
        watch.close()
    finally:
        reader.close()


OTHER = "ghost-02"


def test_a_robots_users_reach_only_that_robot(tmp_path):
    """Two robots in one store: each robot's own users (sim_robot@ID, recorder@ID,
    teleop@ID) neither speak for nor listen to the other robot, on a real TLS router
    with the generated per-robot access control (issue 19, "per identity and per robot")."""
    import sys

    from deploy.acl import router_conf
    from deploy.compose import override_yaml
    from services.fabric import LivelinessWatcher

    robots = (RID, OTHER)
    sec = tmp_path / "secrets"
    creds = make_secrets(sec, robots=robots)
    zport = free_port()
    subst = {
        "/run/secrets/router_cert": str(sec / "router.pem"),
        "/run/secrets/router_key": str(sec / "router.key"),
        "/run/secrets/zenoh_users": str(sec / "users.txt"),
    }
    conf = tmp_path / "router.json5"
    conf.write_text(_local(router_conf(robots), subst))
    settings = {
        user: ZenohSettings(mode="client", connect=[f"tls/localhost:{zport}"],
                            tls_root_ca=sec / "ca.pem", username=user, password=pw)
        for user, pw in creds.items()
    }  # fmt: skip
    launcher = Launcher(
        [Service("router", "deploy", ("router", "--listen", f"tls/127.0.0.1:{zport}"),
                 env={"ZENOH_CONFIG": str(conf)})],
        tmp_path / "logs",
    )  # fmt: skip
    launcher.start(ready_timeout_s=60)
    z = {u: open_session(settings[u]) for u in
         (f"sim_robot@{RID}", f"sim_robot@{OTHER}", f"recorder@{RID}", f"recorder@{OTHER}",
          f"teleop@{RID}", f"teleop@{OTHER}", "supervisor")}  # fmt: skip
    try:
        got: dict[str, list[bytes]] = {k: [] for k in ("a_state", "leak", "b_state", "a_cmd")}

        def into(name):
            return lambda smp: got[name].append(smp.payload.to_bytes())

        subs = [
            z[f"recorder@{RID}"].declare_subscriber(keys.joints(RID), into("a_state")),
            z[f"recorder@{OTHER}"].declare_subscriber(keys.joints(RID), into("leak")),
            z[f"recorder@{OTHER}"].declare_subscriber(keys.joints(OTHER), into("b_state")),
            z[f"sim_robot@{RID}"].declare_subscriber(keys.cmd_joints(RID), into("a_cmd")),
        ]
        watch = LivelinessWatcher(z["supervisor"])
        time.sleep(1.0)
        z[f"sim_robot@{OTHER}"].put(keys.joints(RID), b"B speaking for A")
        z[f"sim_robot@{RID}"].put(keys.joints(RID), b"A")
        z[f"sim_robot@{OTHER}"].put(keys.joints(OTHER), b"B")
        z[f"teleop@{OTHER}"].put(keys.cmd_joints(RID), b"B's teleop commanding A")
        z[f"teleop@{RID}"].put(keys.cmd_joints(RID), b"A's teleop")
        tokens = [
            z[f"sim_robot@{OTHER}"].liveliness().declare_token(keys.alive("sim_robot", RID)),
            z[f"sim_robot@{OTHER}"].liveliness().declare_token(keys.alive("sim_robot", OTHER)),
        ]
        assert watch.wait_for("sim_robot", OTHER, timeout=10)  # its own token is seen
        time.sleep(1.5)
        assert got == {"a_state": [b"A"], "leak": [], "b_state": [b"B"], "a_cmd": [b"A's teleop"]}
        assert not watch.is_alive("sim_robot", RID)  # B may not pretend to be A
        # the container health check works under the robot's own identity, and only there
        token = z[f"sim_robot@{RID}"].liveliness().declare_token(keys.alive("sim_robot", RID))
        for user, want in ((f"sim_robot@{RID}", 0), (f"sim_robot@{OTHER}", 1)):
            env = {
                **{k: v for k, v in os.environ.items() if not k.startswith("PNR_SIM_")},
                "PNR_SIM_ZENOH__MODE": "client",
                "PNR_SIM_ZENOH__CONNECT": f'["tls/localhost:{zport}"]',
                "PNR_SIM_ZENOH__TLS_ROOT_CA": str(sec / "ca.pem"),
                "PNR_SIM_ZENOH__USERNAME": user,
                "PNR_SIM_ZENOH__PASSWORD": creds[user],
            }
            health = subprocess.run(
                [sys.executable, "-m", "deploy", "health", "sim_robot", RID,
                 "--settings-of", "sim_robot", "--timeout", "3"],
                cwd=ROOT, env=env, capture_output=True, text=True, timeout=60,
            )  # fmt: skip
            assert health.returncode == want, (user, health.stdout, health.stderr)
        for x in (*subs, *tokens, token):
            x.undeclare()
        watch.close()
    finally:
        for s_ in z.values():
            s_.close()
        launcher.stop()
    # the compose override for the second robot runs its services as its own users
    override = tmp_path / "robots.yml"
    override.write_text(override_yaml([OTHER]))
    env = _env_file(sec / "compose.env")
    ok = subprocess.run(
        [_compose(), "-f", str(COMPOSE), "-f", str(override), "config"],
        capture_output=True, text=True,
        env={k: v for k, v in os.environ.items() if not k.startswith(("ZENOH_PW", "PNR_API"))}
        | env,
    )  # fmt: skip
    assert ok.returncode == 0, ok.stderr
    doc = yaml.safe_load(ok.stdout)["services"]
    sim = doc[f"sim_robot-{OTHER}"]
    assert sim["command"][sim["command"].index("--robot-id") + 1] == OTHER
    assert sim["environment"]["PNR_SIM_ZENOH__USERNAME"] == f"sim_robot@{OTHER}"
    assert sim["environment"]["PNR_SIM_ZENOH__PASSWORD"] == creds[f"sim_robot@{OTHER}"]
    assert doc[f"teleop-{OTHER}"]["environment"]["PNR_TELEOP_ZENOH__USERNAME"] == f"teleop@{OTHER}"
    assert doc["sim_robot"]["environment"]["PNR_SIM_ZENOH__USERNAME"] == f"sim_robot@{RID}"
