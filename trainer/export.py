"""A trained checkpoint -> a folder that ships in the repository (models/ftact, models/act).

A lerobot `pretrained_model` folder as it is, except that the policy's floating-point
weights are stored as bfloat16: half the size (about 35 MB for the small preset), and
lerobot loads it unchanged, since `load_state_dict` casts every tensor to the model's
float32 parameters. The normalizer statistics keep their float32 (they are a few KB, and
a rounded mean shifts every input). The run's training record (pnr_train.json, with the
checkpoint's step and the scenes it was trained on, which `trainer eval` checks its
seeds against) and its loss curve go along, so the folder is self-describing; so does
the chain's curve (trainer/chain.py), the parent's and this run's loss on total steps.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

WEIGHTS = "model.safetensors"
RECORD = "pnr_train.json"


def export_checkpoint(checkpoint: Path, out: Path, replace: bool = False) -> dict:
    """Write `checkpoint` to `out`; returns what was written (sizes, step, dtype)."""
    import torch
    from safetensors.torch import load_file, save_file

    from trainer.chain import CHAIN_PNG, chain_rows, plot_chain, write_chain
    from trainer.report import record_folder, training_record

    if not (checkpoint / "config.json").is_file() or not (checkpoint / WEIGHTS).is_file():
        raise ValueError(f"{checkpoint} is not a lerobot pretrained_model folder")
    if out.exists() and not replace:
        raise ValueError(f"{out} exists; pass replace=True (--replace) to overwrite it")
    record = training_record(str(checkpoint))
    if not record:
        raise ValueError(f"{checkpoint} has no training record (pnr_train.json) beside it")

    run = record_folder(checkpoint)  # not None: the record was found there
    chain = chain_rows(run, record)  # read before `out` is replaced: it may be the parent

    tmp = partial_copy(checkpoint, run, out)
    weights = load_file(checkpoint / WEIGHTS)
    stored = {
        k: (v.to(torch.bfloat16) if v.is_floating_point() else v).contiguous()
        for k, v in weights.items()
    }
    save_file(stored, tmp / WEIGHTS, metadata={"format": "pt", "exported_dtype": "bfloat16"})
    record = {**record, "exported_from": str(checkpoint), "weights_dtype": "bfloat16"}
    (tmp / RECORD).write_text(json.dumps(record, indent=2))
    if chain:  # its plot names the variant from the record written just above
        write_chain(chain, tmp)
        plot_chain([tmp], tmp / CHAIN_PNG)
    swap_in(tmp, out)
    return {
        "out": str(out),
        "step": record.get("step"),
        "parameters": sum(v.numel() for v in weights.values()),
        "source_mb": round((checkpoint / WEIGHTS).stat().st_size / 1e6, 1),
        "stored_mb": round((out / WEIGHTS).stat().st_size / 1e6, 1),
    }


def partial_copy(checkpoint: Path, run: Path, out: Path) -> Path:
    """A fresh OUT.partial holding every file of `checkpoint` but its weights, and the
    run's loss curve; the caller writes the weights and the record, then `swap_in`."""
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for f in checkpoint.iterdir():
        if f.is_file() and f.name != WEIGHTS:
            shutil.copy2(f, tmp / f.name)
    for name in ("loss.csv", "loss.png"):
        if (run / name).is_file():
            shutil.copy2(run / name, tmp / name)
    return tmp


def swap_in(tmp: Path, out: Path) -> None:
    """Replace `out` with the finished `tmp` (a crash before this leaves `out` as it was)."""
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
