"""Checkpoints of one run -> one policy whose weights are their mean.

Closed-loop success moves from checkpoint to checkpoint while the training loss only
falls: link 3 of the chain finished 22% of its from-Press trials at 5,300 steps and 56%
at 5,500 (docs/RESULTS.md). Averaging the weights of a run's last few checkpoints
(stochastic weight averaging, Izmailov et al. 2018) gives one policy from a stretch of
the run instead of one point of it, without retraining. The checkpoints must come from
the same run: the same architecture and the same normalizer statistics (its processors
are copied, not averaged), which the function checks.
"""

from __future__ import annotations

import json
from pathlib import Path

from trainer.chain import chain_rows, write_chain
from trainer.export import RECORD, WEIGHTS, partial_copy, swap_in

# files that must be identical across the checkpoints: the policy's shape and the
# dataset statistics its processors normalize with
SAME = ("config.json", "policy_preprocessor.json", "policy_postprocessor.json")


def average_checkpoints(checkpoints: list[Path], out: Path, replace: bool = False) -> dict:
    """Write the mean of `checkpoints`' weights to `out`, with the newest one's other
    files and its training record plus what was averaged; returns a summary."""
    import torch
    from safetensors.torch import load_file, save_file

    from trainer.report import record_folder, training_record

    if len(checkpoints) < 2:
        raise ValueError("averaging needs at least two checkpoints")
    if len({c.resolve() for c in checkpoints}) != len(checkpoints):
        raise ValueError("a checkpoint is named twice")
    for c in checkpoints:
        if not (c / "config.json").is_file() or not (c / WEIGHTS).is_file():
            raise ValueError(f"{c} is not a lerobot pretrained_model folder")
    if out.exists() and not replace:
        raise ValueError(f"{out} exists; pass replace=True (--replace) to overwrite it")
    if any(out.resolve() == c.resolve() for c in checkpoints):
        raise ValueError(f"{out} is one of the checkpoints")
    runs = {record_folder(c) for c in checkpoints}
    if None in runs or len(runs) != 1:
        raise ValueError("the checkpoints must be of one run (one pnr_train.json above them)")
    records = [training_record(str(c)) for c in checkpoints]
    steps = [int(r.get("step") or 0) for r in records]
    if len(set(steps)) != len(steps):
        raise ValueError(f"two checkpoints are at the same step: {steps}")
    order = sorted(range(len(checkpoints)), key=steps.__getitem__)
    newest = checkpoints[order[-1]]
    for c in checkpoints:
        for name in SAME + tuple(p.name for p in newest.glob("policy_*processor*.safetensors")):
            if not (c / name).is_file() or (c / name).read_bytes() != (newest / name).read_bytes():
                raise ValueError(f"{c / name} differs from {newest / name}: not the same run")

    total: dict[str, torch.Tensor] = {}
    keys: set[str] | None = None
    for c in checkpoints:
        weights = load_file(c / WEIGHTS)
        if keys is not None and set(weights) != keys:
            raise ValueError(f"{c / WEIGHTS} holds other tensors than {checkpoints[0] / WEIGHTS}")
        keys = set(weights)
        if c == newest:
            last = weights  # its dtypes, and its counters and indices as they are
        for k, v in weights.items():
            if not v.is_floating_point():
                continue
            if k in total and v.shape != total[k].shape:
                raise ValueError(f"{k}: shape {tuple(v.shape)} in {c}, not as in the others")
            total[k] = total[k] + v.to(torch.float64) if k in total else v.to(torch.float64)
    mean = {k: (v / len(checkpoints)).to(last[k].dtype).contiguous() for k, v in total.items()}
    kept = {k: v for k, v in last.items() if not v.is_floating_point()}

    run = next(iter(runs))
    tmp = partial_copy(newest, run, out)
    save_file({**mean, **kept}, tmp / WEIGHTS, metadata={"format": "pt"})
    record = {
        **records[order[-1]],
        "averaged": {
            "steps": [steps[i] for i in order],
            "checkpoints": [str(checkpoints[i]) for i in order],
        },
    }
    (tmp / RECORD).write_text(json.dumps(record, indent=2))
    # the loss over every link up to the newest checkpoint, as an export writes it: a run
    # started from this mean finds its parents' curve here (the parent an export named
    # may since have been replaced: models/ftact, 2026-12-24)
    chain = chain_rows(run, record)
    if chain:
        write_chain(chain, tmp)
    swap_in(tmp, out)
    return {"out": str(out), "steps": record["averaged"]["steps"], "tensors": len(mean)}
