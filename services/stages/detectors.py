"""Pick -> Press -> Place tracking from joints, fingers and the wrist wrench.

Only what the real robot reports is used (never sim truth):
- Pick:  the fingers stall on an object (commanded further closed than they are,
         squeezing, not at the empty-closed stop), then the tool rises with it.
- Press: with the grasp held, a contact transient on the wrist (force beyond the
         payload's weight, torque about y/z) from pushing the bottle against the
         table edge, then the contact ends with the grasp still held.
- Place: the load moves onto the table (a force transient), the fingers open, and
         the tool leaves an empty gripper behind.
Each stage has a deadline and limits (excess force, lost grasp, no progress,
tracking error). Every decision carries the numbers behind it (evidence).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas import ARM_JOINTS as ARM
from schemas import CONTROL_PERIOD_S as TICK_S
from schemas import FINGER_JOINTS as FINGERS
from schemas import Stage
from services.stages.signals import Hold, LowPass, RobotKinematics, Signals

STAGES = (Stage.PICK, Stage.PRESS, Stage.PLACE)
STAGE_INDEX = {Stage.PICK: 0, Stage.PRESS: 1, Stage.PLACE: 2}
DONE_INDEX = 3  # frame label after Place is confirmed


@dataclass(frozen=True)
class StageLimits:
    """Thresholds and deadlines; defaults fit Ghost's gripper and wrist sensor."""

    deadline_s: dict[str, float] = field(
        default_factory=lambda: {"pick": 25.0, "press": 20.0, "place": 20.0}
    )
    empty_aperture_m: float = 0.008  # both fingers together: below this nothing is held
    squeeze_n: float = 5.0  # finger effort that means "pressing on something"
    grasp_hold_s: float = 0.2
    lift_m: float = 0.025  # tool rise with the grasp held that confirms Pick
    max_misses: int = 2  # empty closes before Pick fails
    press_force_n: float = 12.0  # wrench beyond the payload weight: contact
    press_torque_nm: float = 2.5  # |Ty| or |Tz| beyond this: contact
    press_contact_s: float = 0.1
    # Turning a lying bottle upright on the edge takes the hand down several centimetres
    # while in contact; a press that settles before that (a touch, a shallow press) is not
    # one, however its transient looks.
    press_travel_m: float = 0.03
    # The press is done (bottle upright) when the transient has subsided below
    # settle_fraction of its peak (or the quiet floor) for quiet_s, grasp held.
    settle_fraction: float = 0.5
    quiet_force_n: float = 6.0
    quiet_torque_nm: float = 1.2
    quiet_s: float = 0.1
    # The press's moment (bottle upright in the grasp): the torque |Ty|+|Tz| of the
    # contact has fallen below this fraction of its peak (fit to the sim judge).
    upright_fraction: float = 0.55
    transfer_force_n: float = 8.0  # load onto the table during Place
    release_m: float = 0.008  # aperture opening that means "released"
    released_m: float = 0.004  # opening beyond the grasp that marks the release moment
    away_m: float = 0.06  # tool distance from the release point needed to confirm Place
    empty_force_n: float = 5.0  # after release: nothing left hanging in the gripper
    excess_force_n: float = 90.0
    excess_torque_nm: float = 12.0
    excess_s: float = 0.1
    stall_s: float = 6.0  # no joint motion and no new command for this long
    tracking_rad: float = 0.35
    tracking_s: float = 1.0
    filter_tau_s: float = 0.06


@dataclass
class TickObservation:
    """What the robot reported at one 50 Hz control tick (zero-order hold)."""

    t: float  # seconds since the episode start
    position: np.ndarray  # (10,)
    velocity: np.ndarray  # (10,)
    effort: np.ndarray  # (10,)
    force: np.ndarray  # (3,) wrist sensor frame, tared
    torque: np.ndarray  # (3,)
    command: np.ndarray | None = None  # (10,) the joint command in force, if any

    @classmethod
    def from_messages(cls, t: float, joints, wrench, command=None) -> TickObservation:
        """From a JointState, the latest Wrench and the command in force (or None)."""
        return cls(
            t=t,
            position=np.asarray(joints.position),
            velocity=np.asarray(joints.velocity),
            effort=np.asarray(joints.effort),
            force=np.asarray(wrench.force),
            torque=np.asarray(wrench.torque),
            command=None if command is None else np.asarray(command.position),
        )


