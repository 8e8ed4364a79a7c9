"""The policy's hold on one robot: claim control as the policy's client, start the policy
server's runner on a checkpoint, and on every way out stop it and let go.

The supervisor's recoveries and trainer eval's trials drive a robot this one way, so a
change to the control handshake (a new claim rule, a stop that must come first) is made
once. As a context manager it is the whole lifetime of one policy run.
"""

from __future__ import annotations

import logging
import time

import zenoh

from schemas import (
    CommandSource,
    ControlAction,
    ControlReply,
    ControlRequest,
    PolicyAction,
    PolicyRunReply,
    PolicyRunRequest,
    keys,
)
from services.fabric import QueryError, query

log = logging.getLogger(__name__)


class DriveRefused(RuntimeError):
    """The robot would not give control, or the policy server would not start."""


def release_control(z: zenoh.Session, rid: str, client_id: str, timeout: float) -> bool:
    """Release the robot if client_id still owns it; False when the robot did not answer."""
    req = ControlRequest(action=ControlAction.RELEASE, client_id=client_id)
    try:
        query(z, keys.control(rid), req, ControlReply, timeout=timeout)
    except QueryError:
        log.warning("could not release %s on %s", client_id, rid)
        return False
    return True


class PolicyDrive:
    def __init__(
        self,
        z: zenoh.Session,
        rid: str,
        checkpoint: str,
        *,
        lockstep: bool,
        preempt: bool = False,
        start_timeout_s: float = 120.0,
        stop_timeout_s: float = 2.0,
    ):
        self.z, self.rid, self.checkpoint = z, rid, checkpoint
        self.lockstep, self.preempt = lockstep, preempt
        self.start_timeout_s, self.stop_timeout_s = start_timeout_s, stop_timeout_s
        self.client_id = keys.policy_client_id(rid)
        self.started_ns = 0  # wall clock of the last start: statuses before it are stale

    def start(self, preempt: bool | None = None) -> None:
        """Claim (or preempt, from an operator's bridge) and start; DriveRefused says why not."""
        preempt = self.preempt if preempt is None else preempt
        claim = ControlRequest(
            action=ControlAction.PREEMPT if preempt else ControlAction.CLAIM,
            client_id=self.client_id,
            source=CommandSource.POLICY,
        )
        try:
            reply = query(self.z, keys.control(self.rid), claim, ControlReply, timeout=5.0)
        except QueryError as err:
            raise DriveRefused(f"control claim failed: {err}") from err
        if not reply.ok:
            raise DriveRefused(f"control claim refused: {reply.reason}")
        start = PolicyRunRequest(
            action=PolicyAction.START,
            robot_id=self.rid,
            checkpoint=self.checkpoint,
            lockstep=self.lockstep,
        )
        try:
            rep = query(
                self.z, keys.policy_run(self.rid), start, PolicyRunReply,
                timeout=self.start_timeout_s,
            )  # fmt: skip
        except QueryError as err:
            self.release()
            raise DriveRefused(f"policy start failed: {err}") from err
        if not rep.ok:
            self.release()
            raise DriveRefused(f"policy refused to start: {rep.reason}")
        self.started_ns = time.time_ns()

    def stop_policy(self) -> None:
        req = PolicyRunRequest(action=PolicyAction.STOP, robot_id=self.rid)
        try:
            query(self.z, keys.policy_run(self.rid), req, PolicyRunReply,
                  timeout=self.stop_timeout_s)  # fmt: skip
        except QueryError:
            pass  # the server is gone: it is not commanding either

    def release(self, client_id: str | None = None) -> None:
        """Release the robot if client_id (the policy by default) still owns it."""
        release_control(self.z, self.rid, client_id or self.client_id, self.stop_timeout_s)

    def hand_to_teleop(self) -> None:
        """Control from the policy to the teleop bridge, so operators never claim it."""
        req = ControlRequest(
            action=ControlAction.PREEMPT,
            client_id=keys.teleop_client_id(self.rid),
            source=CommandSource.TELEOP,
        )
        try:
            reply = query(self.z, keys.control(self.rid), req, ControlReply, timeout=2.0)
            if not reply.ok:
                log.warning("control to teleop on %s refused: %s", self.rid, reply.reason)
        except QueryError:
            log.warning("could not give %s to teleop (robot gone?)", self.rid)

    def __enter__(self) -> PolicyDrive:
        self.start()
        return self

    def stop(self) -> None:
        """Stop the policy and let go of the robot (whatever state the run is in)."""
        self.stop_policy()
        self.release()

    def __exit__(self, *exc) -> None:
        self.stop()
