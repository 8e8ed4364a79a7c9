"""The scripted operator: stands in for the human in the VR headset.

It watches the world through sim truth (the human's eyes) and feels the contacts
through the wrist wrench, and acts only through VrInput on `teleop/{rid}/vr`, so what
gets recorded is exactly what a VR session produces. Its PnR strategy is the paper's:
grasp the lying bottle from above, turn it perpendicular to the table edge, press it
against the edge until upright in the grasp, place it standing, release, retreat.
It aligns with the table edge it sees, plans heights with the nominal table of the
store map (where a person believes the table top is) and times every contact
decision on the wrench, as a skilled operator watches
for the contact: the press starts when the bottle meets the table, ends when the
bottle has turned (the contact's push has died away), and the hand opens in Place
when the load has moved onto the table. Nothing at a contact waits on a height or
tilt threshold that the cameras would also show.
Randomised per episode (speeds, heights, grasp point, place spot, hand tremor),
seeded. As a handover operator it finishes a task from whatever state it finds.

    python -m services.teleop.scripted --episodes 3 --seed 0   # perform episodes now
    python -m services.teleop.scripted --standby               # wait for handovers
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Generator

import numpy as np

from schemas import (
    HandoverRequest,
    HandoverResponse,
    HandoverStatus,
    JointState,
    Outcome,
    Pose,
    RobotStatus,
    SimTruth,
    VrButtons,
    VrInput,
    Wrench,
    keys,
)
from services.fabric import (
    LivelinessWatcher,
    TypedPublisher,
    TypedSubscriber,
    declare_alive,
    open_session,
)
from services.robot_model import RobotModel, ToolIK, down_rotation
from services.teleop.bridge import matrix_to_quat
from services.teleop.operator_hand import (
    CONTACT_N,
    MARKED,
    TICK,
    Hand,
    PressFeel,
    Style,
    Tremor,
    WristFeel,
)
from services.teleop.settings import TeleopSettings
from sim_robot.judge import HOLD_N, PLACE_TILT, contact_force
from sim_robot.model.bottles import KINDS
from sim_robot.model.world import TABLE_EDGE_X, TABLE_Z

log = logging.getLogger(__name__)

ORDER = ("pick", "press", "place")
ATTEMPTS = 3  # a takeover's tries at the task (a set-down and a fresh pick are two)
LYING_IN_HAND_DEG = 20.0  # a held bottle within this of lying is pressed; else set down
NEARLY_TILT = (25.0, 45.0)  # "nearly" stops the press this far from upright (drawn;
# the bottle turns on some 10 deg as the hand settles)
UPRIGHT_TILT = 8.0  # pressing on ends when the eyes see the bottle this near upright
PRESSED_TILT = 20.0  # after a press, a held bottle further than this from upright failed it


class ScriptedOperator:
    def __init__(self, settings: TeleopSettings, z=None, robot: RobotModel | None = None):
        self.s = settings
        self.rid = settings.robot_id
        self.own_session = z is None
        self.z = z if z is not None else open_session(settings.zenoh)
        # the robot's body from its description like every client; sim truth is its eyes
        if robot is None:
            robot = RobotModel.fetch(self.z, self.rid, timeout=settings.description_timeout_s)
        self.ik = ToolIK(robot)
        self.pub_vr = TypedPublisher(self.z, keys.teleop_vr(self.rid), VrInput, express=True)
        self.sub_truth = TypedSubscriber(
            self.z, keys.sim_truth(self.rid), SimTruth, handler="latest"
        )
        self.sub_joints = TypedSubscriber(
            self.z, keys.joints(self.rid), JointState, handler="queue", capacity=8
        )
        self.sub_status = TypedSubscriber(
            self.z, keys.status(self.rid), RobotStatus, handler="latest"
        )
        self.feel = WristFeel()
        self.sub_wrench = TypedSubscriber(
            self.z, keys.wrench(self.rid), Wrench, self.feel.on_wrench
        )
        self.pub_handover = TypedPublisher(
            self.z, keys.handover_response(self.rid), HandoverResponse, drop_when_congested=False
        )
        self._handover: HandoverRequest | None = None
        self._handover_lock = threading.Lock()
        self._taken: set[str] = set()
        self.sub_handover = TypedSubscriber(
            self.z, keys.handover_request(self.rid), HandoverRequest, self._on_handover
        )
        self.rng = np.random.default_rng(settings.seed)
        self.tremor = Tremor(self.rng)
        self.stop_event = threading.Event()
        self.token = declare_alive(self.z, "operator", self.rid)
        self.robot_vanished = 0  # times the robot's liveliness went, as the supervisor sees it
        self.robot_alive = LivelinessWatcher(
            self.z, keys.alive("sim_robot", self.rid), on_change=self._on_robot
        )
        self.last_hand: Hand | None = None

    def _on_robot(self, _kind: str, _ident: str, alive: bool) -> None:
        if not alive:
            self.robot_vanished += 1

    # ------------------------------------------------------------------ world view
    def truth(self, timeout: float = 5.0) -> SimTruth:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            t = self.sub_truth.drain()
            if t is not None:
                return t
            time.sleep(0.01)
        raise TimeoutError("no sim truth: is the simulated robot running?")

    def _bottle(self, truth: SimTruth):
        return truth.pose()

    def _held(self, truth: SimTruth) -> bool:
        return holds(truth)

    def ready_position(self) -> np.ndarray:
        """The tool's position in the robot's home pose: where a pick starts from."""
        return self.ik.tool_pose(self.ik.robot.home)[0]

    # ------------------------------------------------------------------ motion primitives
    def _move(self, hand: Hand, goal, yaw: float, duration: float, trigger=None):
        """Smoothly move the hand to goal/yaw over `duration` seconds of robot time."""
        start_pos, start_yaw, start_trig = hand.pos.copy(), hand.yaw, hand.trigger
        n = max(1, int(round(duration / TICK)))
        for i in range(1, n + 1):
            a = i / n
            a = 3 * a * a - 2 * a * a * a
            hand.pos = start_pos + (np.asarray(goal, float) - start_pos) * a
            hand.yaw = start_yaw + (yaw - start_yaw) * a
            if trigger is not None:
                hand.trigger = start_trig + (trigger - start_trig) * a
            yield hand

    def _track(self, hand: Hand, style: Style, dz: float, duration: float, trigger=None):
        """As `_move`, to `dz` above the grasp point where the bottle is at each tick
        (the eyes follow a rolling bottle); ends on it."""
        start_pos, start_yaw, start_trig = hand.pos.copy(), hand.yaw, hand.trigger
        n = max(1, int(round(duration / TICK)))
        for i in range(1, n + 1):
            a = i / n
            a = 3 * a * a - 2 * a * a * a
            c, yaw = self._grasp_target(style)
            hand.pos = start_pos + (c + np.array([0.0, 0.0, dz]) - start_pos) * a
            hand.yaw = start_yaw + (yaw - start_yaw) * a
            if trigger is not None:
                hand.trigger = start_trig + (trigger - start_trig) * a
            yield hand

    def _hold(self, hand: Hand, duration: float):
        for _ in range(max(1, int(round(duration / TICK)))):
            yield hand

    def plan(
        self,
        hand: Hand,
        style: Style,
        start_at: str = "pick",
        stop_at: str | None = None,
        watch: bool = False,
        hand_free: bool = False,
    ) -> Generator:
        """Yields the hand each tick; returns an Outcome. Reads truth as it goes.

        `stop_at` (press or place) ends the plan when that stage is about to begin,
        the bottle in the hand, with SUCCESS: "finish this for me" (a handback).
        `watch` (a takeover): the pick follows the bottle as it comes down to it (a policy
        may have left it rolling). `hand_free`: the hand is open and clear above the
        bottle already; the pick starts from there."""
        sp = style.speed
        truth = self.truth()
        bottle = self._bottle(truth)
        kind = KINDS[bottle.kind]
        if start_at == "pick":
            low = hand.trigger > 0.1 or hand.pos[2] < TABLE_Z + 0.15
            if low and not hand_free:  # free the hand first
                yield from self._move(hand, hand.pos, hand.yaw, 0.5, trigger=0.0)
                if hand.pos[2] < TABLE_Z + 0.25:
                    up = hand.pos.copy()
                    up[2] = TABLE_Z + 0.25
                    yield from self._move(hand, up, hand.yaw, 1.0 * sp)
                # then back where the arm is at ease, as an operator taking over does: a
                # hand held still, pointing down, far out and high (where a failing policy
                # may leave it) lets the IK straighten the elbow, and from there it cannot
                # reach down to the bottle (tests/test_teleop_recorder.py)
                yield from self._move(hand, self.ready_position(), 0.0, 1.0 * sp)
            if watch:  # a bottle a policy pushed may still be rolling: follow it down
                first, _ = self._grasp_target(style)
                yield from self._track(hand, style, style.approach_h, 1.5 * sp)
                yield from self._track(hand, style, 0.0, 1.0 * sp)
                yield from self._track(hand, style, 0.0, 0.6, trigger=1.0)
                c, yaw = hand.pos.copy(), hand.yaw
                moved = np.linalg.norm(c[:2] - first[:2])
                if moved > 0.01:
                    log.info("the bottle rolled %.0f mm while the hand came down", 1000 * moved)
            else:
                c, yaw = self._grasp_target(style)
                above = np.array([c[0], c[1], c[2] + style.approach_h])
                yield from self._move(hand, above, yaw, 1.5 * sp)
                yield from self._move(hand, [c[0], c[1], c[2]], yaw, 1.0 * sp)
                yield from self._move(hand, hand.pos, yaw, 0.6, trigger=1.0)
            yield from self._hold(hand, 0.3)
            yield from self._move(hand, [c[0], c[1], TABLE_Z + 0.20], yaw, 1.0 * sp)
            yield from self._hold(hand, 0.3)
            if not self._held(self.truth()):
                log.info("pick failed: the bottle is not in the hand after the grasp")
                return Outcome.FAILURE
            if stop_at == "press":
                return Outcome.SUCCESS
            start_at = "press"
            if watch:  # look at it in the hand: a leaning bottle is picked leaning, and a
                # press would turn it over (the takeover A/B's one loss, docs/RESULTS.md)
                start_at = in_hand_stage(self._bottle(self.truth()).tilt_deg)
                if start_at != "press":
                    log.info("picked, but not lying in the hand: setting it down")
        if start_at == "press":
            # The edge as the eyes place it (to `style.edge_error`): alignment against a
            # visible edge is easy; the table's height is what the eyes cannot judge to a
            # centimetre. How far down the press goes is felt, not seen.
            edge = _seen_edge(truth, style)
            start = edge - style.press_setback  # where the press meets the table
            px = start
            yield from self._move(hand, [px, 0.0, TABLE_Z + 0.20], 0.0, 1.2 * sp)
            z = TABLE_Z + kind.radius + 0.045  # clear of the table wherever it really is
            yield from self._move(hand, [px, 0.0, z], 0.0, 1.0 * sp)
            yield from self._hold(hand, 0.2)
            self.feel.settle()
            for _ in range(50):  # lower (5 cm/s) until the bottle meets the table
                if self.feel.excess() > CONTACT_N:
                    break
                z -= 0.002
                yield from self._move(hand, [px, 0.0, z], 0.0, 0.04)
            else:
                log.info("press failed: 10 cm down and the bottle met no table")
                return Outcome.FAILURE
            turned = PressFeel()
            short = int(self.rng.integers(0, 4)) if style.mistake == "short" else -1
            nearly = float(self.rng.uniform(*NEARLY_TILT)) if style.mistake == "nearly" else -1.0
            for i in range(80):  # press: lower and lean in until the bottle has turned
                if i >= 4 and turned.update(self.feel.delta()):
                    break
                if (style.mistake == "shallow" and i == 3) or i == short:
                    break
                if nearly > 0 and i >= 4 and self._bottle(self.truth()).tilt_deg <= nearly:
                    break
                if style.mistake == "drop" and i == 6:
                    yield from self._move(hand, hand.pos, 0.0, 0.4, trigger=0.0)
                    yield from self._hold(hand, 0.5)
                    return Outcome.FAILURE
                px, z = yield from self._press_step(hand, px, z, edge)
            yield from self._hold(hand, 0.3)
            if style.mistake == "short":
                return (yield from self._back_off_edge(hand, start))
            if style.mistake == "nearly":  # stopped a few degrees short, and hesitates
                yield from self._hold(hand, float(self.rng.uniform(0.0, 0.6)))
                log.info("nearly: stopped the press at %.0f deg from upright",
                         self._bottle(self.truth()).tilt_deg)  # fmt: skip
                return Outcome.FAILURE
            after = self.truth()
            tilt, held = self._bottle(after).tilt_deg, self._held(after)
            # (a shallow press goes on to place the tilted bottle: that is its mistake)
            if (tilt > PRESSED_TILT or not held) and style.mistake != "shallow":
                log.info("press failed: tilt %.0f deg after it, held %s", tilt, held)
                return Outcome.FAILURE
            if stop_at == "place":
                return Outcome.SUCCESS
            start_at = "place"
        if start_at == "release":  # the bottle stands on its own: take the hand away
            yield from self._move(hand, hand.pos, hand.yaw, 0.5, trigger=0.0)
            clear = max(hand.pos[2], TABLE_Z + kind.height + 0.15)
            up = [hand.pos[0], hand.pos[1], clear]
            return (yield from self._leave_standing(hand, up, hand.yaw, sp, "release"))
        if start_at == "place":
            x, y = style.place_xy
            lift = TABLE_Z + kind.height / 2 + 0.08
            if hand.pos[2] < TABLE_Z:  # below the edge: back off it first, then lift clear
                back = [hand.pos[0] - 0.02, hand.pos[1], hand.pos[2]]
                yield from self._move(hand, back, hand.yaw, 0.4)
            yield from self._move(hand, [hand.pos[0], hand.pos[1], lift], hand.yaw, 1.0 * sp)
            yield from self._move(hand, [x, y, TABLE_Z + kind.height / 2 + 0.06], 0.0, 1.2 * sp)
            z = TABLE_Z + kind.height / 2 + 0.045
            yield from self._move(hand, [x, y, z], 0.0, 0.6 * sp)
            yield from self._hold(hand, 0.2)
            self.feel.settle()
            for _ in range(40):  # lower (5 cm/s) until the table takes the load
                if self.feel.excess() > CONTACT_N:
                    break
                z -= 0.003
                yield from self._move(hand, [x, y, z], 0.0, 0.06)
            yield from self._move(hand, hand.pos, 0.0, 0.6, trigger=0.0)
            up = [x, y, TABLE_Z + kind.height / 2 + 0.25]
            return (yield from self._leave_standing(hand, up, 0.0, sp, "place"))
        return Outcome.FAILURE

    def _back_off_edge(self, hand: Hand, press_x: float):
        """After a press that stopped short: up and back off the edge (behind where the
        press began), then hover there as a policy that has lost its way does (heights
        and wait drawn per episode)."""
        off = [min(hand.pos[0], press_x) - float(self.rng.uniform(0.0, 0.03)),
               hand.pos[1], hand.pos[2] + float(self.rng.uniform(0.02, 0.06))]  # fmt: skip
        yield from self._move(hand, off, hand.yaw, 0.6)
        yield from self._hold(hand, float(self.rng.uniform(0.3, 1.0)))
        log.info("short: pressed %.0f deg of the turn and backed off",
                 90.0 - self._bottle(self.truth()).tilt_deg)  # fmt: skip
        return Outcome.FAILURE

    def _leave_standing(self, hand: Hand, up, yaw: float, speed: float, what: str):
        """Lift the open hand clear, wait, and see whether the bottle stands (an Outcome)."""
        yield from self._move(hand, up, yaw, 1.2 * speed)
        yield from self._hold(hand, 2.2)
        b = self._bottle(self.truth())
        if b.tilt_deg > PLACE_TILT:
            log.info("%s failed: the bottle stands at %.0f deg", what, b.tilt_deg)
            return Outcome.FAILURE
        return Outcome.SUCCESS

    def _grasp_target(self, style: Style) -> tuple[np.ndarray, float]:
        """Where to close the hand on the lying bottle, and the hand's yaw (cap toward
        the robot)."""
        bottle = self._bottle(self.truth())
        axis = _axis(bottle.quaternion)
        yaw = float(np.arctan2(axis[1], axis[0]))
        if abs(yaw) > np.pi / 2:  # cap toward the robot: grasp turned around
            yaw -= np.sign(yaw) * np.pi
        c = np.asarray(bottle.position) + axis * style.grasp_offset
        if style.mistake == "miss":
            c = c + np.array([-axis[1], axis[0], 0.0]) * 0.06
        return c, yaw

    # ------------------------------------------------------------------ driving
    def _hand_now(self) -> Hand:
        """Where the hand is now; a hand that holds the bottle keeps squeezing it."""
        js = self._next_joints()
        pos, rot = self.ik.tool_pose(np.array(js.position))
        yaw = float(np.arctan2(-rot[0, 1], rot[1, 1]))
        trigger = float(np.clip(1.0 - js.position[8] / 0.045, 0.0, 1.0))
        truth = self.sub_truth.drain()
        if truth is not None and self._held(truth):
            trigger = 1.0  # fingers stalled on the bottle: the grip is a full trigger
        return Hand(pos=pos, yaw=yaw, trigger=trigger)

    def _next_joints(self, timeout: float = 5.0) -> JointState:
        got = self.sub_joints.recv(timeout=timeout)
        if got is None:
            raise TimeoutError("no joint states: is the robot running?")
        return got[0]

    def _publish(self, hand: Hand, stamp_ns: int, style: Style | None) -> None:
        pos = hand.pos + self.tremor.step(style.tremor if style else 0.0)
        self.pub_vr.put(
            VrInput(
                stamp_ns=stamp_ns,
                pose=Pose(
                    position=pos.tolist(),
                    orientation=matrix_to_quat(down_rotation(hand.yaw)).tolist(),
                ),
                grip=1.0 if hand.engage else 0.0,
                trigger=float(np.clip(hand.trigger, 0.0, 1.0)),
                buttons=VrButtons(engage=hand.engage, a=hand.a, b=hand.b, menu=hand.menu),
                operator=self.s.operator,
            )
        )
        self.last_hand = hand

    def _offline_since(self, since: int | None) -> bool:
        """Whether the robot's liveliness went after `since` (a robot_vanished count)."""
        return since is not None and self.robot_vanished != since

    def _press_button(
        self, hand: Hand, name: str, ticks: int = 3, since: int | None = None
    ) -> bool:
        """Press and release `name`; with `since` (a robot_vanished count), not if the
        robot has gone offline since: returns whether the press went out whole."""
        pressed = True
        for _ in range(ticks):
            js = self._next_joints()
            if self._offline_since(since):
                pressed = False
                break
            setattr(hand, name, True)
            self._publish(hand, js.stamp_ns, None)
        setattr(hand, name, False)
        js = self._next_joints()
        self._publish(hand, js.stamp_ns, None)
        return pressed

    def _wait_owner(self, client_id: str, timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            js = self._next_joints()
            if self.last_hand is not None:
                self._publish(self.last_hand, js.stamp_ns, None)
            st = self.sub_status.drain()
            if st is not None and st.owner == client_id:
                return True
        return False

    def drive(self, plan: Generator, hand: Hand, style: Style, since: int | None = None) -> Outcome:
        """Feed the plan one robot tick at a time (works in realtime and lockstep).

        An operator who sees the robot's status name another owner has lost the robot
        (the supervisor took it back, or gave it away after a router restart) and drops
        the task: going on would drive it again the moment control comes back for
        another reason, a new handover with the bottle somewhere else. With `since` (a
        handover's robot_vanished count) it also drops the task when the robot has gone
        offline since: the supervisor has failed that recovery."""
        outcome = Outcome.FAILURE
        me = self.s.teleop_id()
        self.sub_status.drain()  # what it showed before this task is not news
        while not self.stop_event.is_set():
            js = self._next_joints()
            if self._offline_since(since):
                log.warning("%s went offline: task dropped", self.rid)
                break
            st = self.sub_status.drain()
            if st is not None and st.owner != me:
                log.warning("lost control of %s to %s: task dropped", self.rid, st.owner)
                break
            try:
                h = next(plan)
            except StopIteration as done:
                outcome = done.value or Outcome.FAILURE
                break
            self._publish(h, js.stamp_ns, style)
        return outcome

    def reseed(self, seed: int) -> None:
        """Draw styles and tremor from `seed` from now on (a trial's lead-in repeats)."""
        self.rng = np.random.default_rng([seed, 77])
        self.tremor = Tremor(self.rng)

    def episode(
        self, style: Style | None = None, start_session: bool = True, stop_at: str | None = None
    ) -> Outcome:
        """One teleop session: A to start, the PnR, A (success) or B (failure) to stop.

        With `stop_at`, the session ends (A) once the operator has done the stages before
        it: the bridge lets go of the robot, which holds the bottle for the next owner."""
        style = style or Style.draw(self.rng)
        self.sub_joints.drain()
        hand = self._hand_now()
        hand.engage = False
        if start_session:
            self._press_button(hand, "a")
            if not self._wait_owner(self.s.teleop_id()):
                raise RuntimeError("the teleop bridge did not get control")
        hand.engage = True
        if style.mistake in MARKED and start_session:
            return self._marked_episode(hand, style)
        outcome = self.drive(self.plan(hand, style, stop_at=stop_at), hand, style)
        hand.engage = False
        if start_session:
            self._press_button(hand, "a" if outcome == Outcome.SUCCESS else "b")
        return outcome

    def _marked_episode(self, hand: Hand, style: Style) -> Outcome:
        """A mistake made on purpose, the operator's mark (menu) and the recovery from
        it, in one session, so the state the mistake left is still on at the mark (a new
        session would hold the arm where it is, and a push would be gone); `recorder
        convert --from-mark` keeps only what follows the mark.

        "deep": a pick that comes down into the table and keeps pushing, a force the
        scripted pick never makes and where the policies fail (docs/RESULTS.md, "Why the
        whole task fails at Pick"); the recovery lifts off and picks. "short": a press
        that stops before the bottle has turned and hovers off the edge, where the
        policies' presses end (docs/RESULTS.md, "Teaching the way out of the pick's
        contact"); the recovery looks and takes the task up from there. "nearly": a
        press that stops 25-45 deg short of upright, still on the edge, where most of the
        policies' failed presses end (docs/RESULTS.md, "Both policies trained on the
        short presses"); the recovery presses on until the bottle is upright."""
        if style.mistake == "deep":
            self.drive(self.plan_too_deep(hand, style), hand, style)
            recovery = self.lift_off_and_pick(hand, style)
        else:
            self.drive(self.plan(hand, style), hand, style)
            plain = dataclasses.replace(style, mistake=None)
            recovery = (self.press_on if style.mistake == "nearly" else self.recover)(hand, plain)
        self._press_button(hand, "menu")
        outcome = self.drive(recovery, hand, style)
        hand.engage = False
        self._press_button(hand, "a" if outcome == Outcome.SUCCESS else "b")
        return outcome

    def plan_too_deep(self, hand: Hand, style: Style) -> Generator:
        """Come down on the bottle as a pick does, but past the grasp point, into the
        table (depth and miss drawn per episode), and keep pushing there a moment."""
        sp = style.speed
        c, yaw = self._grasp_target(style)
        depth = float(self.rng.uniform(0.015, 0.045))
        beside = self.rng.uniform(-0.015, 0.015, 2)
        low = np.array([c[0] + beside[0], c[1] + beside[1], c[2] - depth])
        yield from self._move(hand, [c[0], c[1], c[2] + style.approach_h], yaw, 1.5 * sp)
        self.feel.settle()  # the wrist in free motion, for the push logged below
        yield from self._move(hand, low, yaw, 1.0 * sp, trigger=float(self.rng.uniform(0, 0.5)))
        yield from self._hold(hand, float(self.rng.uniform(0.3, 0.8)))
        log.info("deep: %.0f mm under the grasp, pushing %.0f N", 1000 * depth,
                 self.feel.excess())  # fmt: skip
        return Outcome.FAILURE

    def press_on(self, hand: Hand, style: Style) -> Generator:
        """After a press that stopped short on the edge: go on lowering and leaning in
        from where the hand is until the eyes see the bottle upright, then place it. A
        bottle no longer in the hand is taken up from what is there."""
        truth = self.truth()
        if not self._held(truth):
            return (yield from self.recover(hand, style))
        edge = _seen_edge(truth, style)
        px, z = float(hand.pos[0]), float(hand.pos[2])
        for _ in range(40):
            if self._bottle(self.truth()).tilt_deg <= UPRIGHT_TILT:
                break
            px, z = yield from self._press_step(hand, px, z, edge)
        yield from self._hold(hand, 0.3)
        after = self.truth()
        tilt = self._bottle(after).tilt_deg
        if tilt > PRESSED_TILT or not self._held(after):
            log.info("pressing on failed: tilt %.0f deg, held %s", tilt, self._held(after))
            return Outcome.FAILURE
        return (yield from self.plan(hand, style, "place"))

    def _press_step(self, hand: Hand, px: float, z: float, edge: float):
        """One step of a press: 4 mm down and 1 mm in toward the edge (lean in: short
        bottles stick), in 0.08 s; returns the new (px, z)."""
        z -= 0.004
        px = min(px + 0.001, edge - 0.014)
        yield from self._move(hand, [px, 0.0, z], 0.0, 0.08)
        return px, z

    def lift_off_and_pick(self, hand: Hand, style: Style) -> Generator:
        """What a person who feels the table does: open, come up clear of it, then pick
        from there (no return to the ready pose)."""
        up = hand.pos.copy()
        up[2] = self._grasp_target(style)[0][2] + float(self.rng.uniform(0.03, 0.06))
        yield from self._move(hand, up, hand.yaw, 0.6 * style.speed, trigger=0.0)
        return (yield from self.plan(hand, style, hand_free=True))

    # ------------------------------------------------------------------ handover
    def _on_handover(self, req: HandoverRequest, _k: str) -> None:
        with self._handover_lock:
            if req.handover_id not in self._taken:  # the supervisor repeats until accepted
                self._handover = req

    def standby(self) -> None:
        """Wait for handover requests and finish each task (runs until stopped)."""
        print(f"operator for {self.rid} on standby", flush=True)
        while not self.stop_event.is_set():
            with self._handover_lock:
                req, self._handover = self._handover, None
                if req is not None:  # taken here: a repeat arriving now is not served twice
                    self._taken.add(req.handover_id)
            if req is None:
                time.sleep(0.05)
                continue
            try:
                self.finish_handover(req)
            except TimeoutError as err:  # the robot went away mid-task: serve the next one
                log.warning("handover %s dropped: %s", req.handover_id, err)
                self._answer(req, HandoverStatus.FINISHED, Outcome.FAILURE)

    def _answer(self, req: HandoverRequest, status: HandoverStatus, outcome=None, stage=None):
        self.pub_handover.put(
            HandoverResponse(
                handover_id=req.handover_id,
                operator=self.s.operator,
                status=status,
                outcome=outcome,
                stage=stage,
            )
        )

    def finish_handover(self, req: HandoverRequest) -> Outcome:
        with self._handover_lock:
            self._taken.add(req.handover_id)
        log.info("handover %s accepted (stage %s: %s)", req.handover_id, req.stage, req.why)
        vanished = self.robot_vanished
        self._answer(req, HandoverStatus.ACCEPTED)
        self.sub_joints.drain()
        hand = self._hand_now()  # (waits for the robot through a router's restart)
        hand.engage = False
        # The supervisor ends a handover whose robot went offline, as this operator sees
        # it: an A after that would claim the robot again, which the next recovery needs.
        # The A waits on the robot's ticks, so a router restart can come before it or in
        # its middle (no A then) or between it and the claim (ended with B).
        pressed = self._press_button(hand, "a", since=vanished)  # the intervention session
        if pressed:
            self._wait_owner(self.s.teleop_id())
        if self._offline_since(vanished):
            if pressed:
                self._press_button(hand, "b")  # ends the session the A started
            return self._drop(req)
        style = Style.draw(self.rng)
        back = self.s.handback_at
        if back is not None:
            start = takeover_stage(self.truth(), handback=True)
            if ORDER.index(start) >= ORDER.index(back):
                back = None  # already past it: finish the task
        hand.engage = True
        if back is not None:  # do the stages before `back`, once, and hand back
            plan = self.plan(hand, style, start, stop_at=back)
        else:
            plan = self.recover(hand, style)
        outcome = self.drive(plan, hand, style, since=vanished)
        hand.engage = False
        self._press_button(hand, "a" if outcome == Outcome.SUCCESS else "b")
        handback = back is not None and outcome == Outcome.SUCCESS
        if handback:
            self._answer(req, HandoverStatus.HANDBACK, stage=back)
            log.info("handover %s handed back to the policy at %s", req.handover_id, back)
        else:
            self._answer(req, HandoverStatus.FINISHED, outcome)
            log.info("handover %s finished: %s", req.handover_id, outcome)
        return outcome

    def recover(self, hand: Hand, style: Style) -> Generator:
        """Finish a task a policy left in any state, as a person in VR does: look, take
        it up from there, and when an attempt fails, look again and start over from what
        is there now (a half-turned bottle set down is picked again), up to ATTEMPTS."""
        outcome = Outcome.FAILURE
        for attempt in range(1, ATTEMPTS + 1):
            truth = self.truth()
            if self._bottle(truth).position[2] < TABLE_Z - 0.2:
                log.info("the bottle is off the table: nothing the hand can reach")
                return Outcome.FAILURE
            start = takeover_stage(truth)
            outcome = yield from self.plan(hand, style, start, watch=True)
            if outcome == Outcome.SUCCESS:
                return outcome
            if attempt < ATTEMPTS:
                log.info("attempt %d of %d failed: looking again", attempt, ATTEMPTS)
        return outcome

    def _drop(self, req: HandoverRequest) -> Outcome:
        log.warning("handover %s is over (%s went offline): task dropped", req.handover_id,
                    self.rid)  # fmt: skip
        self._answer(req, HandoverStatus.FINISHED, Outcome.FAILURE)
        return Outcome.FAILURE

    def close(self) -> None:
        self.stop_event.set()
        for c in (
            self.pub_vr,
            self.sub_truth,
            self.sub_joints,
            self.sub_status,
            self.sub_wrench,
            self.sub_handover,
            self.pub_handover,
            self.robot_alive,
        ):
            c.close()
        self.token.undeclare()
        if self.own_session:
            self.z.close()


def holds(truth: SimTruth, target: str = "bottle_0") -> bool:
    """Both fingers press on the target (more than HOLD_N each, as the judge counts)."""
    return all(contact_force(truth, target, f) > HOLD_N for f in ("finger_left", "finger_right"))


def takeover_stage(truth: SimTruth, handback: bool = False) -> str:
    """Where to take a task up, from what the eyes see (logged: the flywheel's record of
    why interventions fail). With `handback`, as the stand-in always did: a held bottle
    is pressed unless it is nearly upright."""
    bottle = truth.pose()
    tilt, held = bottle.tilt_deg, holds(truth)
    lying = abs(tilt - 90.0) <= LYING_IN_HAND_DEG
    if handback:
        start = ("place" if tilt < 15 else "press") if held else "pick"
    elif held and lying and contact_force(truth, "bottle_0", "table") > 0.0:
        start = "pick"  # a policy's grip on a bottle it never lifted: grasp it afresh
    elif held:
        start = in_hand_stage(tilt)
    elif tilt <= PLACE_TILT and bottle.position[2] > TABLE_Z:
        start = "release"  # standing: the policy did it; only the hand is in the way
    else:
        start = "pick"
    log.info("taking over at %s: bottle at %s, tilt %.0f deg, %s", start,
             np.round(bottle.position, 3).tolist(), tilt,
             "in the hand" if held else "not held")  # fmt: skip
    return start


def _seen_edge(truth: SimTruth, style: Style) -> float:
    """The table's front edge as the eyes place it: the scene's (or the nominal one),
    off by the style's `edge_error`."""
    true = truth.scene.table_edge_x if truth.scene is not None else TABLE_EDGE_X
    return true + style.edge_error


def in_hand_stage(tilt_deg: float) -> str:
    """What a held, lifted bottle needs: lying in the hand, the press; at any other tilt
    (half turned, leaning, upside down), to be set down, where it stands or lies to be
    picked again."""
    return "press" if abs(tilt_deg - 90.0) <= LYING_IN_HAND_DEG else "place"


def _axis(quat) -> np.ndarray:
    from services.teleop.bridge import quat_to_matrix

    return quat_to_matrix(quat)[:, 2]


def main() -> None:
    import argparse
    import signal

    from services.fabric.cli import setup_logging

    ap = argparse.ArgumentParser(
        prog="python -m services.teleop.scripted",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--robot-id", default=None)
    ap.add_argument("--connect", action="append", default=None, help="Zenoh endpoint")
    ap.add_argument("--episodes", type=int, default=0, help="perform N episodes now")
    ap.add_argument("--standby", action="store_true", help="wait for handover requests")
    ap.add_argument("--seed", type=int, default=0, help="randomisation seed")
    ap.add_argument("--log-level", default="info")
    args = ap.parse_args()
    over: dict = {"seed": args.seed}
    if args.robot_id:
        over["robot_id"] = args.robot_id
    if args.connect:
        over["zenoh"] = {"connect": args.connect}
    settings = TeleopSettings.load(None, **over)
    setup_logging(args.log_level)
    op = ScriptedOperator(settings)
    signal.signal(signal.SIGTERM, lambda *_: op.stop_event.set())
    try:
        for i in range(args.episodes):
            outcome = op.episode()
            print(f"episode {i}: {outcome.value}", flush=True)
        if args.standby or not args.episodes:
            op.standby()
    except KeyboardInterrupt:
        pass
    finally:
        op.close()


if __name__ == "__main__":
    main()
