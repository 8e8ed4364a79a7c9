"""Who may do what on the store router: the access-control matrix, deny by default.

One table, IDENTITIES, says per Zenoh user what its process does (docs/ARCHITECTURE.md,
"Zenoh key space"): which keys it publishes, subscribes to, serves as a queryable or
asks, which liveliness tokens it declares and watches. From it come the router's
`access_control` (deploy/zenoh/router.json5, generated: `python -m deploy acl`), the
matrix in docs/ARCHITECTURE.md and the tests. Everything a rule does not allow is
denied, both ways: what a session sends (ingress) and what the router hands it
(egress), so an identity can neither put on a key nor read one it has no business with.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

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


@dataclass(frozen=True)
class Identity:
    """One Zenoh user: what its process does, by verb, as key expressions."""

    name: str
    does: dict[str, tuple[str, ...]] = field(default_factory=dict)
    why: str = ""


ROBOT_STREAMS = ("robot/*/state/**", "robot/*/camera/**", "robot/*/status")
EVERY_ROBOT_KEY = ("robot/*/**", "teleop/*/**", "handover/*/**", "policy/*/**", "supervisor/*/**")

IDENTITIES: tuple[Identity, ...] = (
    Identity(
        "sim_robot",
        {
            "publish": (*ROBOT_STREAMS, "robot/*/sim/truth"),
            "subscribe": ("robot/*/cmd/joints",),
            "serve": ("robot/*/control", "robot/*/sim/reset"),
            "declare": ("alive/sim_robot/*",),
            "watch": ("alive/sim_robot/**",),
        },
        "the robot: its streams out, commands in, control and reset answered",
    ),
    Identity(
        "recorder",
        {
            "subscribe": EVERY_ROBOT_KEY,
            "declare": ("alive/recorder/*",),
            "watch": ("alive/recorder/**",),
        },
        "reads a robot's every key; sends nothing",
    ),
    Identity(
        "teleop",
        {
            "publish": (
                "robot/*/cmd/joints",
                "teleop/*/session",
                "teleop/*/vr",
                "handover/*/response",
            ),  # fmt: skip
            "subscribe": (
                "robot/*/state/**",
                "robot/*/status",
                "robot/*/sim/truth",
                "teleop/*/vr",
                "handover/*/request",
            ),  # fmt: skip
            "declare": ("alive/teleop/*", "alive/operator/*"),
            "watch": ("alive/teleop/**",),
        },
        "the VR bridge commands the robot it was handed; its scripted operator answers "
        "handovers (sim truth is its eyes)",
    ),
    Identity(
        "policy_server",
        {
            "publish": ("robot/*/cmd/joints", "policy/*/status"),
            "subscribe": ROBOT_STREAMS,
            "serve": ("policy/*/run",),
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
            "ask": ("robot/*/control", "policy/*/run"),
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
            "declare": ("alive/console/*", "alive/operator/*"),
            "watch": ("alive/**",),
        },
        "operators' views and VR input; the console itself decides which logged-in "
        "operator drives which robot",
    ),
    Identity(
        "reader",
        {"subscribe": EVERY_ROBOT_KEY, "watch": ("alive/**",)},
        "dashboards: look, never touch",
    ),
)


def access_control() -> dict:
    """The router's `access_control` section for IDENTITIES."""
    rules, subjects, policies = [], [], []
    for ident in IDENTITIES:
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


def router_conf() -> str:
    block = json.dumps(access_control(), indent=2).replace("\n", "\n  ")
    return TEMPLATE.replace("ACCESS_CONTROL", block)


def matrix_markdown() -> str:
    """The matrix for docs/ARCHITECTURE.md: identity x verb -> key expressions."""
    verbs = list(VERBS)
    lines = ["| identity | " + " | ".join(verbs) + " | why |", "|" + "---|" * (len(verbs) + 2)]
    for ident in IDENTITIES:
        cells = [", ".join(f"`{k}`" for k in ident.does.get(v, ())) or "-" for v in verbs]
        lines.append(f"| {ident.name} | " + " | ".join(cells) + f" | {ident.why} |")
    return "\n".join(lines)


def write_matrix_into(doc: Path) -> None:
    """Replace what stands between the matrix markers in `doc` with the current matrix."""
    text = doc.read_text()
    head, _, rest = text.partition(MATRIX_BEGIN)
    _, found, tail = rest.partition(MATRIX_END)
    if not found:
        raise ValueError(f"{doc} has no {MATRIX_BEGIN} ... {MATRIX_END} block")
    doc.write_text(f"{head}{MATRIX_BEGIN}\n{matrix_markdown()}\n{MATRIX_END}{tail}")
