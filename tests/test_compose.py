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
from tests.test_policy_server import checkpoint  # noqa: F401 - the tiny FTACT fixture

COMPOSE = ROOT / "deploy" / "docker-compose.yml"
ROUTER_CONF = ROOT / "deploy" / "zenoh" / "router.json5"
RID = "ghost-01"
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
        "zenoh", "sim_robot", "recorder", "teleop", "policy_server", "supervisor"
    }  # fmt: skip
    assert doc["services"]["zenoh"]["image"].startswith("eclipse/zenoh")
    for name, svc in doc["services"].items():
        assert svc["restart"] == "unless-stopped", name
        if name != "zenoh":
            assert "healthcheck" in svc and svc["environment"], name
    assert doc["services"]["supervisor"]["ports"][0]["published"] in (8000, "8000")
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


def _local(value: str, subst: dict[str, str]) -> str:
    for a, b in subst.items():
        value = value.replace(a, b)
    return value


@pytest.fixture
def secured_stack(tmp_path, secrets_dir, checkpoint):  # noqa: F811
    """Compose's services as local processes against the compose router config."""
    zport, port = free_port(), free_port()
    data = tmp_path / "data"
    shutil.copytree(checkpoint, data / "checkpoints" / "ftact")
    subst = {
        "tls/zenoh:7447": f"tls/localhost:{zport}",
        "/etc/pnr/secrets": str(secrets_dir),
        "/data": str(data),
    }
    conf = tmp_path / "router.json5"
    conf.write_text(_local(ROUTER_CONF.read_text(), subst))
    env = _env_file(secrets_dir / "compose.env")
    doc = yaml.safe_load(compose_config(env).stdout)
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
        if "--port" in argv:
            argv[argv.index("--port") + 1] = str(port)
        module = argv[argv.index("-m") + 1]
        services.append(
            Service(
                name,
                module,
                tuple(argv[argv.index("-m") + 2 :]),
                ready=READY.get(module, "ready"),
                env={k: _local(str(v), subst) for k, v in svc["environment"].items()},
            )
        )
    launcher = Launcher(services, tmp_path / "logs")
    launcher.start(ready_timeout_s=180)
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

    yield f"http://127.0.0.1:{port}", env["PNR_API_TOKEN"], session, data
    launcher.stop()


MARK = 0.123  # joint targets no policy or operator would send


def test_compose_services_recover_on_the_secured_router(secured_stack):
    base, token, session, data = secured_stack
    with pytest.raises(Exception, match="(?i)unable to connect|connect"):
        session("console", "wrong-password").close()
    observer, intruder = session("recorder"), session("console")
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
        assert doc["state"] == "resolved_by_operator", doc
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
