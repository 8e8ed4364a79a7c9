"""Teleop bridge, scripted operator and recorder as real processes over Zenoh."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

import schemas as s
from recorder.inspect_file import inspect
from recorder.mcap_io import read_messages
from recorder.repair import repair
from schemas import keys
from services.fabric import TypedPublisher, TypedSubscriber, ZenohSettings, query
from services.robot_model import RobotModel
from services.teleop.scripted import ScriptedOperator, takeover_stage
from services.teleop.settings import TeleopSettings
from sim_robot.judge import StageJudge
from tests.conftest import ROOT, owner_within, router_process, spawn, stop
from tests.foxglove_walk import walk as foxglove_walk

RID = "ghost-01"
INSPECT_S = float(os.environ.get("PNR_INSPECT_S", "60"))


def start(router: str, *extra: str, clock: str = "lockstep", cameras: bool = True):
    args = ["-m", "sim_robot", "--connect", router, "--clock", clock, "--scenario", "3"]
    if not cameras:
        args.append("--no-cameras")
    sim = spawn(*args, *extra, ready="ready", timeout=90)
    teleop = spawn("-m", "services.teleop", "--connect", router, ready="ready", timeout=60)
    return [sim, teleop]


def start_recorder(router: str, out: Path, *extra: str, **kw) -> subprocess.Popen:
    return spawn(
        "-m",
        "recorder",
        "record",
        "--connect",
        router,
        "--out",
        str(out),
        *extra,
        ready="ready",
        timeout=60,
        **kw,
    )


def operator(session, router: str, seed: int = 0) -> ScriptedOperator:
    return ScriptedOperator(
        TeleopSettings(zenoh=ZenohSettings(connect=[router]), seed=seed, operator="scripted"),
        session,
    )


def own_session(op: ScriptedOperator):
    """Start a teleop session and the operator's whole plan, for a test to cut short
    (standing in for a policy that stopped midway): (hand, style, plan)."""
    from services.teleop.operator_hand import Style

    op.sub_joints.drain()
    hand = op._hand_now()
    op._press_button(hand, "a")
    assert op._wait_owner(f"teleop-{RID}")
    style = Style.draw(op.rng)
    return hand, style, op.plan(hand, style)


def validate_file(path: Path, per_channel: int = 40) -> dict[str, int]:
    """Open with the official reader; every schema passes Foxglove's parser walk, and
    every sampled message validates against its model's strict JSON Schema."""
    counts: dict[str, int] = defaultdict(int)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 0
        for sch in summary.schemas.values():
            assert foxglove_walk(json.loads(sch.data), sch.name) > 0, sch.name
        validators = {}
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            if channel.topic.endswith(("camera/gripper", "camera/head")):
                assert schema.name == "foxglove.CompressedImage"
            if counts[channel.topic] <= per_channel:
                model = keys.topic_for_key(channel.topic, RID).model
                v = validators.setdefault(
                    schema.id, jsonschema.Draft202012Validator(s.json_schema(model))
                )
                v.validate(json.loads(message.data))
    return counts


