"""Who may do what on the store router: the access-control matrix, deny by default.

One table, IDENTITIES, says per Zenoh user what its process does (docs/ARCHITECTURE.md,
"Zenoh key space"): which keys it publishes, subscribes to, serves as a queryable or
asks, which liveliness tokens it declares and watches. From it come the router's
`access_control` (deploy/zenoh/router.json5, generated: `python -m deploy acl`), the
matrix in docs/ARCHITECTURE.md and the tests. Everything a rule does not allow is
denied, both ways: what a session sends (ingress) and what the router hands it
(egress), so an identity can neither put on a key nor read one it has no business with.
The robot's own processes (sim robot or driver, recorder, teleop bridge) get one user
per robot, `kind@ROBOT_ID`, limited to that robot's keys; the store-wide services
(policy server, supervisor, console, reader) one user each.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

from schemas import keys

ROUTER_CONF = Path(__file__).parent / "zenoh" / "router.json5"
DOCS_ARCHITECTURE = Path(__file__).parents[1] / "docs" / "ARCHITECTURE.md"
MATRIX_BEGIN, MATRIX_END = "<!-- acl-matrix: python -m deploy acl -->", "<!-- /acl-matrix -->"

# what each verb means in Zenoh messages: (messages, flow) pairs
# (a declared publisher sends only while it knows of a matching subscriber, so it must
# be told of them: egress declare_subscriber; a querier likewise of queryables)
VERBS: dict[str, list[tuple[tuple[str, ...], str]]] = {
    "publish": [(("put", "delete"), "ingress"), (("declare_subscriber",), "egress")],
    "subscribe": [(("declare_subscriber",), "ingress"), (("put", "delete"), "egress")],
    "serve": [(("declare_queryable", "reply"), "ingress"), (("query",), "egress")],
    "ask": [(("query",), "ingress"), (("reply", "declare_queryable"), "egress")],
    "declare": [(("liveliness_token",), "ingress")],
    "watch": [
        (("declare_liveliness_subscriber", "liveliness_query"), "ingress"),
        (("liveliness_token", "reply"), "egress"),
    ],
}


ROBOT = "{rid}"  # in a per-robot identity's key expressions: its robot's id
DEFAULT_ROBOTS = (keys.DEFAULT_ROBOT_ID,)  # the robot of deploy/docker-compose.yml


@dataclass(frozen=True)
class Identity:
    """One Zenoh user: what its process does, by verb, as key expressions.

    A per-robot identity is a template: each robot of the store gets its own user,
    `NAME@ROBOT_ID`, whose key expressions name that robot only, so one robot's
    password can neither speak for nor listen to another robot.
    """

    name: str
    does: dict[str, tuple[str, ...]] = field(default_factory=dict)
    why: str = ""
    per_robot: bool = False

    def for_robot(self, rid: str) -> Identity:
        keys.check_id(rid)
        does = {v: tuple(k.replace(ROBOT, rid) for k in ks) for v, ks in self.does.items()}
        return replace(self, name=user_of(self.name, rid), does=does, per_robot=False)


def user_of(kind: str, rid: str) -> str:
    """The Zenoh user of a per-robot process kind on one robot."""
    return f"{kind}@{keys.check_id(rid)}"


def password_env(user: str) -> str:
    """The compose.env variable holding a user's password (ZENOH_PW_SIM_ROBOT_GHOST_01)."""
    return "ZENOH_PW_" + re.sub(r"[^A-Za-z0-9]", "_", user).upper()


R = f"robot/{ROBOT}"
ROBOT_STREAMS = ("robot/*/state/**", "robot/*/camera/**", "robot/*/status")
EVERY_ROBOT_KEY = ("robot/*/**", "teleop/*/**", "handover/*/**", "policy/*/**", "supervisor/*/**")

IDENTITIES: tuple[Identity, ...] = (
    Identity(
        "sim_robot",
        {
            "publish": (f"{R}/state/**", f"{R}/camera/**", f"{R}/status", f"{R}/sim/truth"),
            "subscribe": (f"{R}/cmd/joints",),
            "serve": (f"{R}/control", f"{R}/sim/reset", f"{R}/description"),
            "declare": (f"alive/sim_robot/{ROBOT}",),
            "watch": (f"alive/sim_robot/{ROBOT}",),
        },
        "the robot: its streams out, commands in, control and reset answered",
        per_robot=True,
    ),
    Identity(
        "recorder",
        {
            "subscribe": tuple(k.replace("*", ROBOT, 1) for k in EVERY_ROBOT_KEY),
            "ask": (f"{R}/description",),  # stored in every episode
            "declare": (f"alive/recorder/{ROBOT}",),
            "watch": (f"alive/recorder/{ROBOT}",),
        },
        "reads its robot's every key and its description; sends nothing",
        per_robot=True,
    ),
    Identity(
        "teleop",
        {
            "publish": (
                f"{R}/cmd/joints",
                f"teleop/{ROBOT}/session",
                f"teleop/{ROBOT}/vr",
                f"handover/{ROBOT}/response",
            ),  # fmt: skip
            "subscribe": (
                f"{R}/state/**",
                f"{R}/status",
                f"{R}/sim/truth",
                f"teleop/{ROBOT}/vr",
                f"handover/{ROBOT}/request",
            ),  # fmt: skip
            "ask": (f"{R}/description",),
            "declare": (f"alive/teleop/{ROBOT}", f"alive/operator/{ROBOT}"),
            "watch": (f"alive/teleop/{ROBOT}",),
        },
        "the VR bridge commands its robot when handed it; its scripted operator answers "
        "that robot's handovers (sim truth is its eyes)",
        per_robot=True,
    ),
    Identity(
        "policy_server",
        {
            "publish": ("robot/*/cmd/joints", "policy/*/status"),
            "subscribe": ROBOT_STREAMS,
            "serve": ("policy/*/run",),
            "ask": ("robot/*/description",),
            "declare": ("alive/policy_server/*",),
            "watch": ("alive/policy_server/**",),
        },
        "commands a robot the supervisor started it on",
    ),
    Identity(
        "supervisor",
        {
            "publish": ("handover/*/request", "supervisor/*/recovery"),
            "subscribe": (
                "robot/*/status",
                "robot/*/state/**",
                "robot/*/cmd/joints",
                "policy/*/status",
                "handover/*/response",
            ),  # fmt: skip
            "ask": ("robot/*/control", "policy/*/run", "robot/*/description"),
            "declare": ("alive/supervisor/*",),
            "watch": ("alive/**",),
        },
        "the only one that claims control and starts policies",
    ),
    Identity(
        "console",
        {
            "publish": ("teleop/*/vr", "teleop/*/session", "handover/*/response"),
            "subscribe": (
                "robot/*/state/**",
                "robot/*/camera/**",
                "robot/*/status",
                "handover/*/request",
                "policy/*/status",
                "supervisor/*/recovery",
            ),  # fmt: skip
            "ask": ("robot/*/description",),
            "declare": ("alive/console/*", "alive/operator/*"),
            "watch": ("alive/**",),
        },
        "operators' views and VR input; the console itself decides which logged-in "
        "operator drives which robot",
    ),
    Identity(
        "reader",
        {"subscribe": EVERY_ROBOT_KEY, "ask": ("robot/*/description",), "watch": ("alive/**",)},
        "dashboards: look, never touch",
    ),
)


