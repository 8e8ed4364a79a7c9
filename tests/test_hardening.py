"""Issue 19's smaller items: files never overwritten, queues capped by bytes, actions
only from the control owner, a torn journal line, every stale record interrupted."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

import schemas as s
from recorder.align import Stream, owned_commands
from recorder.convert import ConvertOptions, convert
from recorder.dataset_format import EPISODES_FILE
from recorder.mcap_io import EpisodeWriter
from schemas.rest import RecoveryRecord
from services.supervisor.store import RecoveryStore
from tests import synthetic_episode as syn


def test_an_episode_file_is_never_overwritten(tmp_path, router, monkeypatch):
    import time

    from recorder.record import Recorder
    from recorder.settings import RecorderSettings
    from services.fabric import ZenohSettings

    # both episodes in the same second of the file names, however loaded the machine is
    real = time.strftime

    def one_second(fmt: str, *args) -> str:
        return "20261217-120000" if fmt == "%Y%m%d-%H%M%S" else real(fmt, *args)

    monkeypatch.setattr(time, "strftime", one_second)
    path = tmp_path / "a.mcap"
    EpisodeWriter(path).finish()
    with pytest.raises(FileExistsError):
        EpisodeWriter(path)
    rec = Recorder(RecorderSettings(out=tmp_path / "eps", zenoh=ZenohSettings(connect=[router])))
    try:
        rec.open_episode("same", {})
        rec.open_episode("same", {})  # same label, same second: supersedes, a second file
        rec.close_episode("done")
        files = sorted(p.name for p in (tmp_path / "eps").glob("*.mcap"))
        assert len(files) == 2 and files[0].endswith("same-1.mcap") != files[1].endswith(
            "same-1.mcap"
        )
    finally:
        rec.close()


def test_the_recorder_queue_is_capped_by_bytes(tmp_path, router):
    from recorder.record import Recorder
    from recorder.settings import RecorderSettings
    from services.fabric import ZenohSettings

    cap = 1024 * 1024
    rec = Recorder(
        RecorderSettings(out=tmp_path, zenoh=ZenohSettings(connect=[router]), queue_max_bytes=cap)
    )
    try:
        frame = b"\xff" * (300 * 1024)  # a camera frame; the writer thread is not running

        def sample():
            return SimpleNamespace(
                kind=__import__("zenoh").SampleKind.PUT,
                key_expr="robot/ghost-01/camera/head",
                payload=SimpleNamespace(to_bytes=lambda: frame),
                attachment=None,
                source_info=None,
            )

        for _ in range(10):
            rec._on_sample(sample())
        assert len(rec.queue) == 3 and rec.queued_bytes <= cap  # 10 would be 3 MB
        assert rec.dropped == 7
    finally:
        rec.close()


def _cmd(t: int, sender: str) -> s.JointCommand:
    return s.JointCommand(stamp_ns=t, position=[0.0] * 10, source="teleop", sender=sender)


def _status(t: int, owner: str | None) -> s.RobotStatus:
    return s.RobotStatus(stamp_ns=t, robot_id="ghost-01", mode="idle", clock="lockstep",
                         owner=owner)  # fmt: skip


def test_only_the_owners_commands_become_actions():
    statuses = [_status(0, None), _status(100, "teleop-ghost-01"), _status(300, "policy")]
    cmds = [
        _cmd(90, "teleop-ghost-01"),  # right after the claim, before its status
        _cmd(150, "teleop-ghost-01"),
        _cmd(160, "intruder"),  # allowed on the key, never the owner
        _cmd(290, "policy"),  # the pre-empt's first command
        _cmd(350, "teleop-ghost-01"),  # after the pre-empt: the robot rejected it
        _cmd(360, "policy"),
    ]

    def stream(msgs):
        return Stream(np.array([m.stamp_ns for m in msgs], dtype=np.int64), msgs)

    kept = owned_commands(stream(cmds), stream(statuses))
    assert [(c.stamp_ns, c.sender) for c in kept.values] == [
        (90, "teleop-ghost-01"),
        (150, "teleop-ghost-01"),
        (290, "policy"),
        (360, "policy"),
    ]
    assert list(kept.stamps) == [90, 150, 290, 360]
    assert owned_commands(stream(cmds), stream([])).values == cmds  # no status: can't tell


def test_a_torn_last_journal_line_does_not_block_a_resume(tmp_path):
    a = syn.write_episode(tmp_path / "a.mcap", 1.0, seed=1)
    b = syn.write_episode(tmp_path / "b.mcap", 1.0, seed=2)
    opts = ConvertOptions(out=tmp_path / "ds", image_size=(32, 32), progress=False)
    convert([a], opts)
    journal = tmp_path / "ds" / EPISODES_FILE
    with open(journal, "a") as f:
        f.write('{"sha256": "ab')  # killed while writing the record of a next episode
    report = convert([a, b], opts)
    assert [r.status for r in report.results] == ["already", "converted"]
    lines = [json.loads(x) for x in journal.read_text().splitlines() if x.startswith('{"')
             and x.endswith("}")]  # fmt: skip
    assert len(lines) == 2
    journal.write_text('{"torn\n' + journal.read_text())  # not the last line: refused
    with pytest.raises(ValueError, match="line 1 is not JSON"):
        convert([a, b], opts)


def test_a_restart_interrupts_every_stale_record_however_old(tmp_path):
    store = RecoveryStore(tmp_path / "sup.sqlite")

    def record(id: str, state: str, created_ns: int) -> RecoveryRecord:
        return RecoveryRecord(id=id, robot_id="ghost-01", case="fallen_bottle", state=state,
                              created_ns=created_ns, updated_ns=created_ns)  # fmt: skip

    store.save(record("old", "running", 1))
    for i in range(150):  # newer, finished records: more than one page of list()
        store.save(record(f"r{i}", "succeeded", 10 + i))
    assert store.mark_interrupted() == ["old"]
    assert store.get("old").state == "interrupted"
    assert store.active_for("ghost-01") is None
    store.close()