def test_scripted_teleop_episode_is_recorded_and_succeeds(router, session, tmp_path):
    procs = start(router)
    rec = start_recorder(router, tmp_path)
    op = operator(session, router)
    try:
        outcome = op.episode()
        time.sleep(1.5)
    finally:
        op.close()
        stop(rec)
        for p in procs:
            stop(p)
    assert outcome == s.Outcome.SUCCESS
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) == 1
    counts = validate_file(files[0])
    for key in ("state/joints", "state/wrench", "camera/gripper", "camera/head", "cmd/joints"):
        assert counts[f"robot/{RID}/{key}"] > 100, key
    assert counts[f"teleop/{RID}/vr"] > 100 and counts[f"teleop/{RID}/session"] == 2
    meta = {}
    with open(files[0], "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    ep = meta["episode"]
    assert ep["outcome"] == "success" and ep["operator"] == "scripted"
    # one time base: the lockstep robot's sim-time stamps moved onto the Unix epoch
    assert int(ep["sim_time_offset_ns"]) > 10**18
    with open(files[0], "rb") as f:
        stamps = [(m.publish_time, m.log_time) for _, _, m in make_reader(f).iter_messages()]
    pub, log = [p for p, _ in stamps], [lt for _, lt in stamps]
    # On one epoch, a stamp and its arrival differ by no more than the episode lasted: the
    # lockstep sim clock drifts from the wall clock as fast as the machine is slow (a loaded
    # CI runner once drifted 40 s), but a wrong offset is decades off.
    span = max(max(pub) - min(pub), max(log) - min(log))
    skew = max(abs(p - lt) for p, lt in stamps)
    assert skew <= span + 5 * 10**9, (skew / 1e9, span / 1e9)
    assert json.loads(ep["bottle_kinds"])[0] and ep["scenario_seed"] == "3"
    assert ep["software_version"] and ep["task"]
    # the recorded truth agrees with the operator: every stage reached
    judge = StageJudge()
    commands = 0
    for r in read_messages(files[0]):
        if r.key.endswith("sim/truth"):
            judge.update(s.decode(s.SimTruth, r.data))
        elif r.key.endswith("cmd/joints"):
            cmd = s.decode(s.JointCommand, r.data)
            assert cmd.source == s.CommandSource.TELEOP and cmd.sender == f"teleop-{RID}"
            commands += 1
    assert judge.result.success, judge.result.as_dict()
    assert commands > 100


def test_operator_finishes_a_half_done_task_on_handover(router, session):
    procs = start(router, cameras=False)
    op = operator(session, router, seed=3)
    try:
        # a "policy" that picked the bottle and stopped: the operator's own pick, interrupted
        hand, style, plan = own_session(op)
        for _ in range(int(5.5 / 0.02)):  # approach, grasp and lift, not more
            js = op._next_joints()
            op._publish(next(plan), js.stamp_ns, style)
        op._press_button(hand, "b")
        truth = op.truth()
        assert op._held(truth), "setup: the bottle should be held"
        responses = TypedSubscriber(
            session, keys.handover_response(RID), s.HandoverResponse, handler="queue"
        )
        req = s.HandoverRequest(
            handover_id="h-1",
            recovery_id="r-1",
            robot_id=RID,
            why="press: no progress",
            stage=s.Stage.PRESS,
        )
        assert op.finish_handover(req) == s.Outcome.SUCCESS
        got = [responses.recv(timeout=2.0) for _ in range(2)]
        assert [g[0].status for g in got if g] == [
            s.HandoverStatus.ACCEPTED,
            s.HandoverStatus.FINISHED,
        ]
        final = op.truth()
        assert final.pose().tilt_deg < 10
    finally:
        op.close()
        for p in procs:
            stop(p)


def test_operator_sets_down_a_half_turned_bottle_and_lets_go_of_a_standing_one(router, session):
    """States a failing policy leaves that the stand-in used to give up on (the
    flywheel's logs, docs/RESULTS.md): a bottle half turned in the hand, which its press
    only turned further, and a bottle already standing, which it tried to pick as if lying.
    Now it sets the first down (it stands, or lies and is picked again) and, for the
    second, only takes the hand away."""
    procs = start(router, cameras=False)
    op = operator(session, router, seed=3)
    try:
        # a "policy" that stopped halfway through the press: the operator's own, cut short
        hand, style, plan = own_session(op)
        for i in range(int(20 / 0.02)):
            js = op._next_joints()
            op._publish(next(plan), js.stamp_ns, style)
            truth = op.sub_truth.drain()
            if truth is not None and i * 0.02 > 6.0 and op._held(truth):
                tilt = op._bottle(truth).tilt_deg
                if tilt < 45:
                    break
        op._press_button(hand, "b")
        truth = op.truth()
        assert op._held(truth) and 30 < op._bottle(truth).tilt_deg < 60, "setup: half turned"
        assert takeover_stage(truth) == "place"  # set down, not pressed further
        req = s.HandoverRequest(handover_id="h-1", recovery_id="r-1", robot_id=RID,
                                why="press: no progress", stage=s.Stage.PRESS)  # fmt: skip
        assert op.finish_handover(req) == s.Outcome.SUCCESS
        final = op._bottle(op.truth())
        assert final.tilt_deg < 10
        # the bottle stands now, not held: a handover finds the task done but for the hand
        assert takeover_stage(op.truth()) == "release"
        again = req.model_copy(update={"handover_id": "h-2", "stage": s.Stage.PLACE})
        assert op.finish_handover(again) == s.Outcome.SUCCESS
        after = op._bottle(op.truth())
        assert after.tilt_deg < 10
        assert np.linalg.norm(np.subtract(after.position, final.position)) < 0.01  # untouched
    finally:
        op.close()
        for p in procs:
            stop(p)


def test_operator_takes_over_from_an_arm_a_policy_left_stretched_out(router, session):
    """A handover found the arm where a failing tiny policy left it (far out, high, fingers
    half closed: the demo's CI failure). Opening the hand there and holding still let the
    IK straighten the elbow, and the arm never came down to the bottle; the operator now
    goes back to the ready pose first and finishes the task."""
    from services.fabric import TypedPublisher

    procs = start(router, cameras=False)
    op = operator(session, router, seed=3)
    policy = keys.policy_client_id(RID)
    try:
        ask = s.ControlRequest(action="claim", client_id=policy, source="policy")
        assert query(session, keys.control(RID), ask, s.ControlReply, timeout=5).ok
        pub = TypedPublisher(session, keys.cmd_joints(RID), s.JointCommand, express=True,
                             drop_when_congested=False)  # fmt: skip
        left = np.array([0.002, -0.01, 0.018, -0.004, 1.499, 0.006, 0.973, 0.016, 0.02, 0.02])
        op.sub_joints.drain()
        start_q, n = None, 100
        for i in range(n + 25):  # 2 s there (lockstep: one command per tick), 0.5 s to settle
            js = op._next_joints()
            start_q = np.array(js.position) if start_q is None else start_q
            q = start_q + (left - start_q) * min(1.0, (i + 1) / n)
            pub.put(s.JointCommand(stamp_ns=js.stamp_ns, position=q.tolist(), tick=js.tick,
                                   source=s.CommandSource.POLICY, sender=policy))  # fmt: skip
        free = s.ControlRequest(action="release", client_id=policy)
        assert query(session, keys.control(RID), free, s.ControlReply, timeout=5).ok
        pub.close()
        tool = op.ik.tool_pose(np.array(op._next_joints().position))[0]
        assert tool[2] > 1.1 and tool[0] > 0.5, tool  # the pose the demo's handover found
        assert op.episode() == s.Outcome.SUCCESS
    finally:
        op.close()
        for p in procs:
            stop(p)


def test_teleop_commands_only_with_control(router, session):
    procs = start(router, clock="realtime", cameras=False)
    try:
        cmds = TypedSubscriber(session, keys.cmd_joints(RID), s.JointCommand, handler="queue")
        op = operator(session, router)
        hand = op._hand_now()
        hand.engage = True
        for _ in range(50):  # engaged VR input, but nobody gave teleop control
            js = op._next_joints()
            op._publish(hand, js.stamp_ns, None)
        assert cmds.recv(timeout=0.5) is None
        req = s.ControlRequest(action="claim", client_id=f"teleop-{RID}", source="teleop")
        assert query(session, keys.control(RID), req, s.ControlReply, timeout=5).ok
        for _ in range(25):
            js = op._next_joints()
            op._publish(hand, js.stamp_ns, None)
        got = cmds.recv(timeout=2.0)
        assert got is not None and got[0].sender == f"teleop-{RID}"
        op.close()
    finally:
        for p in procs:
            stop(p)


def test_a_stop_pressed_right_after_a_start_comes_after_it(router, session):
    """A (start, which claims control first) then B at once: the bridge answers presses
    in order, so the session's STOP never overtakes its START (a closed console tab right
    after Start did exactly this while each press had a thread of its own)."""
    from services.fabric import TypedPublisher

    procs = start(router, clock="realtime", cameras=False)
    try:
        events = TypedSubscriber(session, keys.teleop_session(RID), s.TeleopSession,
                                 handler="queue")  # fmt: skip
        pub = TypedPublisher(session, keys.teleop_vr(RID), s.VrInput, drop_when_congested=False)
        time.sleep(1.0)  # both declarations have reached the bridge through the router
        pose = {"position": [0.4, 0.0, 0.4], "orientation": [1.0, 0.0, 0.0, 0.0]}
        for _ in range(3):
            for button in ("a", "b"):
                for pressed in (True, False):
                    pub.put(s.VrInput(pose=pose, buttons=s.VrButtons(**{button: pressed}),
                                      operator="tester"))  # fmt: skip
            got = [events.recv(timeout=10.0) for _ in range(2)]
            assert all(g is not None for g in got), got
            (first, _), (second, _) = got
            assert (first.event, second.event) == (s.TeleopEvent.START, s.TeleopEvent.STOP)
            assert first.session_id == second.session_id
            assert second.outcome == s.Outcome.FAILURE
        pub.close()
        events.close()
    finally:
        for p in procs:
            stop(p)


def test_a_session_whose_control_is_taken_back_ends(router, session):
    """The supervisor takes the robot back (or frees it after the robot went offline in a
    handover) while a session is open: the bridge ends that session as a failure, so the
    next operator's A starts a session instead of stopping the stale one."""
    procs = start(router, clock="realtime", cameras=False)
    try:
        events = TypedSubscriber(session, keys.teleop_session(RID), s.TeleopSession,
                                 handler="queue")  # fmt: skip
        status = TypedSubscriber(session, keys.status(RID), s.RobotStatus, handler="latest")
        pub = TypedPublisher(session, keys.teleop_vr(RID), s.VrInput, drop_when_congested=False)
        time.sleep(1.0)  # both declarations have reached the bridge through the router
        pose = {"position": [0.4, 0.0, 0.4], "orientation": [1.0, 0.0, 0.0, 0.0]}

        def press_a() -> None:
            for pressed in (True, False):
                pub.put(s.VrInput(pose=pose, buttons=s.VrButtons(a=pressed), operator="tester"))

        press_a()
        got = events.recv(timeout=10.0)
        assert got is not None and got[0].event == s.TeleopEvent.START
        first = got[0].session_id
        assert owner_within(status, f"teleop-{RID}", 10.0) == f"teleop-{RID}"
        take = s.ControlRequest(action="preempt", client_id="supervisor", source="policy")
        assert query(session, keys.control(RID), take, s.ControlReply, timeout=5).ok
        got = events.recv(timeout=10.0)
        assert got is not None, "the session outlived its control"
        assert (got[0].event, got[0].session_id) == (s.TeleopEvent.STOP, first)
        assert got[0].outcome == s.Outcome.FAILURE
        # it released nothing it no longer had
        assert owner_within(status, "supervisor", 3.0) == "supervisor"
        free = s.ControlRequest(action="release", client_id="supervisor", source="policy")
        assert query(session, keys.control(RID), free, s.ControlReply, timeout=5).ok
        press_a()  # the next A starts a new session
        got = events.recv(timeout=10.0)
        assert got is not None and got[0].event == s.TeleopEvent.START
        assert got[0].session_id != first
        pub.close()
        events.close()
    finally:
        for p in procs:
            stop(p)


@pytest.fixture(scope="module")
def shared_router():
    yield from router_process()


@pytest.fixture(scope="module")
def realtime_episode(shared_router, tmp_path_factory):
    """A realtime episode with every camera, recorded with --duration (shared by two tests)."""
    router = shared_router
    out = tmp_path_factory.mktemp("rt")
    procs = start(router, clock="realtime")
    try:
        rec = start_recorder(router, out, "--duration", str(INSPECT_S))
        rec.wait(timeout=INSPECT_S + 60)
        assert rec.returncode == 0
    finally:
        for p in procs:
            stop(p)
    files = sorted(out.glob("*.mcap"))
    assert len(files) == 1
    return files[0]


def test_inspect_shows_nominal_rates_and_no_drops(realtime_episode):
    channels, meta = inspect(realtime_episode)
    nominal = {
        "state/joints": 50,
        "state/wrench": 40,
        "camera/gripper": 30,
        "camera/head": 10,
        "sim/truth": 10,
    }
    # a camera frame the robot had no CPU to render is skipped and counted in its status
    # (a busy machine does that in realtime); published plus skipped is the nominal rate.
    # The 1 Hz status counts every sample stamped up to its own stamp, so frames and
    # skips are compared over the same window: from the first status to the last.
    records = list(read_messages(realtime_episode))
    statuses = [s.decode(s.RobotStatus, r.data) for r in records if r.key == keys.status(RID)]
    first, last = statuses[0], statuses[-1]
    window_s = (last.stamp_ns - first.stamp_ns) / 1e9
    assert window_s >= INSPECT_S * 0.9
    for key, hz in nominal.items():
        ch = channels[f"robot/{RID}/{key}"]
        span_s = (ch.last_ns - ch.first_ns) / 1e9
        assert ch.drops == 0, key  # nothing lost between robot and file
        if not key.startswith("camera/"):
            assert (ch.count - 1) / span_s == pytest.approx(hz, rel=0.03), key
            continue
        field = f"{key.split('/')[1]}_frames_skipped"
        skipped = getattr(last, field) - getattr(first, field)
        inside = sum(
            1
            for r in records
            if r.key == f"robot/{RID}/{key}" and first.stamp_ns < r.pub_ns <= last.stamp_ns
        )
        assert (inside + skipped) / window_s == pytest.approx(hz, rel=0.03), (key, skipped)
        assert ch.count + skipped >= hz * INSPECT_S * 0.97
    assert meta["episode"]["stop_reason"] == "recorder stopped"
    # the robot's description rides in the file: offline tools build its body from it
    with open(realtime_episode, "rb") as f:
        atts = {a.name: a for a in make_reader(f).iter_attachments()}
    desc = s.decode(s.RobotDescription, atts["robot_description.json"].data)
    assert desc.verified() and desc.robot_id == RID
    assert meta["episode"]["robot_description_sha256"] == desc.sha256
    out = subprocess.run(
        [sys.executable, "-m", "recorder", "inspect", str(realtime_episode)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0 and "state/joints" in out.stdout


def test_play_reproduces_counts_and_timing(realtime_episode, shared_router):
    from services.fabric import open_session

    router = shared_router
    session = open_session(ZenohSettings(connect=[router]))
    recorded = defaultdict(list)
    for r in read_messages(realtime_episode):
        recorded[r.key].append(r.log_ns / 1e9)
    arrivals = defaultdict(list)
    subs = [
        session.declare_subscriber(
            f"{p}/{RID}/**", lambda smp: arrivals[str(smp.key_expr)].append(time.monotonic())
        )
        for p in ("robot", "teleop")
    ]
    out = subprocess.run(
        [sys.executable, "-m", "recorder", "play", str(realtime_episode), "--connect", router],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=INSPECT_S + 60,
    )
    assert out.returncode == 0, out.stderr
    time.sleep(0.5)
    for sub in subs:
        sub.undeclare()
    session.close()
    for key, times in recorded.items():
        assert len(arrivals[key]) == len(times), key
        if len(times) > 10:
            err = np.abs(np.diff(arrivals[key]) - np.diff(times)) * 1e3
            # each message's lateness against the recording's schedule (the first sets it)
            late = (np.asarray(arrivals[key]) - arrivals[key][0]) - (np.asarray(times) - times[0])
            late_ms = (late - np.median(late)) * 1e3
            tenth = max(len(times) // 10, 1)
            drift_ms = np.median(late_ms[-tenth:]) - np.median(late_ms[:tenth])
            print(
                "PLAY",
                key,
                round(float(np.percentile(err, 99)), 2),
                round(float(np.percentile(err, 50)), 3),
                round(float(drift_ms), 2),
            )
            # Original timing: inter-arrival times match the recording's within a tick, and
            # the schedule does not drift. A replay that bunches messages is off by whole
            # periods at the median; one that stretches them drifts by seconds over a minute.
            # A loaded machine (CI's other worker training) delays a few messages by tens of
            # ms: that is the scheduler's, so the tail bound is on the 95th percentile.
            assert np.percentile(err, 50) < 2.0, (key, np.percentile(err, 50))
            assert np.percentile(err, 95) < 20.0, (key, np.percentile(err, 95))
            assert abs(drift_ms) < 50.0, (key, drift_ms)


def test_sigkill_loses_at_most_a_second_and_repair_recovers(router, session, tmp_path):
    procs = start(router, clock="realtime")
    try:
        rec = start_recorder(router, tmp_path, "--duration", "60")
        time.sleep(6.0)
        killed_at = time.time_ns()
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait()
    finally:
        for p in procs:
            stop(p)
    (path,) = tmp_path.glob("*.mcap")
    with pytest.raises(Exception):  # noqa: B017 - the raw file has no summary: not readable
        list(read_messages(path))
    fixed, kept, status = repair(path)
    assert status.startswith("truncated") and kept > 0
    counts = validate_file(fixed)
    last_joint = max(r.log_ns for r in read_messages(fixed) if r.key.endswith("state/joints"))
    assert (killed_at - last_joint) / 1e9 <= 1.0
    assert counts[f"robot/{RID}/state/joints"] >= 50 * 4.5
    channels, meta = inspect(fixed)
    assert "repair" in meta and channels[f"robot/{RID}/state/joints"].drops == 0


def test_unwritable_output_and_full_disk(router, tmp_path):
    bad = tmp_path / "file"
    bad.write_text("not a folder")
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "recorder",
            "record",
            "--out",
            str(bad / "x"),
            "--connect",
            router,
            "--duration",
            "1",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode != 0 and "cannot create output folder" in (out.stderr + out.stdout)
    procs = start(router, clock="realtime")
    try:
        limit = 3_000_000  # bytes: a 'disk' that fills within seconds at full sensor rates

        def cap():
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

        rec = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "recorder",
                "record",
                "--connect",
                router,
                "--out",
                str(tmp_path / "full"),
                "--duration",
                "20",
            ],
            cwd=ROOT,
            preexec_fn=cap,
            stderr=subprocess.PIPE,
            text=True,
        )
        _, err = rec.communicate(timeout=90)
    finally:
        for p in procs:
            stop(p)
    assert rec.returncode == 1
    assert "write failed" in err or "flush failed" in err
    (path,) = (tmp_path / "full").glob("*.mcap")
    fixed, kept, _ = repair(path)
    assert kept > 100
    validate_file(fixed)


def test_the_demonstrator_releases_on_the_load_transfer_wherever_the_table_is(tmp_path):
    """Two scenes of the same can whose tables differ by 28 mm (store variation): the
    operator opens the hand just after the table takes the load (truth), and its hand is
    that much higher on the higher table: it waits on the wrench, not on a height."""
    from benchmarks.bench_ft import analyse
    from recorder.collect import collect
    from sim_robot.variation import draw

    rows = {}
    for seed in (10, 17):  # can_500 on a table 13.8 mm low, and 13.9 mm high
        res = collect(1, "trained", tmp_path / str(seed), seed=seed, cameras=False)
        assert res[0].outcome == "success", res
        rows[seed] = analyse(Path(res[0].file))
    for seed, row in rows.items():
        assert 0.0 <= row["release_lag_s"] <= 0.3, (seed, row["release_lag_s"])
        assert row["table_z"] == pytest.approx(0.75 + draw(seed, "trained").table_dz)
    table_step = rows[17]["table_z"] - rows[10]["table_z"]
    hand_step = rows[17]["release_tool_z"] - rows[10]["release_tool_z"]
    assert table_step > 0.025 and abs(hand_step - table_step) < 0.012, (table_step, hand_step)


def test_an_interrupted_collection_resumes_with_the_seeds_it_lacks(tmp_path):
    """`recorder collect` stopped mid-episode (SIGTERM: a campaign paused for CI) exits
    promptly, leaving whole episodes and one the recorder closed early; a SIGKILLed one
    leaves a file without a summary. With --resume the rerun keeps the whole ones, moves
    the others aside (still there for `recorder repair`) and records only the seeds it
    lacks. (The interrupted CLI used to hang at exit with its Zenoh session open.)"""
    from recorder.collect import collect
    from recorder.mcap_io import read_metadata

    argv = [sys.executable, "-m", "recorder", "collect", "--episodes", "3", "--seed", "30",
            "--no-cameras", "--out", str(tmp_path)]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 240
        while len(list(tmp_path.glob("*.mcap"))) < 2:  # the second episode has begun
            assert proc.poll() is None and time.monotonic() < deadline, proc.stdout.read()
            time.sleep(0.2)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 130
    finally:
        proc.kill()
    first = sorted(tmp_path.glob("*.mcap"))[0]
    killed = tmp_path / "ghost-01_killed.mcap"  # what a SIGKILLed recorder leaves
    killed.write_bytes(first.read_bytes()[: first.stat().st_size // 2])
    again = collect(3, "trained", tmp_path, seed=30, cameras=False, resume=True)
    assert [r.seed for r in again] == [31, 32]
    assert len(list((tmp_path / "unfinished").glob("*.mcap"))) == 2 and not killed.exists()
    files = tmp_path.glob("*.mcap")
    seeds = sorted(int(read_metadata(p)["episode"]["scenario_seed"]) for p in files)
    assert seeds == [30, 31, 32] and first.exists()
    assert collect(3, "trained", tmp_path, seed=30, cameras=False, resume=True) == []


def test_an_operator_on_standby_outlives_a_handover_whose_robot_went_away(router, session):
    """No joint states for 5 s mid-handover (the robot gone) ends that task with a failure
    answer, not the standby loop: that loop died, and every later handover waited for an
    operator whose liveliness was still up."""
    op = ScriptedOperator(
        TeleopSettings(zenoh=ZenohSettings(connect=[router]), operator="scripted"),
        session,
        robot=RobotModel.cached(),
    )
    answers = TypedSubscriber(
        session, keys.handover_response(RID), s.HandoverResponse, handler="queue"
    )
    requests = TypedPublisher(session, keys.handover_request(RID), s.HandoverRequest)
    standby = threading.Thread(target=op.standby, daemon=True)
    standby.start()
    try:
        for hid in ("h-first", "h-second"):
            requests.put(s.HandoverRequest(handover_id=hid, recovery_id="r-1", robot_id=RID,
                                           why="test", stage=s.Stage.PICK))  # fmt: skip
            end, got = time.monotonic() + 20, []
            while time.monotonic() < end and not any(
                a.status == s.HandoverStatus.FINISHED for a in got
            ):
                msg = answers.recv(timeout=1)
                if msg is not None and msg[0].handover_id == hid:
                    got.append(msg[0])
            assert [a.status for a in got] == [s.HandoverStatus.ACCEPTED,
                                               s.HandoverStatus.FINISHED], got  # fmt: skip
            assert got[-1].outcome == s.Outcome.FAILURE
        assert standby.is_alive()
    finally:
        op.close()
        answers.close()
        requests.close()