def identities(robots: tuple[str, ...] = DEFAULT_ROBOTS) -> list[Identity]:
    """The store's users: each per-robot template once per robot, then the store-wide ones."""
    if len(set(robots)) != len(robots) or not robots:
        raise ValueError(f"robot ids must be distinct and at least one: {robots}")
    per_robot = [i.for_robot(rid) for rid in robots for i in IDENTITIES if i.per_robot]
    out = per_robot + [i for i in IDENTITIES if not i.per_robot]
    envs = [password_env(i.name) for i in out]
    if len(set(envs)) != len(envs):
        raise ValueError(f"robot ids {robots} give two users the same password variable")
    return out


def users(robots: tuple[str, ...] = DEFAULT_ROBOTS) -> list[str]:
    return [i.name for i in identities(robots)]


def access_control(robots: tuple[str, ...] = DEFAULT_ROBOTS) -> dict:
    """The router's `access_control` section for the store's robots."""
    rules, subjects, policies = [], [], []
    for ident in identities(robots):
        subjects.append({"id": ident.name, "usernames": [ident.name]})
        ids = []
        for verb, key_exprs in ident.does.items():
            for k, (messages, flow) in enumerate(VERBS[verb]):
                rid = f"{ident.name}_{verb}_{k}"
                rules.append(
                    {
                        "id": rid,
                        "messages": list(messages),
                        "flows": [flow],
                        "permission": "allow",
                        "key_exprs": list(key_exprs),
                    }
                )
                ids.append(rid)
        policies.append({"rules": ids, "subjects": [ident.name]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


TEMPLATE = """// The store router: TLS only, a user/password per service, deny-by-default ACL.
// GENERATED by `python -m deploy acl` from deploy/acl.py (IDENTITIES): edit that, not this.
// Robots: ROBOTS (`python -m deploy acl --robot ID ...` for another store's robots).
// Used by docker-compose (eclipse/zenoh) and, in the tests, by `python -m deploy router`.
// Secrets come from `python -m deploy secrets --out deploy/secrets`, given to the router
// container as compose secrets (/run/secrets/NAME).
{
  mode: "router",
  listen: { endpoints: ["tls/0.0.0.0:7447"] },
  scouting: { multicast: { enabled: false }, gossip: { enabled: true } },
  transport: {
    link: {
      tls: {
        listen_certificate: "/run/secrets/router_cert",
        listen_private_key: "/run/secrets/router_key",
      },
    },
    // a session without a user:password line of this file cannot open
    auth: { usrpwd: { dictionary_file: "/run/secrets/zenoh_users" } },
  },
  access_control: ACCESS_CONTROL,
}
"""


def router_conf(robots: tuple[str, ...] = DEFAULT_ROBOTS) -> str:
    block = json.dumps(access_control(robots), indent=2).replace("\n", "\n  ")
    return TEMPLATE.replace("ROBOTS", ", ".join(robots)).replace("ACCESS_CONTROL", block)


def matrix_markdown() -> str:
    """The matrix for docs/ARCHITECTURE.md: identity x verb -> key expressions
    (a per-robot identity as its template: one such user per robot)."""
    verbs = list(VERBS)
    lines = ["| identity | " + " | ".join(verbs) + " | why |", "|" + "---|" * (len(verbs) + 2)]
    for ident in IDENTITIES:
        name = (
            user_of(ident.name, "ROBOT").replace("ROBOT", ROBOT) if ident.per_robot else ident.name
        )
        cells = [", ".join(f"`{k}`" for k in ident.does.get(v, ())) or "-" for v in verbs]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {ident.why} |")
    return "\n".join(lines)


def write_matrix_into(doc: Path) -> None:
    """Replace what stands between the matrix markers in `doc` with the current matrix."""
    text = doc.read_text()
    head, _, rest = text.partition(MATRIX_BEGIN)
    _, found, tail = rest.partition(MATRIX_END)
    if not found:
        raise ValueError(f"{doc} has no {MATRIX_BEGIN} ... {MATRIX_END} block")
    doc.write_text(f"{head}{MATRIX_BEGIN}\n{matrix_markdown()}\n{MATRIX_END}{tail}")
