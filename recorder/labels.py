"""Per-frame stage labels: the supervisor's detectors, and sim truth where recorded.

Labels are 0 pick, 1 press, 2 place (the stage being attempted) and 3 done; -1
means no truth in the file. Agreement is the share of frames where both agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from recorder.align import Aligned, Episode
from services.robot_model import RobotModel
from services.stages import RobotKinematics, StageTracker, TickObservation
from services.stages.detectors import STAGES
from sim_robot.judge import StageJudge


@dataclass
class EpisodeLabels:
    detected: np.ndarray  # int64 per frame
    truth: np.ndarray  # int64 per frame, -1 without truth
    detected_times: dict[str, float | None] = field(default_factory=dict)  # s from frame 0
    truth_times: dict[str, float | None] = field(default_factory=dict)
    detector_failure: str | None = None
    truth_failure: str | None = None

    @property
    def agreement(self) -> float | None:
        if np.all(self.truth < 0):
            return None
        return float(np.mean(self.detected == self.truth))

    def summary(self) -> dict:
        return {
            "detected": self.detected_times,
            "truth": self.truth_times,
            "detector_failure": self.detector_failure,
            "truth_failure": self.truth_failure,
            "agreement": None if self.agreement is None else round(self.agreement, 4),
        }


def observations(ep: Episode, al: Aligned) -> list[TickObservation]:
    """The robot-observable view the supervisor has at each tick."""
    t0 = int(al.ticks[0])
    out = []
    prev_cmd = None
    for k in range(len(al)):
        js = ep.joints.values[al.joints[k]]
        w = ep.wrench.values[al.wrench[k]]
        t = (int(al.ticks[k]) - t0) / 1e9
        # At tick k the robot is still executing tick k-1's command.
        out.append(TickObservation.from_messages(t, js, w, prev_cmd))
        prev_cmd = ep.commands.values[al.action[k]]
    return out


def label_episode(
    ep: Episode, al: Aligned, obs: list[TickObservation] | None = None
) -> EpisodeLabels:
    obs = obs if obs is not None else observations(ep, al)
    # the detectors' kinematics from the robot the episode was recorded on, as the
    # supervisor builds them from the robot it asks; older files: the cached copy
    kin = RobotKinematics(RobotModel(ep.description)) if ep.description else None
    tracker = StageTracker(kinematics=kin)
    for o in obs:
        tracker.update(o)
    t_frames = (al.ticks - al.ticks[0]) / 1e9
    # A stage's frames end at its moment, which the tracker knows only a little later.
    detected = np.zeros(len(al), dtype=np.int64)
    for st in STAGES:
        if st.value in tracker.confirmed:
            detected += (t_frames >= tracker.confirmed[st.value]).astype(np.int64)
    labels = EpisodeLabels(
        detected=detected,
        truth=np.full(len(al), -1, dtype=np.int64),
        detected_times={st.value: tracker.confirmed.get(st.value) for st in STAGES},
        detector_failure=tracker.failure.reason if tracker.failure else None,
    )
    if len(ep.truth.stamps):
        judge = StageJudge()
        for msg in ep.truth.values:
            judge.update(msg)
        t_judge0 = (int(ep.truth.stamps[0]) - int(al.ticks[0])) / 1e9
        times = {
            name: (None if t is None else round(t + t_judge0, 3))
            for name, t in judge.result.stages.items()
        }
        labels.truth_times = times
        labels.truth_failure = judge.result.failure
        reached = np.zeros(len(al), dtype=np.int64)
        for st in STAGES:
            t = times[st.value]
            if t is not None:
                reached += (t_frames >= t).astype(np.int64)
        labels.truth = reached
    return labels
