"""Policy server: chunk blending and checks; a real checkpoint driving the sim robot."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

import schemas as s
from schemas import keys
from services.fabric import TypedSubscriber, query
from services.policy_server.chunks import ActionSchedule, check_chunk
from services.robot_model import RobotModel
from sim_robot.model.robot import HOME
from tests.conftest import queued, spawn, stop

RID = "ghost-01"


LIMITS = (RobotModel.cached().lower, RobotModel.cached().upper)


def test_overlapping_chunks_blend_instead_of_jumping():
    sched = ActionSchedule(coeff=0.01)
    sched.add(0, np.zeros((10, 10)))
    assert np.allclose(sched.action(3), 0.0)
    sched.add(5, np.ones((10, 10)))
    mixed = sched.action(7)  # covered by both: between the two, nearer the older
    assert np.all((mixed > 0.4) & (mixed < 0.5))
    assert np.allclose(sched.action(12), 1.0)  # only the new chunk left
    assert sched.action(15) is None
    assert not sched.chunks  # ended chunks are dropped


def test_invalid_chunks_are_named():
    ok = np.tile(HOME, (5, 1))
    assert check_chunk(ok, HOME, 0.6, 0.05, *LIMITS) is None
    nan = ok.copy()
    nan[2, 3] = np.nan
    assert "non-finite" in check_chunk(nan, HOME, 0.6, 0.05, *LIMITS)
    far = ok.copy()
    far[:, 1] = 2.5  # arm_1 limit is 2.9: inside limits, but a jump from HOME
    assert "jumps" in check_chunk(far, HOME, 0.6, 0.05, *LIMITS)
    out = ok.copy()
    out[4, 0] = 0.9  # rail limit 0.5
    assert "outside" in check_chunk(out, HOME, 0.6, 0.05, *LIMITS)
    assert "shape" in check_chunk(ok[:, :9], HOME, 0.6, 0.05, *LIMITS)


@pytest.fixture
def stack(router):
    robot = spawn(
        "-m",
        "sim_robot",
        "--connect",
        router,
        "--clock",
        "lockstep",
        "--scenario",
        "1",
        ready="ready",
        timeout=90,
    )
    server = spawn("-m", "services.policy_server", "--connect", router, ready="ready", timeout=90)
    yield robot, server
    stop(server)
    stop(robot)


def _run(session, **kw) -> s.PolicyRunReply:
    req = s.PolicyRunRequest(robot_id=RID, **kw)
    return query(session, keys.policy_run(RID), req, s.PolicyRunReply, timeout=90.0)


def test_a_checkpoint_answers_every_lockstep_tick(session, stack, checkpoint):
    joints = TypedSubscriber(
        session, keys.joints(RID), s.JointState, handler="queue", capacity=100_000
    )
    cmds = TypedSubscriber(
        session, keys.cmd_joints(RID), s.JointCommand, handler="queue", capacity=100_000
    )
    status = TypedSubscriber(session, keys.policy_status(RID), s.PolicyStatus, handler="latest")
    missing = checkpoint.parent / "nonexistent"  # under the roots, but no checkpoint there
    bad = _run(session, action="start", checkpoint=str(missing), lockstep=True)
    assert not bad.ok and "no checkpoint folder" in bad.reason
    claim = s.ControlRequest(action="claim", client_id=keys.policy_client_id(RID), source="policy")
    assert query(session, keys.control(RID), claim, s.ControlReply, timeout=5.0).ok
    reply = _run(session, action="start", checkpoint=str(checkpoint), lockstep=True)
    assert reply.ok and reply.state == s.PolicyState.RUNNING, reply.reason
    time.sleep(6.0)
    assert _run(session, action="stop").state == s.PolicyState.STOPPED
    time.sleep(0.5)
    ticks = {m.tick for m in queued(joints)}
    answered = queued(cmds)
    assert len(answered) > 50
    assert all(c.sender == keys.policy_client_id(RID) and c.source == "policy" for c in answered)
    assert all(c.tick in ticks for c in answered)
    answered_ticks = sorted(c.tick for c in answered)
    assert answered_ticks == list(range(answered_ticks[0], answered_ticks[-1] + 1))
    got = status.recv(timeout=3.0)
    assert got is not None
    st = got[0]
    assert st.state == s.PolicyState.STOPPED
    assert st.chunks >= len(answered) // 10 and st.invalid_outputs == 0
    assert st.latency_p50_ms is not None and st.checkpoint == str(checkpoint.resolve())


def test_a_stopped_runner_ignores_a_late_status_publish(session, checkpoint):
    """The server's status loop may still hold a runner that a START just replaced."""
    from services.policy_server.checkpoint import LoadedPolicy
    from services.policy_server.runner import RobotRunner
    from services.policy_server.settings import PolicyServerSettings

    runner = RobotRunner(session, RID, LoadedPolicy(checkpoint, "cpu"), PolicyServerSettings())
    runner.stop()
    runner.publish_status()  # raised "Undeclared publisher" and killed the server
    runner.stop()  # a second stop is harmless too


