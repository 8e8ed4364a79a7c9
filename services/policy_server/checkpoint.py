"""A lerobot ACT checkpoint (FTACT or ACT, any preset) and the observations it needs.

A checkpoint is data from elsewhere: before lerobot reads it, its processor pipelines
may name only steps lerobot registered (lerobot would otherwise import whatever class
the JSON names), and it is known by the sha256 of its files, so a rollout that moves
a new model onto the same folder is loaded, not served from the cache.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from schemas import DEFAULT_TASK
from services.observation import decode_image, state_vector


class CheckpointError(Exception):
    pass


@dataclass
class Observation:
    """The latest sample of each stream at one tick (zero-order hold)."""

    tick: int
    joints: list[float]
    force: list[float]
    torque: list[float]
    images: dict[str, bytes]  # camera -> JPEG


PIPELINES = ("policy_preprocessor.json", "policy_postprocessor.json")


def stamp(path: Path) -> tuple:
    """What changes when any file of the checkpoint does (size, mtime, inode): cheap."""
    return tuple(
        (f.name, st.st_size, st.st_mtime_ns, st.st_ino)
        for f in sorted(path.iterdir())
        if f.is_file() and (st := f.stat())
    )


def content_sha256(path: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(path.iterdir()):
        if f.is_file():
            h.update(f.name.encode() + b"\0")
            with f.open("rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
    return h.hexdigest()


def warm_imports() -> None:
    """Import lerobot's ACT policy and processors now: 20 s on a slow 2-core machine, 1.5 s
    for the load itself, so a server that is up answers its first start within the
    supervisor's start timeout instead of spending it on imports."""
    from lerobot.policies.act.modeling_act import ACTPolicy  # noqa: F401
    from lerobot.policies.act.processor_act import make_act_pre_post_processors  # noqa: F401
    from lerobot.policies.factory import make_pre_post_processors  # noqa: F401


def check_pipelines(path: Path) -> None:
    """Every processor step named by its lerobot registry name, none by a class path."""
    from lerobot.policies.act.processor_act import make_act_pre_post_processors  # noqa: F401
    from lerobot.processor.pipeline import ProcessorStepRegistry

    known = set(ProcessorStepRegistry._registry)
    for name in PIPELINES:
        f = path / name
        if not f.is_file():
            raise CheckpointError(f"{path}: {name} missing")
        try:
            steps = json.loads(f.read_text())["steps"]
        except (ValueError, KeyError, TypeError) as err:
            raise CheckpointError(f"{path}: {name} is not a processor pipeline ({err})") from None
        for i, step in enumerate(steps if isinstance(steps, list) else [None]):
            reg = step.get("registry_name") if isinstance(step, dict) else None
            if not isinstance(step, dict) or "class" in step or reg not in known:
                raise CheckpointError(
                    f"{path}: {name} step {i} is not a registered lerobot step "
                    f"({reg or (step or {}).get('class')!r}); refused before loading"
                )


class LoadedPolicy:
    """Checkpoint + its lerobot processors; `infer` returns an unnormalized chunk (n, 10)."""

    def __init__(self, path: Path, device: str | None = None, wrench_input: str = "live"):
        import torch
        from lerobot.policies.act.modeling_act import ACTPolicy
        from lerobot.policies.factory import make_pre_post_processors

        path = Path(path)
        if not (path / "config.json").is_file():
            raise CheckpointError(f"no lerobot checkpoint at {path} (config.json missing)")
        check_pipelines(path)
        self.path = path
        self.stamp = stamp(path)
        self.sha256 = content_sha256(path)
        device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        try:
            self.policy = ACTPolicy.from_pretrained(path)
            self.policy.config.device = device
            self.policy.to(device)
            if device == "cpu":  # oneDNN's convolutions run 1.2x faster in this layout, with
                # bit-identical outputs (tests/test_policy_server.py); CUDA as lerobot loads it
                self.policy.to(memory_format=torch.channels_last)
            self.policy.eval()
            self.pre, self.post = make_pre_post_processors(
                self.policy.config,
                pretrained_path=str(path),
                preprocessor_overrides={"device_processor": {"device": device}},
            )
        except Exception as err:  # noqa: BLE001 - a broken or foreign checkpoint
            raise CheckpointError(f"cannot load {path}: {type(err).__name__}: {err}") from None
        self.torch = torch
        feats = self.policy.config.input_features
        state = feats.get("observation.state")
        if state is None:
            raise CheckpointError(f"{path}: the policy reads no observation.state")
        if "observation.environment_state" in feats:
            self.layout = "ftact_env"
        elif state.shape[0] == 16:
            self.layout = "ftact"
        elif state.shape[0] == 10:
            self.layout = "act"
        else:
            raise CheckpointError(f"{path}: observation.state of size {state.shape[0]} unknown")
        self.cameras = {
            key.removeprefix("observation.images."): tuple(f.shape[1:])
            for key, f in feats.items()
            if key.startswith("observation.images.")
        }
        self.mean_wrench = self._mean_wrench() if wrench_input == "mean" else None
        self.chunk_size = self.policy.config.chunk_size
        self.task = DEFAULT_TASK  # what the dataset was recorded with (ACT ignores it)
        self._decoded: dict[str, tuple[bytes, np.ndarray]] = {}

    def _mean_wrench(self) -> tuple[list[float], list[float]]:
        """(force, torque): the training data's mean wrench, from the normalizer's stats."""
        if self.layout == "act":
            raise CheckpointError(f"{self.path}: an ACT policy reads no wrench to replace")
        key = "observation.environment_state" if self.layout == "ftact_env" else "observation.state"
        for step in self.pre.steps:
            stats = getattr(step, "stats", None) or {}
            if key in stats and "mean" in stats[key]:
                mean = [float(v) for v in self.torch.as_tensor(stats[key]["mean"]).flatten()]
                w = mean[-6:]  # the wrench is the last 6 of either vector
                return w[:3], w[3:]
        raise CheckpointError(f"{self.path}: no mean of {key} in its preprocessor")

    def batch(self, obs: Observation) -> dict:
        """The observation dict lerobot's preprocessor expects (unbatched tensors)."""
        torch = self.torch
        force, torque = self.mean_wrench or (obs.force, obs.torque)
        state, env = state_vector(self.layout, obs.joints, force, torque)
        out = {"observation.state": torch.from_numpy(state), "task": self.task}
        if env is not None:
            out["observation.environment_state"] = torch.from_numpy(env)
        for cam, size in self.cameras.items():
            data = obs.images.get(cam)
            if data is None:
                raise CheckpointError(f"no {cam} image yet")
            cached = self._decoded.get(cam)
            if cached is None or cached[0] is not data:
                img = decode_image(data, size)  # HWC uint8 RGB, as in the dataset
                cached = (data, img)
                self._decoded[cam] = cached
            chw = torch.from_numpy(cached[1]).permute(2, 0, 1).float() / 255.0
            out[f"observation.images.{cam}"] = chw
        return out

    def infer(self, obs: Observation) -> tuple[np.ndarray, float]:
        """(chunk (n, 10), seconds) for one observation."""
        t = time.perf_counter()
        with self.torch.inference_mode():
            batch = self.pre(self.batch(obs))
            actions = self.policy.predict_action_chunk(batch)
            actions = self.post(actions)
        chunk = actions[0].detach().cpu().numpy().astype(float)
        return chunk, time.perf_counter() - t
