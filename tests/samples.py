"""One valid instance of every message model, for round-trip tests and benchmarks."""

from __future__ import annotations

import schemas as s
from services.robot_model import cached_description

J = [0.1 * i for i in range(s.N_JOINTS)]


def jpeg_bytes(height: int = 480, width: int = 640, quality: int = 85) -> bytes:
    """A real JPEG of a smooth test pattern (about the size of a camera frame)."""
    import cv2
    import numpy as np

    y, x = np.mgrid[0:height, 0:width]
    img = np.stack([(x * 255 // width), (y * 255 // height), ((x + y) % 256)], axis=-1)
    noise = np.random.default_rng(0).integers(0, 24, size=img.shape)
    ok, buf = cv2.imencode(
        ".jpg", (img + noise).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    assert ok
    return buf.tobytes()


def all_messages() -> list[s.Message]:
    evidence = {"force_n": 12.5, "stalled": True, "note": "finger stall", "count": 3, "none": None}
    return [
        s.JointState(position=J, velocity=J, effort=J, tick=7),
        s.Wrench(force=[1.0, -2.0, 4.9], torque=[0.1, 0.2, -0.3]),
        s.CompressedImage.make(1_700_000_000_123_456_789, "gripper_cam", jpeg_bytes(8, 8)),
        s.JointCommand(position=J, source=s.CommandSource.POLICY, sender="policy-server-1", tick=7),
        s.RobotStatus(
            robot_id="ghost-01",
            mode=s.RobotMode.COMMANDED,
            clock=s.ClockMode.LOCKSTEP,
            owner="policy-server-1",
            owner_source=s.CommandSource.POLICY,
            faults=["rejected: jump"],
            rejected_commands=2,
            sim_time_ns=20_000_000,
            tick=1,
            scenario_seed=42,
        ),
        s.SimTruth(
            objects=[
                s.ObjectPose(
                    name="bottle_0",
                    kind="cola_500",
                    position=[0.5, 0.0, 0.8],
                    quaternion=[1.0, 0.0, 0.0, 0.0],
                    tilt_deg=90.0,
                )
            ],
            contacts=[s.Contact(a="finger_left", b="bottle_0", normal_force=20.0)],
            gripper_position=[0.5, 0.0, 0.9],
            tick=3,
        ),
        s.VrInput(
            pose=s.Pose(position=[0.4, 0.0, 0.9], orientation=[1.0, 0.0, 0.0, 0.0]),
            grip=0.5,
            trigger=1.0,
            buttons=s.VrButtons(engage=True),
            operator="op-1",
        ),
        s.TeleopSession(
            event=s.TeleopEvent.STOP,
            session_id="sess-1",
            operator="op-1",
            task="pick and reorient the fallen bottle",
            outcome=s.Outcome.SUCCESS,
            metadata={"scenario_seed": 3, "split": "trained"},
        ),
        s.HandoverRequest(
            handover_id="h-1",
            recovery_id="r-1",
            robot_id="ghost-01",
            why="press: no contact transient within 8 s",
            stage=s.Stage.PRESS,
            evidence=evidence,
        ),
        s.HandoverResponse(
            handover_id="h-1",
            operator="op-1",
            status=s.HandoverStatus.FINISHED,
            outcome=s.Outcome.SUCCESS,
        ),
        s.PolicyStatus(
            robot_id="ghost-01",
            state=s.PolicyState.RUNNING,
            checkpoint="/ckpt/ftact",
            latency_p50_ms=30.0,
            latency_p95_ms=40.0,
            latency_p99_ms=45.0,
            chunks=10,
            commands_sent=500,
        ),
        s.RecoveryEvent(
            recovery_id="r-1",
            robot_id="ghost-01",
            kind=s.RecoveryEventKind.STAGE_CONFIRMED,
            state=s.RecoveryState.RUNNING,
            stage=s.Stage.PICK,
            evidence=evidence,
            message="bottle lifted",
        ),
        s.ControlRequest(
            action=s.ControlAction.CLAIM, client_id="supervisor", source=s.CommandSource.POLICY
        ),
        s.ControlReply(ok=True, owner="policy-server-1", source=s.CommandSource.POLICY),
        s.SimResetRequest(seed=7, split="untrained", kinds=["can_330"]),
        s.RobotDescriptionRequest(),
        cached_description(),
        s.SimResetReply(ok=True, seed=7, scenario={"kinds": ["can_330"], "lying": 0}),
        s.PolicyRunRequest(
            action=s.PolicyAction.START, robot_id="ghost-01", checkpoint="/ckpt", lockstep=True
        ),
        s.PolicyRunReply(ok=True, state=s.PolicyState.RUNNING),
    ]


MODELS = {type(m).__name__: type(m) for m in all_messages()}