def test_checkpoints_load_from_the_roots_only_and_are_known_by_content(
    router, session, checkpoint, tmp_path, monkeypatch
):
    import json
    import os
    import shutil

    served = tmp_path / "served"
    shutil.copytree(checkpoint, served / "ftact")
    outside = tmp_path / "elsewhere"
    shutil.copytree(checkpoint, outside)
    crafted = served / "crafted"
    shutil.copytree(checkpoint, crafted)
    pipe = json.loads((crafted / "policy_preprocessor.json").read_text())
    pipe["steps"][0] = {"class": "builtins.open", "config": {"file": "/etc/passwd"}}
    (crafted / "policy_preprocessor.json").write_text(json.dumps(pipe))
    monkeypatch.setenv("PNR_POLICY_CHECKPOINT_ROOTS", json.dumps([str(served)]))
    server = spawn("-m", "services.policy_server", "--connect", router, ready="ready", timeout=90)
    try:
        far = _run(session, action="start", checkpoint=str(outside))
        assert not far.ok and "outside the checkpoint roots" in far.reason
        bad = _run(session, action="start", checkpoint=str(crafted))
        assert not bad.ok and "not a registered lerobot step ('builtins.open')" in bad.reason
        first = _run(session, action="start", checkpoint=str(served / "ftact"))
        assert first.ok and len(first.checkpoint_sha256) == 64
        again = _run(session, action="start", checkpoint=str(served / "ftact"))
        assert again.checkpoint_sha256 == first.checkpoint_sha256  # cached: the same files
        # the documented rollout: the new model moved onto the served folder
        new = served / "ftact-new"
        shutil.copytree(checkpoint, new)
        cfg = json.loads((new / "config.json").read_text())
        cfg["temporal_ensemble_coeff"] = None  # any change at all makes it another model
        (new / "config.json").write_text(json.dumps(cfg, indent=1))
        os.replace(served / "ftact", served / "ftact-old")
        os.replace(new, served / "ftact")
        rolled = _run(session, action="start", checkpoint=str(served / "ftact"))
        assert rolled.ok and rolled.checkpoint_sha256 != first.checkpoint_sha256
        _run(session, action="stop")
    finally:
        stop(server)


