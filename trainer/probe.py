"""What a checkpoint relies on, measured offline on recorded episodes.

Closed-loop trials say whether a policy succeeds, not why it fails. Here each sampled
frame of a dataset is given to the checkpoint as recorded and then with one input
swapped for the same input at a random frame of another episode in the same stage
(sim truth's labels, else the detectors'): both images, or (FTACT) the six wrench
values. How much the error of the first actions of its chunk against the recorded
actions (mean L1 over joints: rad, and m for the rail and fingers) grows says how
much the policy uses that input in that stage; "hold" (repeat the current joints) is
the error of a policy that learned nothing. This is how the question "is vision
ambiguous where the paper says F/T helps?" gets a number per stage.

The force sweep (FTACT) asks what a wrench the stage never saw does: each frame again
with its force set to F newtons (along its own direction, or up when it has none), and
how far the chunk's first action then jumps from the robot's joints, the policy
server's chunk check (a jump over its limit is an invalid chunk). A policy that took
force as the cue for the press jumps toward the press when its pick meets the table.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

STAGE_NAMES = {0: "pick", 1: "press", 2: "place", 3: "done"}
IMAGES = "observation.images."
WRENCH = slice(10, 16)  # observation.state of the ftact layout: 10 joints + 6 wrench


def server_limit() -> float:
    """The policy server's chunk limit as it ships (PNR_POLICY_MAX_JUMP_RAD's default)."""
    from services.policy_server.settings import PolicyServerSettings

    return PolicyServerSettings.model_fields["max_jump_rad"].default


@dataclass
class ProbeRequest:
    checkpoint: Path
    dataset: Path
    episodes: int = 8  # the last N episodes of the dataset
    every: int = 25  # frames between samples
    horizon: int = 10  # actions of each chunk compared (0.2 s at 50 Hz)
    seed: int = 0
    repo_id: str = "local/pnr"
    forces: tuple[float, ...] = (0.0, 22.0, 45.0, 90.0, 150.0)  # newtons; () for none
    max_jump: float = field(default_factory=server_limit)  # rad


def with_force(state: np.ndarray, newtons: float) -> np.ndarray:
    """The ftact state with its force set to `newtons` along its own direction."""
    st = state.copy()
    f = st[10:13]
    norm = float(np.linalg.norm(f))
    direction = f / norm if norm > 1.0 else np.array([0.0, 0.0, 1.0], np.float32)
    st[10:13] = direction * newtons
    return st


def probe(req: ProbeRequest, progress=None) -> dict:
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from services.policy_server.checkpoint import LoadedPolicy
    from services.policy_server.chunks import first_action_jump

    policy = LoadedPolicy(req.checkpoint, "cpu")
    ds = LeRobotDataset(req.repo_id, root=req.dataset)
    cols = ds.hf_dataset.with_format("numpy")
    action = np.asarray(cols["action"], dtype=np.float32)
    state = np.asarray(cols["observation.state"], dtype=np.float32)
    stage = np.asarray(cols["stage_truth"]).reshape(-1)
    labels = "truth"
    if not (stage >= 0).any():  # recorded without sim truth (a real robot): the detectors'
        stage, labels = np.asarray(cols["stage"]).reshape(-1), "detected"
    episode = np.asarray(cols["episode_index"]).reshape(-1)
    if state.shape[1] != policy.policy.config.input_features["observation.state"].shape[0]:
        raise ValueError(f"{req.dataset} does not have this checkpoint's observation.state")
    uses_wrench = state.shape[1] == 16
    rng = np.random.default_rng(req.seed)
    chosen = sorted(set(episode.tolist()))[-req.episodes :]
    frames = [
        i
        for i in np.flatnonzero(np.isin(episode, chosen))[:: req.every]
        if i + req.horizon <= len(episode)
        and episode[i + req.horizon - 1] == episode[i]
        and stage[i] >= 0
    ]

    def predict(frame: dict, st: np.ndarray) -> np.ndarray:
        batch = {k: v for k, v in frame.items() if k.startswith(IMAGES)}
        batch["observation.state"] = torch.from_numpy(st)
        batch["task"] = policy.task
        with torch.inference_mode():
            out = policy.post(policy.policy.predict_action_chunk(policy.pre(batch)))
        return out[0, : req.horizon].numpy()

    rows: dict[str, list[list[float]]] = {}
    sweeps: dict[str, list[list[float]]] = {}
    for n, i in enumerate(frames):
        name = STAGE_NAMES.get(int(stage[i]), str(stage[i]))
        target = action[i : i + req.horizon]
        same_stage = np.flatnonzero((stage == stage[i]) & (episode != episode[i]))
        j = int(rng.choice(same_stage)) if len(same_stage) else i
        frame, other = ds[int(i)], ds[j]
        swapped = {**frame, **{k: v for k, v in other.items() if k.startswith(IMAGES)}}

        def err(pred: np.ndarray, target=target) -> float:
            return float(np.abs(pred - target).mean())

        errs = [
            err(predict(frame, state[i])),
            err(predict(swapped, state[i])),
            np.nan,
            err(np.repeat(state[i : i + 1, :10], req.horizon, axis=0)),
        ]
        if uses_wrench:
            st = state[i].copy()
            st[WRENCH] = state[j, WRENCH]
            errs[2] = err(predict(frame, st))
        if uses_wrench and req.forces:
            jumps = [
                first_action_jump(predict(frame, with_force(state[i], f)), state[i])
                for f in req.forces
            ]
            sweeps.setdefault(name, []).append([float(np.linalg.norm(state[i, 10:13]))] + jumps)
        rows.setdefault(name, []).append(errs)
        if progress:
            progress(n + 1, len(frames))
    stages = {}
    for name, errs in rows.items():
        e = np.asarray(errs)
        stages[name] = {
            "frames": len(e),
            "policy_l1": float(e[:, 0].mean()),
            "other_images_l1": float(e[:, 1].mean()),
            "other_wrench_l1": None if np.isnan(e[:, 2]).all() else float(e[:, 2].mean()),
            "hold_l1": float(e[:, 3].mean()),
        }
    force_sweep = {}
    for name, sw in sweeps.items():
        e = np.asarray(sw)
        force_sweep[name] = {
            "recorded_force_n_max": float(e[:, 0].max()),
            "forces_n": list(req.forces),
            "jump_rad_median": np.median(e[:, 1:], axis=0).tolist(),
            "over_limit": (e[:, 1:] > req.max_jump).mean(axis=0).tolist(),
        }
    return {
        "checkpoint": str(Path(req.checkpoint).resolve()),
        "dataset": str(Path(req.dataset).resolve()),
        "episodes": chosen,
        "horizon": req.horizon,
        "labels": labels,
        "stages": stages,
        "max_jump_rad": req.max_jump,
        "force_sweep": force_sweep,
    }


def probe_table(result: dict) -> str:
    lines = [
        f"| stage ({result['labels']}) | frames | policy L1 | other images | other wrench | hold |",
        "|---|---|---|---|---|---|",
    ]
    known = [n for n in STAGE_NAMES.values() if n in result["stages"]]
    for name in known + [n for n in result["stages"] if n not in known]:
        s = result["stages"][name]
        base = s["policy_l1"]
        wrench = s["other_wrench_l1"]
        lines.append(
            f"| {name} | {s['frames']} | {base:.4f} | {s['other_images_l1']:.4f} "
            f"({s['other_images_l1'] / base:.2f}x) | "
            f"{'-' if wrench is None else f'{wrench:.4f} ({wrench / base:.2f}x)'} | "
            f"{s['hold_l1']:.4f} |"
        )
    return "\n".join(lines)


def sweep_table(result: dict) -> str:
    """The force sweep per stage: median first-action jump, and the share over the limit."""
    sweep = result.get("force_sweep") or {}
    if not sweep:
        return ""
    forces = next(iter(sweep.values()))["forces_n"]
    lines = [
        "| stage | recorded force (max) | "
        + " | ".join(f"{f:g} N" for f in forces)
        + f" |  (median first-action jump, rad; share over {result['max_jump_rad']:g})",
        "|---" * (len(forces) + 2) + "|",
    ]
    known = [n for n in STAGE_NAMES.values() if n in sweep]
    for name in known + [n for n in sweep if n not in known]:
        s = sweep[name]
        cells = [
            f"{j:.2f} ({o:.0%})" for j, o in zip(s["jump_rad_median"], s["over_limit"], strict=True)
        ]
        lines.append(f"| {name} | {s['recorded_force_n_max']:.0f} N | " + " | ".join(cells) + " |")
    return "\n".join(lines)