@dataclass
class StageEvent:
    kind: str  # "started" | "confirmed" | "failed"
    stage: Stage
    t: float
    evidence: dict[str, float | int | bool | str | None] = field(default_factory=dict)
    reason: str = ""
    at: float | None = None  # confirmed: when the stage physically happened (t: when decided)


class StageTracker:
    """Feed one TickObservation per tick; read events, `stage`, `label`, `failure`."""

    def __init__(
        self,
        limits: StageLimits | None = None,
        kinematics: RobotKinematics | None = None,
        start: Stage = Stage.PICK,
    ):
        """`start` later than Pick: the task is taken over mid-way (a handback), the
        bottle already in the hand; what the wrist feels then is the payload."""
        self.lim = limits or StageLimits()
        self.kin = kinematics or RobotKinematics()
        self.start = start
        self.stage: Stage | None = None
        self.confirmed: dict[str, float] = {}
        self.failure: StageEvent | None = None
        self.events: list[StageEvent] = []
        self._f = LowPass(self.lim.filter_tau_s, TICK_S)
        self._tq = LowPass(self.lim.filter_tau_s, TICK_S)
        self._grasp = Hold(self.lim.grasp_hold_s)
        self._contact = Hold(self.lim.press_contact_s)
        self._quiet = Hold(self.lim.quiet_s)
        self._excess = Hold(self.lim.excess_s)
        self._tracking = Hold(self.lim.tracking_s)
        self._still = Hold(self.lim.stall_s)
        self._last_cmd: np.ndarray | None = None
        self._grasp_aperture = 0.0
        self._load_w = np.zeros(3)
        self._reset_stage_state()

    # ------------------------------------------------------------------ public
    @property
    def done(self) -> bool:
        return self.failure is not None or Stage.PLACE.value in self.confirmed

    @property
    def label(self) -> int:
        """Frame label: 0 pick, 1 press, 2 place (the stage being attempted), 3 done."""
        if Stage.PLACE.value in self.confirmed:
            return DONE_INDEX
        return STAGE_INDEX[self.stage or Stage.PICK]

    def update(self, obs: TickObservation) -> list[StageEvent]:
        out: list[StageEvent] = []
        if self.done:
            return out
        first = self.stage is None
        sig = self._signals(obs)
        if first:
            if self.start != Stage.PICK:  # the grasp and payload as they are now
                self._load_w = sig.f_world.copy()
                self._grasp_aperture = sig.aperture
            out.append(self._start(self.start, obs.t))
        fail = self._limits(obs, sig)
        if fail is None:
            step = {Stage.PICK: self._pick, Stage.PRESS: self._press, Stage.PLACE: self._place}
            result = step[self.stage](obs, sig)
            if isinstance(result, StageEvent):
                out.append(result)
                if result.kind == "confirmed":
                    nxt = _next(self.stage)
                    if nxt is not None:
                        out.append(self._start(nxt, obs.t))
            elif isinstance(result, str):
                fail = result
        if fail is None and obs.t - self._stage_t0 > self.lim.deadline_s[self.stage.value]:
            fail = (
                f"{self.stage.value} not done within {self.lim.deadline_s[self.stage.value]:.0f} s"
            )
        if fail is not None:
            out.append(self._fail(obs.t, fail, sig))
        self.events.extend(out)
        return out

    # ------------------------------------------------------------------ signals
    def _signals(self, obs: TickObservation) -> Signals:
        lim = self.lim
        q = np.asarray(obs.position, dtype=float)
        cmd = obs.command if obs.command is not None else self._last_cmd
        cmd = np.asarray(cmd if cmd is not None else q, dtype=float)
        new_cmd = self._last_cmd is None or bool(np.any(np.abs(cmd - self._last_cmd) > 1e-4))
        self._last_cmd = cmd
        tool, rot = self.kin.update(q)
        f = self._f(obs.force)
        aperture = float(q[FINGERS].sum())
        cmd_aperture = float(cmd[FINGERS].sum())
        squeeze = float(-np.mean(obs.effort[FINGERS]))
        on_object = (
            squeeze > lim.squeeze_n
            and aperture > lim.empty_aperture_m
            and cmd_aperture < aperture - 0.005
        )
        return Signals(
            q=q,
            cmd=cmd,
            new_cmd=new_cmd,
            tool=tool,
            rot=rot,
            f=f,
            tq=self._tq(obs.torque),
            f_world=rot @ f,
            aperture=aperture,
            cmd_aperture=cmd_aperture,
            squeeze=squeeze,
            held=self._grasp(on_object, obs.t),
            empty_closed=aperture < lim.empty_aperture_m and cmd_aperture < lim.empty_aperture_m,
            opening=cmd_aperture > aperture + 0.005,
        )

    def _limits(self, obs: TickObservation, sig: Signals) -> str | None:
        lim = self.lim
        fmag = float(np.linalg.norm(sig.f))
        tmag = float(np.linalg.norm(sig.tq))
        if self._excess(fmag > lim.excess_force_n or tmag > lim.excess_torque_nm, obs.t):
            return f"excess wrench: {fmag:.0f} N, {tmag:.1f} N m"
        err = float(np.max(np.abs(sig.cmd[ARM] - sig.q[ARM])))
        if self._tracking(err > lim.tracking_rad, obs.t):
            return f"tracking error {err:.2f} rad for {lim.tracking_s:.1f} s (arm blocked?)"
        moving = float(np.max(np.abs(obs.velocity))) > 0.02 or bool(sig.new_cmd)
        if self._still(not moving, obs.t):
            return f"no progress: robot still for {lim.stall_s:.0f} s"
        return None

    # ------------------------------------------------------------------ stages
    def _pick(self, obs: TickObservation, sig: Signals) -> StageEvent | str | None:
        lim = self.lim
        if sig.empty_closed and not self._closed_empty:
            self._closed_empty = True
            self._misses += 1
            if self._misses >= lim.max_misses:
                return f"grasp closed on nothing {self._misses} times"
        elif not sig.empty_closed:
            self._closed_empty = False
        if not sig.held:
            self._grasp_z = None
            return None
        if self._grasp_z is None:
            self._grasp_z = float(sig.tool[2])
            self._grasp_fw = sig.f_world.copy()
        lift = float(sig.tool[2]) - self._grasp_z
        if lift < lim.lift_m:
            return None
        self._load_w = sig.f_world.copy()
        self._grasp_aperture = sig.aperture
        return self._confirm(
            obs.t,
            aperture_mm=sig.aperture * 1e3,
            squeeze_n=sig.squeeze,
            lift_mm=lift * 1e3,
            load_n=float(np.linalg.norm(self._load_w - self._grasp_fw)),
            misses=self._misses,
        )

    def _press(self, obs: TickObservation, sig: Signals) -> StageEvent | str | None:
        lim = self.lim
        lost = self._grasp_lost(sig)
        if lost:
            return f"{lost} during press"
        residual = sig.f - sig.rot.T @ self._load_w
        rmag = float(np.linalg.norm(residual))
        ty, tz = float(sig.tq[1]), float(sig.tq[2])
        touching = (
            rmag > lim.press_force_n
            or abs(ty) > lim.press_torque_nm
            or abs(tz) > (lim.press_torque_nm)
        )
        if self._contact_t is not None or touching:
            twist = abs(ty) + abs(tz)
            if twist > self._peak_twist:
                self._peak_twist, self._upright_t = twist, None
            elif self._upright_t is None and twist < lim.upright_fraction * self._peak_twist:
                self._upright_t = obs.t
        if touching:
            self._peak_f = max(self._peak_f, rmag)
            self._peak_fx = max(self._peak_fx, abs(float(sig.f[0])))
            self._peak_ty = max(self._peak_ty, abs(ty))
            self._peak_tz = max(self._peak_tz, abs(tz))
        if self._contact(touching, obs.t) and self._contact_t is None:
            self._contact_t = obs.t
            self._contact_z = float(sig.tool[2])
        if self._contact_t is None:
            return None
        self._travel = max(self._travel, self._contact_z - float(sig.tool[2]))
        frac = lim.settle_fraction
        quiet = (
            rmag < max(lim.quiet_force_n, frac * self._peak_f)
            and abs(ty) < max(lim.quiet_torque_nm, frac * self._peak_ty)
            and abs(tz) < max(lim.quiet_torque_nm, frac * self._peak_tz)
            and sig.held
        )
        if not self._quiet(quiet, obs.t) or self._travel < lim.press_travel_m:
            return None
        return self._confirm(
            obs.t,
            self._upright_t,
            contact_s=round(obs.t - self._contact_t, 3),
            travel_mm=self._travel * 1e3,
            peak_residual_n=self._peak_f,
            peak_fx_n=self._peak_fx,
            peak_ty_nm=self._peak_ty,
            peak_tz_nm=self._peak_tz,
            aperture_mm=sig.aperture * 1e3,
        )

    def _place(self, obs: TickObservation, sig: Signals) -> StageEvent | str | None:
        lim = self.lim
        if self._release_at is None:
            residual = sig.f - sig.rot.T @ self._load_w
            rmag = float(np.linalg.norm(residual))
            self._peak_f = max(self._peak_f, rmag)
            if rmag > lim.transfer_force_n:
                self._transfer = True
            released = sig.opening or sig.aperture > self._grasp_aperture + lim.release_m
            if released:
                self._release_at = sig.tool.copy()
                return None
            if sig.aperture < lim.empty_aperture_m:
                return "grasp lost (fingers closed on nothing) before placing"
            return None
        if self._released_t is None and sig.aperture > self._grasp_aperture + lim.released_m:
            self._released_t = obs.t
        away = float(np.linalg.norm(sig.tool - self._release_at))
        fmag = float(np.linalg.norm(sig.f))
        opened = sig.aperture > self._grasp_aperture + lim.release_m
        if not opened or away < lim.away_m or fmag > lim.empty_force_n:
            return None
        return self._confirm(
            obs.t,
            self._released_t,
            load_transfer=self._transfer,
            peak_transfer_n=self._peak_f,
            away_mm=away * 1e3,
            residual_n=fmag,
        )

    # ------------------------------------------------------------------ helpers
    def _grasp_lost(self, sig: Signals) -> str | None:
        if sig.aperture < self.lim.empty_aperture_m:
            return "grasp lost (fingers closed on nothing)"
        if sig.opening or sig.aperture > self._grasp_aperture + self.lim.release_m:
            return "grasp released"
        return None

    def _start(self, stage: Stage, t: float) -> StageEvent:
        self.stage = stage
        self._stage_t0 = t
        self._reset_stage_state()
        return StageEvent("started", stage, t)

    def _confirm(self, t: float, at: float | None = None, **evidence) -> StageEvent:
        """Decided at t; the stage happened at `at` (default t), which `confirmed` keeps."""
        assert self.stage is not None
        at = t if at is None else at
        self.confirmed[self.stage.value] = at
        ev = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in evidence.items()}
        ev["stage_s"] = round(t - self._stage_t0, 3)
        ev["decided_after_s"] = round(t - at, 3)
        return StageEvent("confirmed", self.stage, t, ev, at=at)

    def _fail(self, t: float, reason: str, sig: Signals) -> StageEvent:
        assert self.stage is not None
        ev = {
            "aperture_mm": round(float(sig.aperture) * 1e3, 2),
            "squeeze_n": round(float(sig.squeeze), 2),
            "force_n": round(float(np.linalg.norm(sig.f)), 2),
            "torque_nm": round(float(np.linalg.norm(sig.tq)), 3),
            "tool_z_m": round(float(sig.tool[2]), 4),
            "stage_s": round(t - self._stage_t0, 3),
        }
        self.failure = StageEvent("failed", self.stage, t, ev, reason)
        return self.failure

    def _reset_stage_state(self) -> None:
        self._stage_t0 = getattr(self, "_stage_t0", 0.0)
        self._grasp_z: float | None = None
        self._grasp_fw = np.zeros(3)
        self._closed_empty = False
        self._misses = 0
        self._contact_t: float | None = None
        self._contact_z = 0.0
        self._travel = 0.0  # how far the tool went down since the contact began
        self._peak_f = self._peak_fx = self._peak_ty = self._peak_tz = 0.0
        self._release_at: np.ndarray | None = None
        self._released_t: float | None = None
        self._peak_twist = 0.0
        self._upright_t: float | None = None
        self._transfer = False
        self._contact.since = self._quiet.since = None


def _next(stage: Stage) -> Stage | None:
    i = STAGES.index(stage)
    return STAGES[i + 1] if i + 1 < len(STAGES) else None
