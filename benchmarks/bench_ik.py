"""The teleop bridge's tool following, offline, by IK configuration.

    ./pnr py -m benchmarks.bench_ik [--trials 60] [--configs 1e-3:none,1e-3:0.5]

Why the IK keeps the elbow bent and its posture pull weak: the bridge's own control tick
(`follow_tick`: the goal limited to the tool speed and turn rate, mink IK from the last
command, joint velocity limits) drives the arm toward a hand pose, at 50 Hz, for each
IK configuration (posture cost : least elbow bend in rad, or none) on the same trials. A
trial is reached when the tool is within 5 mm and 0.03 rad of the hand; every hand pose
is one plain IK reaches from home. Three kinds of start:
- `workspace`: the arm where teleop leaves it (a tool pose above the table, pointing
  down with a yaw and a tilt), the hand at another such pose;
- `anywhere`: the arm anywhere in its joint ranges (where a failing policy can leave
  it before a handover), the hand at a workspace pose;
- `stretched`: the pose the demo's handover found (far out and high), the hand pointing
  down there for 2 s, then down to the table: the arm must come down.
Reported per configuration: share reached, median and 95th percentile time to reach, the tool's
error at the end (median, 95th percentile), and, for holds, how far the tool creeps
from a reached pose in 2 s of holding still.
"""

from __future__ import annotations

import argparse
import platform

import numpy as np

from schemas import CONTROL_PERIOD_S
from services.robot_model import RobotModel, ToolIK, down_rotation
from services.teleop.bridge import follow_tick
from services.teleop.bridge import rotation_angle as rot_err
from services.teleop.settings import TeleopSettings

POS_TOL, ROT_TOL = 0.005, 0.03
# where a failing tiny policy left the arm in the demo's CI run: far out, high, elbow bent
STRETCHED = np.array([0.002, -0.01, 0.018, -0.004, 1.499, 0.006, 0.973, 0.016, 0.02, 0.02])


def workspace_pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A hand pose of this task: above the table, pointing down, a yaw and a small tilt."""
    pos = np.array([rng.uniform(0.30, 0.75), rng.uniform(-0.3, 0.3), rng.uniform(0.80, 1.15)])
    axis = np.array([*rng.normal(size=2), 0.0])
    axis /= np.linalg.norm(axis)
    ang = rng.uniform(0.0, 0.5)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    tilt = np.eye(3) + np.sin(ang) * k + (1 - np.cos(ang)) * k @ k
    return pos, tilt @ down_rotation(rng.uniform(-np.pi / 2, np.pi / 2))


def reachable(pos: np.ndarray, rot: np.ndarray, robot: RobotModel) -> bool:
    """Whether plain IK (a long solve from home, almost no posture pull) gets there: the
    trials ask only for poses the arm can take, so a miss is the follower's."""
    ik = ToolIK(robot, posture_cost=1e-5, elbow_bend_min=None)
    p, r = ik.tool_pose(ik.solve(robot.home, pos, rot, iterations=400, tol=1e-6))
    return bool(np.linalg.norm(p - pos) < POS_TOL / 5 and rot_err(r, rot) < ROT_TOL / 5)


