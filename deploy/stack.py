"""The embedded stack: which processes run, with which flags, in which order.

One list, used by the local launcher (`deploy up`, `deploy demo`, and the stacks
`recorder collect` and `trainer eval` start for themselves) and checked
against deploy/docker-compose.yml by the tests, so the two cannot drift apart.
Endpoints are not flags here: the launcher passes them to every child by
environment (`PNR_<PROCESS>_ZENOH__CONNECT`), as compose does.
"""

from __future__ import annotations

import json
import random
import socket
from dataclasses import dataclass, field
from pathlib import Path

# the environment prefix of each process's settings model
ENV_PREFIX = {
    "sim_robot": "PNR_SIM_",
    "services.teleop": "PNR_TELEOP_",
    "recorder": "PNR_REC_",
    "services.policy_server": "PNR_POLICY_",
    "services.supervisor": "PNR_SUPERVISOR_",
    "services.console": "PNR_CONSOLE_",
}


@dataclass(frozen=True)
class Service:
    """One child process: `python -m MODULE ARGS`, up once `ready` is printed."""

    name: str
    module: str
    args: tuple[str, ...] = ()
    ready: str = "ready"
    env: dict[str, str] = field(default_factory=dict)

    @property
    def argv(self) -> list[str]:
        return ["-m", self.module, *self.args]

    def zenoh_env(self, endpoint: str, mode: str = "peer") -> dict[str, str]:
        """The environment that points this process at the router."""
        prefix = ENV_PREFIX.get(self.module)
        if prefix is None:
            return {}
        return {
            f"{prefix}ZENOH__CONNECT": json.dumps([endpoint]),
            f"{prefix}ZENOH__MODE": mode,
        }


def robot_ids(robots: int) -> list[str]:
    return [f"ghost-{i + 1:02d}" for i in range(robots)]


_HANDED_OUT: set[int] = set()


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_port() -> int:
    """A loopback port nobody listens on now (for a stack of one's own).

    Drawn below the kernel's ephemeral range: a port from `bind(0)` is one the kernel also
    gives the local end of outgoing connections, so a Zenoh session connecting meanwhile
    could take it before the server meant for it binds (CI at 7e63b54 lost the console's
    port that way). Random, so concurrent stacks rarely draw alike, checked by binding,
    and never handed out twice by one process."""
    low = _ephemeral_low()
    for _ in range(200):
        port = random.randrange(max(1024, low - 12000), low)
        if port in _HANDED_OUT:
            continue
        with socket.socket() as sock:
            try:
                sock.bind(("127.0.0.1", port))
            except OSError:
                continue
        _HANDED_OUT.add(port)
        return port
    raise RuntimeError(f"no free loopback port below {low}")


def sim_service(
    rid: str,
    clock: str = "realtime",
    scenario: int = 0,
    cameras: bool = True,
    split: str | None = None,
    variation: str | None = None,
    lockstep_images: str | None = None,
) -> Service:
    """One simulated robot; split, variation and lockstep_images (all | wanted) left out
    keep the robot's defaults."""
    args = ["--robot-id", rid, "--clock", clock, "--scenario", str(scenario)]
    if split is not None:
        args += ["--split", split]
    if variation is not None:
        args += ["--variation", variation]
    if lockstep_images is not None:
        args += ["--lockstep-images", lockstep_images]
    if not cameras:
        args.append("--no-cameras")
    return Service(f"sim_robot:{rid}", "sim_robot", tuple(args))


def recorder_service(rid: str, out: Path) -> Service:
    return Service(f"recorder:{rid}", "recorder", ("record", "--robot-id", rid, "--out", str(out)))


def teleop_service(rid: str, scripted: bool = False) -> Service:
    """The VR bridge; `scripted`: with the scripted operator on standby for handovers."""
    if scripted:
        args = ("--scripted", "--robot-id", rid, "--operator", "scripted")
        return Service(f"teleop:{rid}", "services.teleop", args, ready="standby")
    return Service(f"teleop:{rid}", "services.teleop", ("--robot-id", rid))


def policy_service(
    checkpoint_roots: list[str] | None = None,
    torch_threads: int | None = None,
    wrench_input: str = "live",
) -> Service:
    """The policy server; `checkpoint_roots` narrows the folders it may load from,
    `torch_threads` sets its CPU threads per inference (default: the server's),
    `wrench_input` mean gives FTACT its training data's mean wrench (an ablation)."""
    env = {}
    if checkpoint_roots is not None:
        env["PNR_POLICY_CHECKPOINT_ROOTS"] = json.dumps(checkpoint_roots)
    if torch_threads is not None:
        env["PNR_POLICY_TORCH_THREADS"] = str(torch_threads)
    if wrench_input != "live":
        env["PNR_POLICY_WRENCH_INPUT"] = wrench_input
    return Service("policy_server", "services.policy_server", env=env)


def embedded_stack(
    robots: int = 1,
    port: int = 8000,
    data: Path = Path("data"),
    checkpoint: str | None = None,
    clock: str = "realtime",
    scenario: int = 0,
    cameras: bool = True,
    host: str = "127.0.0.1",
    console_port: int | None = 8100,
    handover: str = "scripted",
) -> list[Service]:
    """Robots first (the others wait for them), the supervisor and the operator console
    last. `handover`: who takes escalations, the scripted operator (the simulation's
    stand-in) or people at the console (`console_port` None: no console)."""
    if handover not in ("scripted", "console"):
        raise ValueError(f"handover must be scripted or console, not {handover!r}")
    rids = robot_ids(robots)
    out = [sim_service(rid, clock, scenario + i, cameras) for i, rid in enumerate(rids)]
    for rid in rids:
        out.append(recorder_service(rid, data / "episodes"))
        out.append(teleop_service(rid, scripted=handover == "scripted"))
    out.append(policy_service())
    sup = ["--host", host, "--port", str(port), "--db", str(data / "supervisor.sqlite")]
    if checkpoint:
        sup += ["--checkpoint", checkpoint]
    out.append(Service("supervisor", "services.supervisor", tuple(sup)))
    if console_port is not None:
        con = ["--host", host, "--port", str(console_port)]
        con += [a for rid in rids for a in ("--robot-id", rid)]
        con += ["--operators-file", str(data / "operators.txt")]
        out.append(Service("console", "services.console", tuple(con)))
    return out


def router_service(endpoint: str) -> Service:
    """The embedded router (compose runs the eclipse/zenoh image instead)."""
    return Service("router", "deploy", ("router", "--listen", endpoint))


def stack_env(services: list[Service], endpoint: str, mode: str = "peer") -> dict[str, str]:
    """Every service's Zenoh endpoint settings, as one environment for the launcher."""
    env: dict[str, str] = {}
    for svc in services:
        env.update(svc.zenoh_env(endpoint, mode))
    return env
