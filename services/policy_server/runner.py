"""One robot driven by one checkpoint: observations in, a JointCommand every tick out.

Threads: Zenoh callbacks only store the latest sample of each stream; the control
thread answers every JointState (the robot's tick) with the blended action for that
tick; the inference thread computes the next chunk on the latest observation while
the current one executes, so inference never stalls the 50 Hz stream. In lockstep
the control thread runs inference itself when a new chunk is due (the robot waits
for the tick's answer), so results do not depend on inference speed.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from collections import deque

import numpy as np
import zenoh

from schemas import (
    ClockMode,
    CommandSource,
    CompressedImage,
    JointCommand,
    JointState,
    PolicyState,
    PolicyStatus,
    RobotStatus,
    Wrench,
    keys,
)
from services.fabric import TypedPublisher, TypedSubscriber
from services.policy_server.checkpoint import CheckpointError, LoadedPolicy, Observation
from services.policy_server.chunks import ActionSchedule, check_chunk
from services.policy_server.settings import PolicyServerSettings
from services.robot_model import RobotModel

log = logging.getLogger(__name__)


def lower_thread_priority(delta: int) -> None:
    """Make the calling thread `delta` nicer (Linux keeps a nice value per thread, and the
    torch/OpenMP workers this thread starts inherit it). Raising niceness needs no
    privilege, so this works in a container too; elsewhere it is a no-op."""
    if delta <= 0 or not hasattr(os, "setpriority"):
        return
    tid = threading.get_native_id()
    try:
        now = os.getpriority(os.PRIO_PROCESS, tid)
        os.setpriority(os.PRIO_PROCESS, tid, min(19, now + delta))
    except OSError as err:
        log.warning("inference thread keeps its priority: %s", err)


def realtime_thread(priority: int) -> bool:
    """Put the calling thread in SCHED_FIFO at `priority` (Linux: pid 0 is the calling
    thread, and other threads keep their policy). The 50 Hz path sleeps between ticks, so
    it cannot starve the machine; the kernel's RT throttling (95%) is the backstop."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except OSError as err:  # no CAP_SYS_NICE (a container, a user): as before
        log.warning("thread %s stays SCHED_OTHER: %s", threading.current_thread().name, err)
        return False