def test_the_loaded_policy_acts_as_stock_lerobot_does(checkpoint):
    """The server loads the model in the channels-last layout (faster convolutions on a
    CPU); its chunk for an observation is stock lerobot's for the same tensors."""
    import torch
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    from services.policy_server.checkpoint import LoadedPolicy

    pol = LoadedPolicy(checkpoint, "cpu")
    conv = next(m.weight for m in pol.policy.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.is_contiguous(memory_format=torch.channels_last)
    stock = ACTPolicy.from_pretrained(checkpoint).eval()
    pre, post = make_pre_post_processors(stock.config, pretrained_path=str(checkpoint))
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs = _random_observation(rng, pol.cameras)
        chunk, _ = pol.infer(obs)
        batch = {k: (v.contiguous() if hasattr(v, "contiguous") else v)
                 for k, v in pol.batch(obs).items()}  # fmt: skip
        with torch.inference_mode():
            want = post(stock.predict_action_chunk(pre(batch)))[0].numpy()
        np.testing.assert_allclose(chunk, want, rtol=0, atol=1e-5 * max(1.0, np.abs(want).max()))


def test_the_mean_wrench_ablation_feeds_the_training_mean_and_nothing_else(checkpoint):
    """wrench_input=mean (trainer eval --wrench mean): whatever the robot feels, FTACT reads
    its data's mean wrench, which the normalizer turns into zeros; joints and images pass."""
    import pytest
    import torch

    from services.policy_server.checkpoint import CheckpointError, LoadedPolicy
    from services.policy_server.settings import PolicyServerSettings

    live, ablated = LoadedPolicy(checkpoint, "cpu"), LoadedPolicy(checkpoint, "cpu", "mean")
    rng = np.random.default_rng(1)
    a, b = _random_observation(rng, live.cameras), _random_observation(rng, live.cameras)
    b.joints, b.images = a.joints, a.images  # the same but for the wrench
    x, y = live.pre(live.batch(a)), ablated.pre(ablated.batch(a))
    assert not torch.allclose(x["observation.state"][..., 10:], y["observation.state"][..., 10:])
    torch.testing.assert_close(x["observation.state"][..., :10], y["observation.state"][..., :10])
    torch.testing.assert_close(
        y["observation.state"][..., 10:], torch.zeros_like(y["observation.state"][..., 10:]),
        atol=1e-5, rtol=0,
    )  # fmt: skip
    np.testing.assert_array_equal(ablated.infer(a)[0], ablated.infer(b)[0])  # wrench ignored
    assert not np.array_equal(live.infer(a)[0], live.infer(b)[0])
    ablated.layout = "act"  # an ACT policy reads no wrench: nothing to replace, refused
    with pytest.raises(CheckpointError, match="reads no wrench"):
        ablated._mean_wrench()
    assert PolicyServerSettings(wrench_input="mean").wrench_input == "mean"
    with pytest.raises(ValueError):
        PolicyServerSettings(wrench_input="zero")


def _random_observation(rng, cameras):
    """Noise images (as JPEG, as the robot sends them) and random joints and wrench."""
    import cv2

    from services.policy_server.checkpoint import Observation

    images = {
        cam: cv2.imencode(".jpg", rng.integers(0, 256, (480, 640, 3), np.uint8))[1].tobytes()
        for cam in cameras
    }
    return Observation(tick=0, joints=rng.normal(0, 0.3, 10).tolist(),
                       force=rng.normal(0, 5, 3).tolist(), torque=rng.normal(0, 1, 3).tolist(),
                       images=images)  # fmt: skip


def test_gc_freeze_leaves_old_objects_out_and_the_watch_counts_long_pauses():
    import gc

    from services.policy_server import gc_pauses

    kept = [[i] for i in range(10_000)]  # long-lived objects, as after the imports
    gc_pauses.freeze()
    try:
        assert gc.get_freeze_count() >= len(kept)
        watch = gc_pauses.PauseWatch(threshold_ms=0.0)
        gc.collect()
        watch.close()
        assert watch.long_pauses == 1 and watch.longest_ms > 0
        gc.collect()  # after close: not counted
        assert watch.long_pauses == 1
    finally:
        gc.unfreeze()


def test_the_inference_thread_and_its_torch_workers_run_nicer():
    """Realtime inference yields the CPU to the control thread and the robot: the nice
    value is per thread on Linux, and torch's workers started from it inherit it."""
    import os
    import threading

    import torch

    from services.policy_server.runner import lower_thread_priority

    before = set(os.listdir("/proc/self/task"))
    seen: dict[str, int] = {}

    def infer():
        lower_thread_priority(5)
        seen["self"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        torch.set_num_threads(2)
        x = torch.randn(1, 8, 64, 64)
        for _ in range(3):  # an intra-op parallel region starts this thread's workers
            torch.nn.functional.conv2d(x, torch.randn(8, 8, 3, 3)).sum()
        for tid in set(os.listdir("/proc/self/task")) - before:
            if int(tid) != threading.get_native_id():
                seen[tid] = os.getpriority(os.PRIO_PROCESS, int(tid))

    main = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    t = threading.Thread(target=infer)
    t.start()
    t.join()
    assert seen.pop("self") == min(19, main + 5)
    assert seen and all(v == min(19, main + 5) for v in seen.values()), seen
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == main  # only that thread


def test_the_control_path_can_run_sched_fifo_in_its_own_thread_only():
    """control_rt_priority: the calling thread goes to SCHED_FIFO where the process may
    (CAP_SYS_NICE; root here), the others keep SCHED_OTHER; refused, it stays as it was."""
    import os
    import threading

    from services.policy_server.runner import realtime_thread

    seen: dict[str, object] = {}

    def control():
        seen["ok"] = realtime_thread(7)
        seen["policy"] = os.sched_getscheduler(0)
        seen["priority"] = os.sched_getparam(0).sched_priority

    t = threading.Thread(target=control)
    t.start()
    t.join()
    if seen["ok"]:
        assert (seen["policy"], seen["priority"]) == (os.SCHED_FIFO, 7)
    else:  # not permitted here: nothing changed
        assert seen["policy"] == os.SCHED_OTHER
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # this thread, and so the process
    assert realtime_thread(0) is False


def test_an_exported_checkpoint_ships_at_half_size_and_serves_the_same_chunks(checkpoint, tmp_path):
    """`trainer export` (what models/ holds): bf16 weights at about half the bytes, the
    processors and training record unchanged, loaded by the server as it is; its chunks
    are the float32 checkpoint's to bf16 rounding. The demo finds it when runs/ has none."""
    from safetensors import safe_open

    from deploy.demo import find_checkpoint
    from services.policy_server.checkpoint import LoadedPolicy
    from trainer.export import export_checkpoint
    from trainer.report import training_record

    out = tmp_path / "models" / "ftact"
    done = export_checkpoint(checkpoint, out)
    assert done["stored_mb"] < 0.6 * done["source_mb"]
    with safe_open(out / "model.safetensors", "pt") as f:
        dtypes = {str(f.get_tensor(k).dtype) for k in f.keys()}
    assert "torch.bfloat16" in dtypes and "torch.float32" not in dtypes
    for name in ("config.json", "policy_preprocessor.json", "policy_postprocessor.json"):
        assert (out / name).read_bytes() == (checkpoint / name).read_bytes()
    rec = training_record(str(out))
    assert rec["step"] == training_record(str(checkpoint))["step"] > 0
    assert rec["scenarios"] == training_record(str(checkpoint))["scenarios"]
    assert rec["weights_dtype"] == "bfloat16" and (out / "loss.csv").is_file()

    full, shipped = LoadedPolicy(checkpoint, "cpu"), LoadedPolicy(out, "cpu")
    rng = np.random.default_rng(1)
    for _ in range(3):
        obs = _random_observation(rng, full.cameras)
        want, got = full.infer(obs)[0], shipped.infer(obs)[0]
        assert not np.array_equal(got, want)  # the bf16 weights are in use
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-3 * max(1.0, np.abs(want).max()))

    with pytest.raises(ValueError, match="exists"):
        export_checkpoint(checkpoint, out)
    record = json.loads((out / "pnr_train.json").read_text())
    assert find_checkpoint(tmp_path / "no_runs", shipped=out) == (out, record)
    assert find_checkpoint(tmp_path / "no_runs", shipped=tmp_path / "none") is None
