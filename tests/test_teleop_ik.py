"""The teleop bridge's tool following (`follow_tick`: speed-limited goal, mink IK, joint
velocity limits), offline on the robot's own model: what an operator's hand gets."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.bench_ik import STRETCHED  # where a failing tiny policy left the arm
from schemas import CONTROL_PERIOD_S
from services.robot_model import RobotModel, ToolIK, down_rotation
from services.teleop.bridge import follow_tick
from services.teleop.bridge import rotation_angle as angle
from services.teleop.settings import TeleopSettings

SPEED, TURN = TeleopSettings().max_tool_speed, TeleopSettings().max_tool_turn


def follow(ik, q, pos, rot, seconds):
    path = []
    for _ in range(int(round(seconds / CONTROL_PERIOD_S))):
        q = follow_tick(ik, q, pos, rot, SPEED, TURN)
        path.append(ik.tool_pose(q))
    return q, path


def test_a_hand_held_pointing_down_far_out_does_not_lock_the_elbow_straight():
    """Held still there, the weak pull toward home (posture cost 1e-3) let the IK stretch
    the elbow out (arm_4 1.5 -> 0.01 rad) into a pose it could not leave: the hand went
    down to the table and the tool stayed 30 cm above it (bench_ik: 0 of 60 came down)."""
    robot = RobotModel.cached()
    ik = ToolIK(robot, elbow_bend_min=TeleopSettings().ik_elbow_bend_min)
    there = ik.tool_pose(STRETCHED)[0]
    q, _ = follow(ik, STRETCHED.copy(), there, down_rotation(0.0), 2.0)
    assert q[4] > 0.3, q  # the elbow stays bent
    low = np.array([there[0], there[1], 0.85])
    q, path = follow(ik, q, low, down_rotation(0.0), 4.0)
    p, r = path[-1]
    assert np.linalg.norm(p - low) < 0.005 and angle(r, down_rotation(0.0)) < 0.03, (p, q)


@pytest.mark.parametrize(
    "pos,yaw",
    [((0.40, 0.0, 0.95), 0.0), ((0.55, 0.15, 0.82), 0.8), ((0.62, -0.2, 0.95), -1.2),
     ((0.35, -0.25, 0.85), 1.5), ((0.60, 0.0, 1.10), 0.3)],
)  # fmt: skip
def test_the_tool_reaches_and_holds_a_workspace_pose_within_speed_limits(pos, yaw):
    """The pull toward home must not cost the operator precision: a pose above the table
    is reached within 5 mm and 0.03 rad and held there without creeping, and no tick moves
    the tool faster than max_tool_speed (give or take the IK's residual on a tick that also
    turns the tool: up to 5% measured)."""
    robot = RobotModel.cached()
    ik = ToolIK(robot, elbow_bend_min=TeleopSettings().ik_elbow_bend_min)
    goal, rot = np.array(pos), down_rotation(yaw)
    q, path = follow(ik, robot.home.copy(), goal, rot, 3.0)
    p, r = path[-1]
    assert np.linalg.norm(p - goal) < 0.005 and angle(r, rot) < 0.03, (p, goal)
    start = ik.tool_pose(robot.home)[0]
    steps = np.linalg.norm(np.diff([start] + [x for x, _ in path], axis=0), axis=1)
    assert steps.max() <= SPEED * CONTROL_PERIOD_S * 1.1
    _, held = follow(ik, q, goal, rot, 1.0)
    assert max(np.linalg.norm(x - p) for x, _ in held) < 1e-3


def test_an_arm_left_straighter_than_the_ik_keeps_is_bent_back_and_follows():
    """A policy commands joints directly and may leave the elbow straight (arm_4 0: inside
    the robot's range, outside the IK's): the IK still answers, bends it back out, and
    the tool reaches the hand."""
    robot = RobotModel.cached()
    ik = ToolIK(robot)
    q0 = robot.home.copy()
    q0[4] = 0.0
    goal, rot = np.array([0.5, 0.1, 0.9]), down_rotation(0.4)
    q, path = follow(ik, q0, goal, rot, 3.0)
    assert q[4] >= 0.5 - 1e-6
    p, r = path[-1]
    assert np.linalg.norm(p - goal) < 0.005 and angle(r, rot) < 0.03, (p, q)