class RobotRunner:
    def __init__(
        self,
        session: zenoh.Session,
        rid: str,
        policy: LoadedPolicy,
        settings: PolicyServerSettings,
        lockstep: bool = False,
    ):
        self.rid = rid
        self.policy = policy
        self.s = settings
        self.sender = keys.policy_client_id(rid)
        self.lockstep = lockstep
        # realtime only: in lockstep the robot waits for each answer, so nothing is late
        self._rt_priority = 0 if lockstep else settings.control_rt_priority
        self._rt_threads: set[int] = set()  # native ids already put in SCHED_FIFO
        self.state = PolicyState.RUNNING
        self.error: str | None = None
        self.schedule = ActionSchedule(settings.ensemble_coeff)
        self.latencies: deque[float] = deque(maxlen=200)
        self.chunks = self.commands_sent = self.late_ticks = self.invalid = 0
        self.tick_errors = 0
        self.stale_images = 0  # lockstep inferences that ran on an older image
        self._invalid_run = 0
        self._lock = threading.Lock()
        self._joints: JointState | None = None
        self._wrench: Wrench | None = None
        self._images: dict[str, tuple[int, bytes]] = {}  # camera -> (stamp ns, JPEG)
        self._image_arrived = threading.Condition(self._lock)
        self._last_target: np.ndarray | None = None
        self._infer_busy_since: float | None = None
        self._ticks: queue.Queue[JointState] = queue.Queue(maxsize=8)
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._pub_lock = threading.Lock()  # no put on a publisher stop() has undeclared
        self._closed = False
        self.session = session
        self.robot: RobotModel | None = None  # fetched by the control thread at start
        self.pub_cmd = TypedPublisher(
            session,
            keys.cmd_joints(rid),
            JointCommand,
            express=True,
            drop_when_congested=False,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
        )
        self.pub_status = TypedPublisher(
            session, keys.policy_status(rid), PolicyStatus, drop_when_congested=False
        )
        self.subs = [
            TypedSubscriber(session, keys.joints(rid), JointState, self._on_joints),
            TypedSubscriber(session, keys.wrench(rid), Wrench, self._on_wrench),
            TypedSubscriber(session, keys.status(rid), RobotStatus, self._on_status),
        ]
        self._period_ns: dict[str, int] = {}
        for cam in policy.cameras:
            key = keys.camera_head(rid) if cam == "head" else keys.camera_gripper(rid)
            hz = keys.topic_for_key(key, rid).rate_hz
            self._period_ns[cam] = int(1e9 / hz)
            self.subs.append(
                TypedSubscriber(
                    session, key, CompressedImage, lambda m, _k, c=cam: self._on_image(c, m)
                )
            )
        self.threads = [threading.Thread(target=self._control_loop, daemon=True, name=f"ctl-{rid}")]
        if not lockstep:
            self.threads.append(
                threading.Thread(target=self._inference_loop, daemon=True, name=f"inf-{rid}")
            )
        for t in self.threads:
            t.start()
        log.info(
            "running %s on %s (%s, %s clock)",
            policy.path,
            rid,
            policy.layout,
            "lockstep" if lockstep else "realtime",
        )

    def _realtime_here(self) -> None:
        """control_rt_priority for the calling thread, once per thread (realtime only)."""
        tid = threading.get_native_id()
        if self._rt_priority and tid not in self._rt_threads:
            self._rt_threads.add(tid)
            realtime_thread(self._rt_priority)

    # ------------------------------------------------------------------ inputs
    def _on_joints(self, msg: JointState, _key: str) -> None:
        self._realtime_here()  # Zenoh's delivering thread
        with self._lock:
            self._joints = msg
        try:
            self._ticks.put_nowait(msg)
        except queue.Full:  # the control thread is behind: keep the newest tick
            try:
                self._ticks.get_nowait()
            except queue.Empty:
                pass
            self._ticks.put_nowait(msg)

    def _on_wrench(self, msg: Wrench, _key: str) -> None:
        with self._lock:
            self._wrench = msg

    def _on_image(self, cam: str, msg: CompressedImage) -> None:
        with self._lock:
            self._images[cam] = (msg.stamp_ns, msg.data)
            self._image_arrived.notify_all()

    def _await_images(self, stamp_ns: int, timeout_s: float = 2.0) -> None:
        """Lockstep: wait until each camera's image is the latest sample due by this
        tick (younger than one period of its stream). The robot published it before the
        tick, but it travels on its own link and priority and may still be on its way."""

        def stale() -> list[str]:
            return [
                c
                for c, (t, _) in self._images.items()
                if c in self._period_ns and t <= stamp_ns - self._period_ns[c]
            ]

        with self._image_arrived:
            if not self._image_arrived.wait_for(lambda: not stale(), timeout_s):
                self.stale_images += 1
                log.warning("%s: images %s not the latest due at tick stamp %d", self.rid,
                            stale(), stamp_ns)  # fmt: skip

    def _on_status(self, msg: RobotStatus, _key: str) -> None:
        if msg.clock == ClockMode.LOCKSTEP and not self.lockstep:
            log.warning("%s runs a lockstep clock; start the policy with lockstep=true", self.rid)

    def observation(self, tick: int) -> Observation | None:
        with self._lock:
            if self._joints is None or self._wrench is None:
                return None
            if any(c not in self._images for c in self.policy.cameras):
                return None
            return Observation(
                tick=tick,
                joints=list(self._joints.position),
                force=list(self._wrench.force),
                torque=list(self._wrench.torque),
                images={c: data for c, (_, data) in self._images.items()},
            )

    # ------------------------------------------------------------------ inference
    def _infer(self, tick: int) -> None:
        obs = self.observation(tick)
        if obs is None:
            return
        try:
            chunk, seconds = self.policy.infer(obs)
        except CheckpointError as err:
            log.debug("no inference at tick %d: %s", tick, err)
            return
        except Exception as err:  # noqa: BLE001 - a failing model is an error state
            self._fail(f"inference failed: {type(err).__name__}: {err}")
            return
        self.latencies.append(seconds)
        lim = self.robot
        if lim is None:  # not described yet: nothing can be checked, so nothing is sent
            return
        why = check_chunk(
            chunk,
            np.asarray(obs.joints),
            self.s.max_jump_rad,
            self.s.limit_margin,
            lim.lower,
            lim.upper,
        )
        with self._lock:
            if why is not None:
                self.invalid += 1
                self._invalid_run += 1
                log.warning("invalid chunk %d on %s: %s", self.invalid, self.rid, why)
                if self._invalid_run >= self.s.max_invalid:
                    self._fail(f"{self._invalid_run} invalid chunks in a row; last: {why}")
                return
            self._invalid_run = 0
            self.chunks += 1
            self.schedule.add(tick, chunk)

    def _due(self, tick: int) -> bool:
        last = self.schedule.last_anchor()
        return (
            last is None or tick - last >= self.s.replan_ticks or self.schedule.action(tick) is None
        )

    def _inference_loop(self) -> None:
        lower_thread_priority(self.s.inference_nice)
        while self.robot is None:  # no chunk before the limits are known
            if self._stop.wait(0.05) or self.state != PolicyState.RUNNING:
                return
        while not self._stop.is_set():
            with self._lock:
                tick = self._joints.tick if self._joints and self._joints.tick is not None else None
            if tick is None or not self._due(tick):
                self._wake.wait(0.005)
                self._wake.clear()
                continue
            self._infer_busy_since = time.monotonic()
            self._infer(tick)
            self._infer_busy_since = None

    # ------------------------------------------------------------------ commands
    def _control_loop(self) -> None:
        self._realtime_here()
        try:  # the joint limits chunks are checked against: the robot's own
            self.robot = RobotModel.fetch(self.session, self.rid, self.s.description_timeout_s)
        except Exception as err:  # noqa: BLE001 - no description: nothing may be sent
            self._fail(f"no description from robot {self.rid}: {err}")
            return
        answered = None  # lockstep: the tick answered last (tick 0 repeats until owned)
        while not self._stop.is_set():
            try:
                js = self._ticks.get(timeout=0.1)
            except queue.Empty:
                continue
            if self.state != PolicyState.RUNNING:
                continue
            if self.lockstep and js.tick is not None and js.tick == answered:
                continue
            answered = js.tick
            try:
                if not self._answer(js):
                    return
            except Exception as err:  # noqa: BLE001 - a bad tick must not kill the thread
                self.tick_errors += 1
                if self.tick_errors <= 20 or self.tick_errors % 500 == 0:
                    log.warning("tick %s on %s not answered: %s", js.tick, self.rid, err)

    def _answer(self, js: JointState) -> bool:
        """Command tick `js`; False once the runner is closed."""
        tick = js.tick if js.tick is not None else 0
        if self.lockstep and self._due(tick):
            self._await_images(js.stamp_ns)
            self._infer(tick)
        with self._lock:
            action = self.schedule.action(tick)
        if action is None:
            self.late_ticks += 1
            action = self._last_target if self._last_target is not None else np.asarray(js.position)
        self._wake.set()
        self._last_target = action
        cmd = JointCommand(
            stamp_ns=js.stamp_ns,  # answers this tick: same clock as the robot
            position=[float(v) for v in action],
            source=CommandSource.POLICY,
            sender=self.sender,
            tick=js.tick,
            # lockstep: the images are read only on the ticks inference runs, and whether
            # the next tick is one is known now (nothing else adds chunks in between)
            images_wanted=not self.lockstep or self._due(tick + 1),
        )
        with self._pub_lock:
            if self._closed:
                return False
            self.pub_cmd.put(cmd)
        self.commands_sent += 1
        return True

    # ------------------------------------------------------------------ status
    def _fail(self, why: str) -> None:
        self.state = PolicyState.ERROR
        self.error = why
        log.error("policy on %s stopped: %s", self.rid, why)
        self.publish_status()

    def status(self) -> PolicyStatus:
        lat = np.array(self.latencies) * 1e3 if self.latencies else None
        return PolicyStatus(
            robot_id=self.rid,
            state=self.state,
            checkpoint=str(self.policy.path),
            checkpoint_sha256=self.policy.sha256,
            latency_p50_ms=None if lat is None else float(np.percentile(lat, 50)),
            latency_p95_ms=None if lat is None else float(np.percentile(lat, 95)),
            latency_p99_ms=None if lat is None else float(np.percentile(lat, 99)),
            chunks=self.chunks,
            commands_sent=self.commands_sent,
            late_ticks=self.late_ticks,
            invalid_outputs=self.invalid,
            error=self.error,
        )

    def publish_status(self) -> None:
        """A no-op once stopped: the server's status loop may still hold this runner after
        a START replaced it."""
        with self._pub_lock:
            if not self._closed:
                self.pub_status.put(self.status())

    def stop(self) -> None:
        if self.state == PolicyState.RUNNING:
            self.state = PolicyState.STOPPED
        self._stop.set()
        self._wake.set()
        for t in self.threads:
            t.join(timeout=5)
        with self._pub_lock:
            if self._closed:
                return
            self._closed = True
            for sub in self.subs:
                sub.close()
            self.pub_status.put(self.status())
            self.pub_cmd.close()
            self.pub_status.close()
