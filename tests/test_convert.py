"""MCAP -> LeRobotDataset: exact zero-order hold, determinism, bad inputs, append, resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from recorder import checkpoint
from recorder.convert import ConvertOptions, convert
from recorder.dataset_format import EPISODES_FILE, source_file, source_path
from tests import synthetic_episode as syn
from tests.conftest import ROOT

SMALL = (32, 32)


def _load(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/pnr", root=root)


def _gray(img) -> int:
    """Nearest synthetic gray level of a decoded video frame (CHW float in [0, 1])."""
    mean = float(img.float().mean()) * 255
    return int(syn.LEVELS[np.argmin(np.abs(syn.LEVELS - mean))])


def _opts(out: Path, **kw) -> ConvertOptions:
    return ConvertOptions(out=out, image_size=SMALL, progress=False, **kw)


def _parquet(root: Path):
    files = sorted((root / "data").rglob("*.parquet"))
    return [pq.read_table(f) for f in files]


def test_every_frame_is_the_zero_order_hold_sample(tmp_path):
    src = syn.write_episode(tmp_path / "ep.mcap", seconds=2.0, late_wrench_ms=1.0)
    report = convert([src], _opts(tmp_path / "ds"))
    assert [r.status for r in report.results] == ["converted"]
    ds = _load(tmp_path / "ds")
    ticks = syn.stamps(50, 2.0)
    wrench = np.sort(np.append(syn.stamps(40, 2.0), syn.T0 + 200 * syn.MS + syn.MS))
    grip, head = syn.stamps(30, 2.0), syn.stamps(10, 2.0)
    assert len(ds) == len(ticks)
    for k, tick in enumerate(ticks):
        item = ds[k]
        state = item["observation.state"].numpy()
        np.testing.assert_array_equal(state[:10], np.float32(syn.joint_value(int(tick))))
        f, tq = syn.wrench_value(int(wrench[syn.expected_index(wrench, tick)]))
        np.testing.assert_array_equal(state[10:], np.float32(f + tq))
        np.testing.assert_array_equal(
            item["action"].numpy(), np.float32(syn.command_value(int(tick)))
        )
        assert _gray(item["observation.images.gripper"]) == syn.level_of(
            syn.expected_index(grip, tick)
        ), k
        assert _gray(item["observation.images.head"]) == syn.level_of(
            syn.expected_index(head, tick)
        ), k
    # The sample stamped 1 ms after tick 10 is not visible at tick 10, only at tick 11.
    late = syn.wrench_value(int(syn.T0 + 201 * syn.MS))
    on_time = syn.wrench_value(int(syn.T0 + 200 * syn.MS))
    np.testing.assert_array_equal(
        ds[10]["observation.state"].numpy()[10:], np.float32(sum(on_time, []))
    )
    np.testing.assert_array_equal(
        ds[11]["observation.state"].numpy()[10:], np.float32(sum(late, []))
    )


def test_converting_twice_gives_identical_data(tmp_path):
    srcs = [syn.write_episode(tmp_path / f"ep{i}.mcap", 1.0, seed=i) for i in range(2)]
    convert(srcs, _opts(tmp_path / "a"))
    convert(srcs, _opts(tmp_path / "b"))
    a, b = _parquet(tmp_path / "a"), _parquet(tmp_path / "b")
    assert len(a) == len(b) >= 1
    for ta, tb in zip(a, b, strict=True):
        assert ta.num_rows > 0 and ta.equals(tb)


def test_bad_inputs_are_reported_and_the_rest_convert(tmp_path):
    good = syn.write_episode(tmp_path / "good.mcap", 1.0)
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(os.urandom(4096))
    no_head = syn.write_episode(tmp_path / "nohead.mcap", 1.0, without=("head",))
    gappy = syn.write_episode(tmp_path / "gap.mcap", 2.0, gap_s=("wrench", 0.5, 1.0))
    report = convert([truncated, garbage, good, no_head, gappy], _opts(tmp_path / "ds"))
    status = {r.path.name: (r.status, r.reason) for r in report.results}
    assert status["good.mcap"][0] == "converted"
    assert status["truncated.mcap"][0] == "skipped" and "repair" in status["truncated.mcap"][1]
    assert status["garbage.mcap"][0] == "skipped"
    assert status["nohead.mcap"] == ("skipped", "no camera head messages")
    assert status["gap.mcap"][0] == "skipped" and "wrench missing for" in status["gap.mcap"][1]
    assert _load(tmp_path / "ds").num_episodes == 1


def test_append_recomputes_stats_and_never_duplicates(tmp_path):
    a = syn.write_episode(tmp_path / "a.mcap", 1.0, seed=1)
    b = syn.write_episode(tmp_path / "b.mcap", 1.5, seed=2)
    convert([a], _opts(tmp_path / "ds"))
    first = json.loads((tmp_path / "ds/meta/stats.json").read_text())
    report = convert([a, b], _opts(tmp_path / "ds"))
    assert [r.status for r in report.results] == ["already", "converted"]
    ds = _load(tmp_path / "ds")
    assert ds.num_episodes == 2 and len(ds) == 50 + 75
    stats = json.loads((tmp_path / "ds/meta/stats.json").read_text())
    assert stats["observation.state"]["count"] != first["observation.state"]["count"]
    assert stats["observation.state"]["max"][0] > first["observation.state"]["max"][0]
    with pytest.raises(ValueError, match="layout"):
        convert([b], ConvertOptions(out=tmp_path / "ds", layout="act", image_size=SMALL))


def _cli_convert(srcs: list[Path], out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "recorder",
            "convert",
            *map(str, srcs),
            "--out",
            str(out),
            "--image-size",
            "96x128",
            "--no-progress",
            *extra,
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_episodes(out: Path, n: int, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        path = out / EPISODES_FILE
        if path.is_file() and len(path.read_text().splitlines()) >= n:
            return
        time.sleep(0.05)
    raise TimeoutError(f"no {n} episodes in {out}")


@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "sigkill"])
def test_an_interrupted_conversion_resumes_without_duplicates(tmp_path, how):
    srcs = [syn.write_episode(tmp_path / f"ep{i}.mcap", 8.0, seed=i) for i in range(3)]
    out = tmp_path / "ds"
    proc = _cli_convert(srcs, out)
    _wait_for_episodes(out, 1)
    proc.send_signal(how)
    rc = proc.wait(60)
    assert rc == (130 if how == signal.SIGINT else -signal.SIGKILL), proc.stderr.read()
    done_before = len((out / EPISODES_FILE).read_text().splitlines()) if out.exists() else 0
    assert done_before < 3, "the conversion finished before it was interrupted"
    proc = _cli_convert(srcs, out)
    assert proc.wait(180) == 0, proc.stderr.read()
    if how == signal.SIGKILL:  # parquet left without a footer: moved aside, sources reconverted
        assert list(tmp_path.glob("ds.broken-*"))
    records = [json.loads(x) for x in (out / EPISODES_FILE).read_text().splitlines()]
    assert sorted(r["sha256"] for r in records) == sorted({r["sha256"] for r in records})
    assert len(records) == 3
    ds = _load(out)
    assert ds.num_episodes == 3 and len(ds) == 3 * 400
    ds[len(ds) - 1]  # the last frame's video decodes


def test_a_killed_conversion_resumes_from_its_last_checkpoint(tmp_path):
    srcs = [syn.write_episode(tmp_path / f"ep{i}.mcap", 8.0, seed=i) for i in range(5)]
    out = tmp_path / "ds"
    proc = _cli_convert(srcs, out, "--checkpoint-every", "2")
    _wait_for_episodes(out, 3)  # the first checkpoint (2 episodes) is behind it
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(60) == -signal.SIGKILL
    records = (out / EPISODES_FILE).read_text().splitlines()
    assert len(records) < 5, "the conversion finished before it was killed"
    kept = checkpoint.episodes(out)
    assert kept is not None and 2 <= kept < len(records)
    listed = json.loads((out / checkpoint.MANIFEST).read_text())["files"]
    first = {out / rel: (out / rel).stat().st_mtime_ns for rel in listed}
    assert any(f.suffix == ".mp4" for f in first) and any(f.suffix == ".parquet" for f in first)

    proc = _cli_convert(srcs, out, "--checkpoint-every", "2")
    assert proc.wait(180) == 0, proc.stderr.read()
    err = proc.stderr.read()
    assert "rolled back to its checkpoint" in err and not list(tmp_path.glob("ds.broken-*"))
    after = (out / EPISODES_FILE).read_text().splitlines()
    assert after[:kept] == records[:kept]  # the checkpoint's episodes were not converted again
    assert all(f.stat().st_mtime_ns == m for f, m in first.items())
    shas = [json.loads(x)["sha256"] for x in after]
    assert len(shas) == 5 and len(set(shas)) == 5
    ds = _load(out)
    assert ds.num_episodes == 5 and len(ds) == 5 * 400
    assert [int(ds[i * 400]["episode_index"]) for i in range(5)] == list(range(5))
    ds[len(ds) - 1]  # the last frame's video decodes
    assert len(list((out / "data").rglob("*.parquet"))) >= 3  # one set of files per checkpoint
    from recorder.relayout import relayout

    act = _load(relayout(out, tmp_path / "act", "act"))  # which reads every file
    assert act.num_episodes == 5 and act[len(act) - 1]["observation.state"].shape == (10,)


def test_a_roll_back_restores_the_checkpoint_and_refuses_a_changed_one(tmp_path):
    root = tmp_path / "ds"
    files = {
        "data/chunk-000/file-000.parquet": "a",
        "meta/info.json": "{1}",
        "meta/stats.json": "{}",
        "videos/c/chunk-000/file-000.mp4": "v",
    }
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    checkpoint.save(root, 7)
    (root / "data/chunk-000/file-001.parquet").write_text("torn")
    (root / "meta/info.json").write_text("{2}")
    (root / "meta/tasks.parquet").write_text("new")
    assert checkpoint.roll_back(root) == 7
    assert not (root / "data/chunk-000/file-001.parquet").exists()
    assert not (root / "meta/tasks.parquet").exists()
    assert (root / "meta/info.json").read_text() == "{1}"
    (root / "videos/c/chunk-000/file-000.mp4").write_text("changed")
    assert checkpoint.roll_back(root) is None


def test_episode_sources_are_recorded_relative_to_the_repository(tmp_path):
    inside = ROOT / "data" / "episodes" / "ep.mcap"  # need not exist
    assert source_path(inside) == "data/episodes/ep.mcap"  # valid in any clone
    assert source_file("data/episodes/ep.mcap") == inside
    outside = tmp_path / "ep.mcap"
    assert source_path(outside) == str(outside.resolve())  # elsewhere: absolute
    assert source_file(str(outside.resolve())) == outside.resolve()


def test_the_labels_use_the_robot_description_recorded_with_the_episode(tmp_path, monkeypatch):
    """The converter builds the detectors' kinematics from the description the recorder
    attached (the robot the episode was recorded on), the cached copy only for files
    without one; a description whose hash does not match skips the file, with the reason."""
    import recorder.labels as labels
    import schemas as s
    from services.robot_model import cached_description

    desc = cached_description()
    built: list[str | None] = []
    real = labels.RobotModel
    monkeypatch.setattr(labels, "RobotModel",
                        lambda d: built.append(d.sha256) or real(d))  # fmt: skip
    with_desc = syn.write_episode(tmp_path / "with.mcap", 1.0, description=s.encode(desc))
    older = syn.write_episode(tmp_path / "older.mcap", 1.0, seed=1)
    tampered = desc.model_copy(update={"finger_open": desc.finger_open + 0.01})  # same hash
    bad = syn.write_episode(tmp_path / "bad.mcap", 1.0, seed=2, description=s.encode(tampered))
    report = convert([with_desc, older, bad], _opts(tmp_path / "ds"))
    status = {r.path.name: (r.status, r.reason) for r in report.results}
    assert status["with.mcap"][0] == status["older.mcap"][0] == "converted", status
    assert status["bad.mcap"][0] == "skipped" and "sha256" in status["bad.mcap"][1], status
    assert built == [desc.sha256]  # only the file that carries one; the older used the cache


def _rows(path: Path) -> dict:
    return pq.read_table(path).to_pydict()


@pytest.mark.parametrize("target", ["act", "ftact_env"])
def test_relayout_gives_what_converting_the_recordings_gives(tmp_path, target):
    """The act (or ftact_env) dataset derived from an ftact one holds exactly the frames,
    statistics, features and records a conversion of the same MCAPs in that layout
    holds, and later conversions append to it."""
    from recorder.relayout import relayout

    srcs = [syn.write_episode(tmp_path / f"ep{i}.mcap", 1.0 + i / 2, seed=i) for i in range(3)]
    convert(srcs[:2], _opts(tmp_path / "ft"))
    convert(srcs[:2], _opts(tmp_path / "direct", layout=target))
    derived = relayout(tmp_path / "ft", tmp_path / "derived", target)
    for a, b in zip(_parquet(tmp_path / "direct"), _parquet(derived), strict=True):
        assert a.schema.equals(b.schema) and a.equals(b)
    ep_a = _rows(next((tmp_path / "direct/meta/episodes").rglob("*.parquet")))
    ep_b = _rows(next((derived / "meta/episodes").rglob("*.parquet")))
    assert sorted(ep_a) == sorted(ep_b)
    for col in (c for c in ep_a if c.startswith("stats/observation.")):
        np.testing.assert_allclose(np.array(ep_b[col]), np.array(ep_a[col]), rtol=1e-6, err_msg=col)
    stats_a, stats_b = (
        json.loads((d / "meta/stats.json").read_text()) for d in (tmp_path / "direct", derived)
    )
    assert sorted(stats_a) == sorted(stats_b)
    for key in stats_a:
        for stat in stats_a[key]:
            np.testing.assert_allclose(stats_b[key][stat], stats_a[key][stat], rtol=1e-6)
    info_a, info_b = (
        json.loads((d / "meta/info.json").read_text()) for d in (tmp_path / "direct", derived)
    )
    assert (
        info_a["features"] == info_b["features"]
        and info_a["total_frames"] == info_b["total_frames"]
    )
    assert (derived / EPISODES_FILE).read_text() == (
        tmp_path / "direct" / EPISODES_FILE
    ).read_text()
    assert json.loads((derived / "meta/pnr_dataset.json").read_text())["layout"] == target
    report = convert(srcs, _opts(derived, layout=target))  # the flywheel appends like this
    assert [r.status for r in report.results] == ["already", "already", "converted"]
    ds = _load(derived)
    assert ds.num_episodes == 3 and tuple(ds[0]["observation.state"].shape) == (10,)
    ds[len(ds) - 1]  # the appended episode's video decodes


def test_relayout_refuses_what_it_cannot_derive(tmp_path):
    from recorder.relayout import relayout

    src = syn.write_episode(tmp_path / "ep.mcap", 1.0)
    convert([src], _opts(tmp_path / "act", layout="act"))
    convert([src], _opts(tmp_path / "ft"))
    with pytest.raises(ValueError, match="relayout reads ftact"):
        relayout(tmp_path / "act", tmp_path / "x", "ftact_env")
    with pytest.raises(ValueError, match="exists"):
        relayout(tmp_path / "ft", tmp_path / "act", "act")
    with pytest.raises(ValueError, match="target layout"):
        relayout(tmp_path / "ft", tmp_path / "y", "ftact")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
