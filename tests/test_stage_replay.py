"""Stage detectors on recorded scripted episodes, replayed over Zenoh with `recorder play`.

Episodes are recorded here (lockstep sim, no cameras): two good ones and one of each
failed demonstration (`--mistake miss|drop|shallow`). Each is replayed on its
original keys; a subscriber runs the supervisor's StageTracker on the stream as it
arrives (latest wrench and command at each JointState) and the sim judge on the
replayed SimTruth. Good episodes: every stage's moment within 200 ms of the judge's.
Failed ones: no stage confirmed that the judge did not see happen.
"""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh

import schemas as s
from recorder.collect import collect
from schemas import keys
from services.stages import StageTracker, TickObservation
from sim_robot.judge import StageJudge
from tests.conftest import ROOT

RID = "ghost-01"
CASES = {  # name: (scenario seed, mistake)
    "good-1000": (1000, None),
    "good-1002": (1002, None),
    "miss": (1001, "miss"),
    "drop": (1001, "drop"),
    "shallow": (1001, "shallow"),
}


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("replay")
    out = {}
    for name, (seed, mistake) in CASES.items():
        res = collect(1, "trained", root / name, seed=seed, cameras=False, mistake=mistake)
        assert res[0].file, res
        out[name] = Path(res[0].file)
    return out


def replay(path: Path, router: str, session) -> tuple[StageTracker, dict, float]:
    """Play the file; track stages live. Returns the tracker, judge stage times, judge offset."""
    tracker, judge = StageTracker(), StageJudge()
    latest: dict[str, object] = {}
    first: dict[str, int] = {}
    lock = threading.Lock()

    def on_sample(smp: zenoh.Sample) -> None:
        key = str(smp.key_expr)
        topic = keys.topic_for_key(key, RID)
        if topic is None or topic.model not in (s.JointState, s.Wrench, s.JointCommand, s.SimTruth):
            return
        att = smp.attachment
        msg = s.from_wire(topic.model, smp.payload.to_bytes(), att.to_bytes() if att else None)
        with lock:  # one callback at a time, in arrival order
            if isinstance(msg, s.SimTruth):
                first.setdefault("truth", msg.stamp_ns)
                judge.update(msg)
            elif isinstance(msg, s.JointState):
                first.setdefault("joints", msg.stamp_ns)
                w = latest.get("wrench")
                if w is not None:
                    t = (msg.stamp_ns - first["joints"]) / 1e9
                    tracker.update(TickObservation.from_messages(t, msg, w, latest.get("cmd")))
            elif isinstance(msg, s.Wrench):
                latest["wrench"] = msg
            else:
                latest["cmd"] = msg

    sub = session.declare_subscriber(f"robot/{RID}/**", on_sample)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "recorder", "play", str(path), "--connect", router,
             "--rate", "3"],
            cwd=ROOT, capture_output=True, text=True, timeout=180,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-2000:]
    finally:
        sub.undeclare()
    offset = (first["truth"] - first["joints"]) / 1e9
    times = {k: (None if v is None else v + offset) for k, v in judge.result.stages.items()}
    return tracker, times, offset


@pytest.mark.parametrize("name", ["good-1000", "good-1002"])
def test_each_stage_is_detected_within_200_ms_of_the_truth(episodes, router, session, name):
    tracker, truth, _ = replay(episodes[name], router, session)
    assert tracker.failure is None, tracker.failure
    for stage in ("pick", "press", "place"):
        assert truth[stage] is not None, truth
        err = tracker.confirmed[stage] - truth[stage]
        print(f"{name} {stage}: detected {tracker.confirmed[stage]:.2f} s, truth "
              f"{truth[stage]:.2f} s ({err * 1e3:+.0f} ms)")  # fmt: skip
        assert abs(err) <= 0.2 + 1e-6, (stage, err)


@pytest.mark.parametrize("name", ["miss", "drop", "shallow"])
def test_failed_demonstrations_complete_no_stage_the_truth_did_not(episodes, router, session, name):
    tracker, truth, _ = replay(episodes[name], router, session)
    print(f"{name}: detected {tracker.confirmed}, failure "
          f"{tracker.failure.reason if tracker.failure else None}; truth {truth}")  # fmt: skip
    reached = [st for st, t in truth.items() if t is not None]
    assert set(tracker.confirmed) <= set(reached), (tracker.confirmed, truth)
    assert "place" not in reached  # each mistake really failed the task
