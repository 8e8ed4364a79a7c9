"""Who controls the robot: the robot/{rid}/control rules, apart from the node that serves them.

CLAIM takes a free robot or renews one's own claim; PREEMPT takes it from another owner;
RELEASE frees it and must name the owner; QUERY says who holds it. A real robot's driver
answers the same key by the same rules.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

from schemas import CommandSource, ControlAction, ControlReply, ControlRequest

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Owner:
    client_id: str
    source: CommandSource | None


@dataclass(frozen=True)
class Decision:
    reply: ControlReply
    owner: Owner | None  # the owner after the request
    change: Literal["claimed", "released"] | None = None  # the node drops its commands


def decide(owner: Owner | None, req: ControlRequest) -> Decision:
    """The answer to a control request, given who holds the robot now."""
    if req.action in (ControlAction.CLAIM, ControlAction.PREEMPT):
        if not req.client_id:
            return Decision(ControlReply(ok=False, reason=f"{req.action} needs client_id"), owner)
        taken = owner is not None and owner.client_id != req.client_id
        if taken and req.action == ControlAction.CLAIM:
            reason = f"the robot is held by {owner.client_id}; only a pre-empt takes it"
            return Decision(_refusal(owner, reason), owner)
        if taken:
            log.warning("control pre-empted from %s by %s", owner.client_id, req.client_id)
        log.info("control claimed by %s (%s)", req.client_id, req.source)
        new = Owner(req.client_id, req.source)
        return Decision(_holder(new), new, "claimed")
    if req.action == ControlAction.RELEASE:
        if owner is None:
            return Decision(ControlReply(ok=True, reason="no owner"), None)
        if req.client_id != owner.client_id:  # a release names the owner
            return Decision(_refusal(owner, f"{req.client_id} does not own the robot"), owner)
        log.info("control released by %s", owner.client_id)
        return Decision(ControlReply(ok=True), None, "released")
    return Decision(_holder(owner), owner)


def _holder(owner: Owner | None) -> ControlReply:
    return ControlReply(
        ok=True,
        owner=owner.client_id if owner else None,
        source=owner.source if owner else None,
    )


def _refusal(owner: Owner, reason: str) -> ControlReply:
    return ControlReply(ok=False, owner=owner.client_id, source=owner.source, reason=reason)