def hand_pose(rng: np.random.Generator, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    while True:
        pos, rot = workspace_pose(rng)
        if reachable(pos, rot, robot):
            return pos, rot


def drive(ik: ToolIK, q, plan, args) -> tuple[np.ndarray, float | None, list]:
    """Follow each (position, rotation, seconds) of plan; the time the last is reached."""
    reached_at, t, trace = None, 0.0, []
    for pos, rot, seconds in plan:
        reached_at = None
        for _ in range(int(round(seconds / CONTROL_PERIOD_S))):
            q = follow_tick(ik, q, pos, rot, args.max_speed, args.max_turn)
            t += CONTROL_PERIOD_S
            p, r = ik.tool_pose(q)
            trace.append(p)
            close = np.linalg.norm(p - pos) < POS_TOL and rot_err(r, rot) < ROT_TOL
            if reached_at is None and close:
                reached_at = t
    return q, reached_at, trace


def trials(kind: str, n: int, seed: int, robot: RobotModel, args) -> list:
    """(start q, plan) per trial; the same for every cost."""
    rng = np.random.default_rng(seed)
    ik = ToolIK(robot, elbow_bend_min=None)
    out = []
    for _ in range(n):
        if kind == "stretched":
            q0 = STRETCHED.copy()
            p0 = ik.tool_pose(q0)[0]
            yaw = rng.uniform(-0.5, 0.5)
            low = np.array([p0[0] + rng.uniform(-0.05, 0.05), p0[1], rng.uniform(0.80, 0.90)])
            out.append((q0, [(p0, down_rotation(yaw), 2.0), (low, down_rotation(yaw), 4.0)]))
            continue
        if kind == "workspace":  # solve from home to a workspace pose, as teleop gets there
            q0 = robot.home.copy()
            pos, rot = hand_pose(rng, robot)
            for _ in range(200):
                q0 = follow_tick(ik, q0, pos, rot, args.max_speed, args.max_turn)
        else:
            q0 = robot.home.copy()
            for j, name in enumerate(robot.joint_names[:8]):
                a, b = robot.model.joint(name).range
                q0[j] = rng.uniform(a + 0.1 * (b - a), b - 0.1 * (b - a))
        pos, rot = hand_pose(rng, robot)
        out.append((q0, [(pos, rot, 4.0)]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--trials", type=int, default=200, help="trials per kind of start")
    ap.add_argument(
        "--configs",
        default="1e-3:none,3e-3:none,1e-2:none,3e-2:none,1e-3:0.5",
        help="posture cost:least elbow bend (rad or none), comma-separated",
    )
    ap.add_argument("--kinds", default="workspace,anywhere,stretched")
    ap.add_argument("--seed", type=int, default=0)
    bridge = TeleopSettings()
    ap.add_argument("--max-speed", type=float, default=bridge.max_tool_speed, help="m/s")
    ap.add_argument("--max-turn", type=float, default=bridge.max_tool_turn, help="rad/s")
    args = ap.parse_args()
    robot = RobotModel.cached()
    configs = []
    for spec in args.configs.split(","):
        cost, bend = spec.split(":")
        configs.append((float(cost), None if bend == "none" else float(bend)))
    cpu = platform.processor() or platform.machine()
    print(f"# bench_ik on {cpu}, {args.trials} trials per kind")
    print(
        "| start | posture cost | elbow bend min | reached | time to reach p50 / p95 s "
        "| end error p50 / p95 mm, rad | hold creep p95 mm |"
    )
    print("|---|---|---|---|---|---|---|")
    for kind in args.kinds.split(","):
        cases = trials(kind, args.trials, args.seed, robot, args)
        for cost, bend in configs:
            ik = ToolIK(robot, posture_cost=cost, elbow_bend_min=bend)
            times, pos_err, ang_err, creep = [], [], [], []
            for q0, plan in cases:
                q, reached_at, _ = drive(ik, q0.copy(), plan, args)
                pos, rot = plan[-1][0], plan[-1][1]
                p, r = ik.tool_pose(q)
                pos_err.append(np.linalg.norm(p - pos) * 1e3)
                ang_err.append(rot_err(r, rot))
                if reached_at is not None:
                    times.append(reached_at)
                    _, _, trace = drive(ik, q, [(pos, rot, 2.0)], args)  # hold still there
                    creep.append(max(np.linalg.norm(x - p) for x in trace) * 1e3)
            share = len(times) / len(cases)
            tp = "-"
            if times:
                tp = f"{np.percentile(times, 50):.2f} / {np.percentile(times, 95):.2f}"
            cp = f"{np.percentile(creep, 95):.2f}" if creep else "-"
            print(
                f"| {kind} | {cost:g} | {bend if bend is not None else '-'} "
                f"| {share:.1%} ({len(times)}/{len(cases)}) | {tp} | "
                f"{np.percentile(pos_err, 50):.1f} / {np.percentile(pos_err, 95):.1f}, "
                f"{np.percentile(ang_err, 50):.3f} / {np.percentile(ang_err, 95):.3f} | {cp} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
