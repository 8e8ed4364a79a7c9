"""Stock lerobot-train, with the ACT backbone's input turned channels-last on a CPU.

oneDNN's convolutions run faster on NHWC activations: ResNet18's forward and backward
over a `small` batch, one thread, 1.17x (`benchmarks.bench_layout --backward`). Only the
input turns (a forward pre-hook; the layout then carries through the network): the
weights, their gradients and the optimizer's state stay NCHW, so lerobot saves, loads and
resumes checkpoints exactly as it does without this. Run as
`python -m trainer.lerobot_train_cl ARGS` with lerobot-train's own arguments.
"""

from __future__ import annotations

import lerobot.scripts.lerobot_train as lerobot_train
import torch

_make_policy = lerobot_train.make_policy


def _channels_last_input(_module, args: tuple) -> tuple:
    image, *rest = args
    return (image.contiguous(memory_format=torch.channels_last), *rest)


def make_policy(*args, **kwargs):
    """lerobot's make_policy, whose ACT backbone on a CPU then reads NHWC images."""
    policy = _make_policy(*args, **kwargs)
    backbone = getattr(getattr(policy, "model", None), "backbone", None)
    if backbone is not None and str(policy.config.device) == "cpu":
        backbone.register_forward_pre_hook(_channels_last_input)
    return policy


lerobot_train.make_policy = make_policy

if __name__ == "__main__":
    lerobot_train.main()
