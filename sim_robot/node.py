"""The robot process: GhostSim behind the contract's Zenoh keys, rates and units.

Publishes joints 50 Hz, wrench 40 Hz, gripper camera 30 Hz, head panorama 10 Hz,
status 1 Hz and on change, sim truth 10 Hz. Moves only on the control owner's
JointCommands, through the safety gate; holds position when the owner is silent
for longer than the watchdog. Two clocks: realtime (wall clock, stamps are wall
time) and lockstep (a tick advances when the owner has answered it; after start and
after each reset, tick 0 waits for its first owner, so a run is the same whenever the
claim comes, and only then do unowned ticks idle on at real-time pace). In lockstep with
lockstep_images "wanted" (evaluation), a camera sample is rendered only once the owner
says it will read the next tick's images; what it then reads is the sample, stamp and
image every-frame rendering would have given it.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import zenoh

from schemas import (
    CONTROL_PERIOD_S,
    JOINT_NAMES,
    ClockMode,
    ControlReply,
    ControlRequest,
    JointCommand,
    JointState,
    RobotDescriptionRequest,
    RobotMode,
    RobotStatus,
    SimResetReply,
    SimResetRequest,
    SimTruth,
    Wrench,
    keys,
)
from services.fabric import (
    TypedPublisher,
    TypedQueryable,
    TypedSubscriber,
    declare_alive,
    open_session,
)
from sim_robot.description import describe
from sim_robot.ownership import Owner, decide
from sim_robot.physics import SUBSTEPS, TICK_S, TIMESTEP, GhostSim
from sim_robot.render import CameraWorker
from sim_robot.safety import FINGERS, CommandGate, rate_limit
from sim_robot.scenario import generate
from sim_robot.settings import SimRobotSettings
from sim_robot.truth import truth_of

log = logging.getLogger(__name__)

NS = 1_000_000_000
RATES_HZ = {"wrench": 40.0, "gripper": 30.0, "head": 10.0, "truth": 10.0}


class Schedule:
    """Sample times of a stream in sim nanoseconds: the first substep at or after each due."""

    def __init__(self, hz: float):
        self.period_ns = int(round(NS / hz))
        self.next_ns = 0

    def due(self, t_ns: int) -> bool:
        if t_ns >= self.next_ns:
            self.next_ns += self.period_ns
            return True
        return False


class RobotNode:
    def __init__(self, settings: SimRobotSettings):
        self.s = settings
        self.rid = settings.robot_id
        self.lockstep = settings.clock == ClockMode.LOCKSTEP
        self.sim = GhostSim(
            generate(settings.scenario_seed, settings.split, variation=settings.variation),
            interpolate=settings.target_interpolation,
            ft_cutoff_hz=settings.ft_cutoff_hz or None,
        )
        self.gate = CommandGate(settings.max_jump_rad, settings.max_jump_m)
        self.stop_event = threading.Event()
        self._lock = threading.Lock()
        self._cmd_ready = threading.Condition(self._lock)
        self.owner: Owner | None = None
        self.latest_cmd: JointCommand | None = None  # latest accepted, from the owner
        self.latest_cmd_t_ns = -1  # sim time it was received (realtime watchdog)
        self.t0 = time.monotonic()
        self.rejected = 0
        self.last_reject: str | None = None
        self.faults: list[str] = []
        self.mode = RobotMode.IDLE
        self.tick = 0
        self._at_start = self.lockstep  # tick 0 waits for the first owner (lockstep)
        self._status_wall_due = 0.0  # monotonic time of the next status while tick 0 waits
        self._start_images_sent = False
        self.hold_target: np.ndarray | None = None
        self._seen_decode_rejects = 0
        self._lateness: list[float] = []
        self._late_p99_ms: float | None = None
        self._status_dirty = True
        self._reset_requests: list[tuple[SimResetRequest, threading.Event, list]] = []
        # lockstep_images "wanted": each stream's latest camera sample waits here until
        # the owner's answer says it will read the images of the next tick
        self.render_wanted_only = self.lockstep and settings.lockstep_images == "wanted"
        self._images_wanted = True
        self._pending: dict[str, tuple[int, np.ndarray]] = {}

        self.session = open_session(settings.zenoh)
        z = self.session
        rid = self.rid
        # State streams get their own high-priority queues and are never dropped for
        # congestion: image traffic through the router must not delay or drop them
        # (measured: 1 in 30,000 joint states dropped otherwise). Images may drop.
        hi = zenoh.Priority.INTERACTIVE_HIGH
        self.pub_joints = TypedPublisher(
            z, keys.joints(rid), JointState, express=True, priority=hi, drop_when_congested=False
        )
        self.pub_wrench = TypedPublisher(
            z, keys.wrench(rid), Wrench, express=True, priority=hi, drop_when_congested=False
        )
        self.pub_status = TypedPublisher(
            z, keys.status(rid), RobotStatus, priority=hi, drop_when_congested=False
        )
        self.pub_truth = TypedPublisher(
            z, keys.sim_truth(rid), SimTruth, priority=hi, drop_when_congested=False
        )
        self.sub_cmd = TypedSubscriber(z, keys.cmd_joints(rid), JointCommand, self._on_command)
        self.q_control = TypedQueryable(z, keys.control(rid), ControlRequest, self._on_control)
        self.q_reset = TypedQueryable(z, keys.sim_reset(rid), SimResetRequest, self._on_reset)
        self.description = describe(rid)  # the robot's body as clients build it
        self.q_description = TypedQueryable(
            z, keys.description(rid), RobotDescriptionRequest, lambda _req: self.description
        )
        self.cameras: dict[str, CameraWorker] = {}
        if settings.cameras:
            zcfg = settings.zenoh.model_dump(mode="json")
            zcfg["mode"] = "client" if settings.zenoh.mode == "client" else "peer"
            for stream, key in (
                ("gripper", keys.camera_gripper(rid)),
                ("head", keys.camera_head(rid)),
            ):
                self.cameras[stream] = CameraWorker(
                    stream, self.sim.xml, zcfg, key, settings.jpeg_quality
                )
        self.token = declare_alive(z, "sim_robot", rid)
        self._new_schedules()

    # ------------------------------------------------------------------ Zenoh handlers
    def _reject(self, reason: str) -> None:
        with self._lock:
            self.rejected += 1
            self.last_reject = reason
            self._status_dirty = True
        if self.rejected <= 20 or self.rejected % 500 == 0:
            log.warning("command rejected (%d): %s", self.rejected, reason)

    def _on_command(self, cmd: JointCommand, _key: str) -> None:
        with self._lock:
            owner = self.owner
        if owner is None or cmd.sender != owner.client_id:
            self._reject(f"not the control owner: {cmd.sender}")
            return
        if self.lockstep and cmd.tick is not None and cmd.tick < self.tick:
            return  # a late answer to a past tick must not displace this tick's
        with self._cmd_ready:
            self.latest_cmd = cmd
            # receipt time on the sim clock (realtime: sim time runs with the wall clock)
            self.latest_cmd_t_ns = int((time.monotonic() - self.t0) * NS)
            self._cmd_ready.notify_all()

    def _on_control(self, req: ControlRequest) -> ControlReply:
        with self._lock:
            d = decide(self.owner, req)
            self.owner = d.owner
            if d.change is not None:  # a new owner's or a free robot's: no old command
                self.latest_cmd = None
                self._status_dirty = True
            if d.change == "claimed":
                self.hold_target = None
            return d.reply

    def _on_reset(self, req: SimResetRequest) -> SimResetReply:
        done = threading.Event()
        result: list = []
        with self._lock:
            self._reset_requests.append((req, done, result))
        if not done.wait(30.0):
            return SimResetReply(ok=False, seed=req.seed, reason="reset timed out")
        return result[0]

    # ------------------------------------------------------------------ helpers
    def _new_schedules(self) -> None:
        self.sched = {name: Schedule(hz) for name, hz in RATES_HZ.items()}
        self.next_status_ns = 0
        self._pending.clear()

    def stamp(self, sim_ns: int) -> int:
        return sim_ns if self.lockstep else self.epoch_ns + sim_ns

    def _apply_resets(self) -> None:
        with self._lock:
            pending, self._reset_requests = self._reset_requests, []
        for req, done, result in pending:
            try:
                scenario = generate(req.seed, req.split, req.kinds, req.variation)
                self.sim.load(scenario)
                for cam in self.cameras.values():
                    cam.load(self.sim.xml)
                with self._lock:
                    self.owner = None
                    self.latest_cmd = None
                    self.hold_target = None
                    self.faults.clear()
                    self.tick = 0
                    self._at_start = self.lockstep
                    self._start_images_sent = False
                    self._status_dirty = True
                self._new_schedules()
                self.t0 = time.monotonic()
                self.epoch_ns = time.time_ns()
                result.append(SimResetReply(ok=True, seed=req.seed, scenario=scenario.summary()))
                log.info(
                    "scenario %d (%s, variation %s) loaded", req.seed, req.split, req.variation
                )
            except Exception as err:  # bad kinds etc.: reply, keep serving
                result.append(SimResetReply(ok=False, seed=req.seed, reason=str(err)))
            done.set()

    def _fault(self, text: str) -> None:
        with self._lock:
            if text not in self.faults:
                self.faults = (self.faults + [text])[-5:]
                self._status_dirty = True

    # ------------------------------------------------------------------ control
    def _command_for_tick(self) -> None:
        """Choose this tick's joint targets: owner's command, or hold."""
        measured = self.sim.joint_state()[0]
        t_ns = self.sim.time_ns
        with self._lock:
            cmd, owner = self.latest_cmd, self.owner
        fresh = False
        self._images_wanted = True  # a tick nobody answered renders as usual
        if owner is not None and cmd is not None:
            if self.lockstep:
                fresh = cmd.tick == self.tick
            else:  # valid for this tick only if still younger than the watchdog at its end
                age_at_end = t_ns + int(TICK_S * NS) - self.latest_cmd_t_ns
                fresh = age_at_end <= int(self.s.watchdog_s * NS)
        if fresh and cmd is not None:
            verdict = self.gate.check(cmd.position, measured)
            if not verdict.accepted:
                self._reject(verdict.reason or "invalid")
                fresh = False
            else:
                if verdict.clamped:
                    self._fault("clamped to joint limits")
                goal = verdict.target
                self._images_wanted = cmd.images_wanted
                self.sim.set_targets(rate_limit(self.sim.targets, goal, TICK_S))
                self.hold_target = None
                self._set_mode(RobotMode.COMMANDED)
                return
        # hold: the arm where it is when the hold began; the fingers keep their last
        # target, so a held bottle stays squeezed instead of slipping out
        if self.hold_target is None:
            self.hold_target = measured.copy()
            self.hold_target[FINGERS] = self.sim.targets[FINGERS]
            self.sim.set_targets(self.hold_target)
        self._set_mode(RobotMode.IDLE if owner is None else RobotMode.HOLDING)

    def _set_mode(self, mode: RobotMode) -> None:
        if mode != self.mode:
            self.mode = mode
            self._status_dirty = True

    def _wait_lockstep_answer(self) -> None:
        """Until the owner answers this tick, or the timeout. Tick 0 waits longer for its
        first answer and is republished every 20 ms meanwhile: an owner that claimed before
        it could answer (or took over from one that never did) has it to answer."""
        first = self.tick == 0
        if first:
            self._maybe_status()  # a new owner's status before its first tick
        timeout = self.s.lockstep_first_timeout_s if first else self.s.lockstep_timeout_s
        end = time.monotonic() + timeout
        while True:
            with self._cmd_ready:
                if self.owner is None:
                    return
                remaining = end - time.monotonic()
                if self._answered() or remaining <= 0 or self.stop_event.is_set():
                    return
                self._cmd_ready.wait(min(remaining, TICK_S) if first else remaining)
                if self._answered():
                    return
            if first:  # the status first: the bridge answers once it sees itself the owner
                self._status_on_wall_clock()
                self.pub_joints.put(self._joint_msg())

    def _answered(self) -> bool:
        """Whether the owner's latest command answers this tick (call with the lock held)."""
        return self.latest_cmd is not None and self.latest_cmd.tick == self.tick

    # ------------------------------------------------------------------ publishing
    def _joint_msg(self) -> JointState:
        pos, vel, eff = self.sim.joint_state()
        return JointState(
            stamp_ns=self.stamp(self.sim.time_ns),
            name=list(JOINT_NAMES),
            position=pos.tolist(),
            velocity=vel.tolist(),
            effort=eff.tolist(),
            tick=self.tick,
        )

    def _truth_msg(self) -> SimTruth:
        return truth_of(self.sim, self.stamp(self.sim.time_ns), self.tick)

    def _status_msg(self) -> RobotStatus:
        with self._lock:
            o = self.owner
            return RobotStatus(
                stamp_ns=self.stamp(self.sim.time_ns),
                robot_id=self.rid,
                mode=self.mode,
                clock=self.s.clock,
                owner=o.client_id if o else None,
                owner_source=o.source if o else None,
                faults=list(self.faults),
                rejected_commands=self.rejected + self.sub_cmd.stats.rejected,
                last_reject_reason=self.last_reject or self.sub_cmd.stats.last_error,
                sim_time_ns=self.sim.time_ns,
                tick=self.tick,
                scenario_seed=self.sim.scenario.seed,
                scenario_split=self.sim.scenario.split,
                scenario_variation=self.sim.scenario.variation.mode,
                loop_late_p99_ms=self._late_p99_ms,
                gripper_frames_skipped=self._skipped("gripper"),
                head_frames_skipped=self._skipped("head"),
            )

    def _skipped(self, stream: str) -> int:
        cam = self.cameras.get(stream)
        return 0 if cam is None else cam.skipped

    def _maybe_status(self) -> None:
        t = self.sim.time_ns
        n_rej = self.sub_cmd.stats.rejected
        if n_rej != self._seen_decode_rejects:
            self._seen_decode_rejects = n_rej
            self._status_dirty = True
        if self._status_dirty or t >= self.next_status_ns:
            self._status_dirty = False
            if t >= self.next_status_ns:
                self.next_status_ns = t + int(self.s.status_period_s * NS)
                if self._lateness:
                    self._late_p99_ms = float(np.percentile(self._lateness, 99)) * 1e3
                    self._lateness.clear()
            self.pub_status.put(self._status_msg())

    # ------------------------------------------------------------------ main loop
    def run(self) -> None:
        self.t0 = time.monotonic()
        self.epoch_ns = time.time_ns()
        log.info(
            "sim robot %s up (%s clock, scenario %d)",
            self.rid,
            self.s.clock,
            self.sim.scenario.seed,
        )
        print(f"sim_robot {self.rid} ready", flush=True)
        while not self.stop_event.is_set():
            self._apply_resets()
            self._tick_once()

    def _tick_once(self) -> None:
        sim = self.sim
        if self.lockstep:
            for cam in self.cameras.values():
                cam.wait()  # every image up to now is out before the tick opens
            if self._at_start:
                if self.owner is None:
                    self._hold_at_start()
                    return
                self._at_start = False
            elif self.owner is None:
                time.sleep(TICK_S)  # nobody to answer: idle at real-time pace
        self._sleep_until(sim.time_ns)
        if not self.lockstep:
            self._lateness.append(time.monotonic() - (self.t0 + sim.time_ns / NS))
        self.pub_joints.put(self._joint_msg())
        if self.lockstep:
            self._wait_lockstep_answer()
        self._command_for_tick()
        self._maybe_status()
        samples: list[tuple[int, object]] = []
        for _ in range(SUBSTEPS):
            sim.substep()
            t = sim.time_ns
            if self.sched["wrench"].due(t):
                f, tq = sim.wrench()
                samples.append(
                    (t, Wrench(stamp_ns=self.stamp(t), force=f.tolist(), torque=tq.tolist()))
                )
            if self.sched["truth"].due(t):
                samples.append((t, self._truth_msg()))
            for stream, cam in self.cameras.items():
                if self.sched[stream].due(t):
                    if self.render_wanted_only:  # the latest sample, rendered if wanted
                        self._pending[stream] = (t, sim.data.qpos.copy())
                    else:
                        samples.append((t, (cam, sim.data.qpos.copy())))
        if self._pending and self._images_wanted:
            # the same samples, stamps and images "all" would have published last
            for stream, (t, qpos) in self._pending.items():
                self.cameras[stream].submit(self.stamp(t), qpos)
            self._pending.clear()
        for t, item in samples:
            self._sleep_until(t)
            if isinstance(item, Wrench):
                self.pub_wrench.put(item)
            elif isinstance(item, SimTruth):
                self.pub_truth.put(item)
            else:
                cam, qpos = item
                cam.submit(self.stamp(t), qpos)
        self.tick += 1

    def _hold_at_start(self) -> None:
        """Lockstep before the first owner: tick 0 again, physics still. What a client
        may wait for before it claims is published, as of t=0: joints, truth, status and
        the cameras' images once (rendering moves nothing). The wrench is not: each
        reading draws sensor noise, and a varying number of draws here would make the
        run depend on when the claim came."""
        self.pub_joints.put(self._joint_msg())
        self.pub_truth.put(self._truth_msg())
        if not self._start_images_sent:
            for cam in self.cameras.values():
                cam.submit(self.stamp(self.sim.time_ns), self.sim.data.qpos.copy())
            self._start_images_sent = True
        self._status_on_wall_clock()
        time.sleep(TICK_S)

    def _status_on_wall_clock(self) -> None:
        """While tick 0 waits, sim time stands still: the 1 Hz status goes by wall time
        then, or the fleet would take a robot that waits for its owner for a dead one."""
        now = time.monotonic()
        if now >= self._status_wall_due:
            self._status_wall_due = now + self.s.status_period_s
            self._status_dirty = True
        self._maybe_status()

    def _sleep_until(self, sim_ns: int) -> None:
        """Realtime: wait for the wall time of a sim instant. Lockstep: never wait."""
        if self.lockstep:
            return
        delay = self.t0 + sim_ns / NS - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    def close(self) -> None:
        self.stop_event.set()
        for cam in self.cameras.values():
            cam.close()
        for closer in (
            self.sub_cmd,
            self.q_control,
            self.q_reset,
            self.q_description,
            self.pub_joints,
            self.pub_wrench,
            self.pub_status,
            self.pub_truth,
        ):
            closer.close()
        self.token.undeclare()
        self.session.close()


assert TIMESTEP * SUBSTEPS == TICK_S
assert abs(TICK_S - CONTROL_PERIOD_S) < 1e-12  # the tick every client assumes
