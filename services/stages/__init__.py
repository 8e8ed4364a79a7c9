"""Online Pick / Press / Place detectors from robot-observable signals.

Shared by the supervisor (live, to escalate) and the dataset converter (offline, to
label frames), so a label in the training data means what the supervisor means.
"""

from services.stages.detectors import (
    STAGE_INDEX,
    StageEvent,
    StageLimits,
    StageTracker,
    TickObservation,
)
from services.stages.signals import RobotKinematics

__all__ = [
    "STAGE_INDEX",
    "RobotKinematics",
    "StageEvent",
    "StageLimits",
    "StageTracker",
    "TickObservation",
]
