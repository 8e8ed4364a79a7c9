"""FTACT / ACT training = stock lerobot-train with a preset's configuration.

The variant is the dataset's layout (see recorder/convert.py): FTACT trains on an
`ftact` dataset (joints + wrench in observation.state), the ACT baseline on an `act`
dataset. lerobot runs as its own process (`python -m lerobot.scripts.lerobot_train`)
so its checkpoints, processors and resume logic are exactly upstream's; we read its
log lines for the loss curve (CSV + PNG, refreshed as training goes).
"""

from __future__ import annotations

import functools
import json
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from deploy import children
from recorder.dataset_format import DATASET_FILE, EPISODES_FILE
from trainer.presets import PRESETS, Preset
from trainer.seeds import dataset_scenarios, merge

VARIANT_LAYOUT = {"ftact": ("ftact", "ftact_env"), "act": ("act",)}
LOSS_LINE = re.compile(r"step:(\S+) .*?\bloss:([0-9.eE+-]+)")
STEP_TIME = re.compile(r"\bupdt_s:([0-9.eE+-]+) data_s:([0-9.eE+-]+)")  # means since last line
IMAGENET_FILE = "resnet18-f37072fd.pth"  # torchvision's ResNet18 IMAGENET1K_V1 weights


@dataclass
class TrainRequest:
    dataset: Path
    variant: str
    preset: str
    out: Path
    repo_id: str = "local/pnr"
    steps: int | None = None
    batch_size: int | None = None
    log_freq: int | None = None
    save_freq: int | None = None  # checkpoint interval; None: the preset's
    device: str | None = None  # default: cuda when present
    amp: str = "auto"  # auto: on for CUDA and for CPUs with AMX bf16 units; on; off
    imagenet: bool = False
    resume: bool = False
    seed: int = 1000
    init_from: Path | None = None  # a new run that starts from these weights (a warm start)
    augment: bool | None = None  # image augmentation; None: the preset's choice
    include_failed: bool = False  # learn from failed demonstrations too (kept, marked)


class TrainError(Exception):
    pass


def dataset_layout(root: Path) -> dict:
    info = root / DATASET_FILE
    if not info.is_file():
        raise TrainError(f"{root} is not a dataset written by `recorder convert` (no {info.name})")
    return json.loads(info.read_text())


def dataset_size(root: Path) -> dict:
    info = json.loads((root / "meta" / "info.json").read_text())
    return {"episodes": info["total_episodes"], "frames": info["total_frames"]}


def learnable_episodes(root: Path, include_failed: bool) -> tuple[list[int] | None, int]:
    """Episode indices to train on (None: all of them), and how many were left out.
    A demonstration recorded as a failure (a scripted mistake, an operator who gave up)
    is kept in the dataset for the detectors, but a policy should not imitate it."""
    path = root / EPISODES_FILE
    if include_failed or not path.is_file():
        return None, 0
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    keep = [r["episode_index"] for r in records if r.get("outcome") != "failure"]
    if len(keep) == len(records):
        return None, 0
    if not keep:
        raise TrainError(f"every episode of {root} is a failure: nothing to learn from")
    return keep, len(records) - len(keep)


# What the trainer asks torch, answered by a child process: this parent only supervises
# lerobot-train, and torch loaded beside OpenCV (services.observation, through the CLI)
# can crash the parent on its way out (SIGSEGV at exit; pytorch/pytorch#43834,
# opencv/opencv-python#381), which turned a clean SIGTERM's exit 130 into -11 in CI.
TORCH_FACTS = """
import json, pathlib, torch
print(json.dumps({
    "cuda": torch.cuda.is_available(),
    "amx": bool(torch.cpu._is_amx_tile_supported()),
    "hub": str(pathlib.Path(torch.hub.get_dir()) / "checkpoints"),
}))
"""


@functools.cache
def torch_facts() -> dict:
    """CUDA, AMX and the hub cache, as torch sees them (asked once, about 2-6 s)."""
    proc = subprocess.run(
        [sys.executable, "-c", TORCH_FACTS], capture_output=True, text=True, timeout=300
    )
    if proc.returncode != 0:
        raise TrainError(f"torch cannot be loaded here: {proc.stderr.strip()[-500:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def imagenet_weights_available() -> bool:
    return (Path(torch_facts()["hub"]) / IMAGENET_FILE).is_file()


def default_device() -> str:
    return "cuda" if torch_facts()["cuda"] else "cpu"


def use_amp(amp: str, device: str) -> bool:
    """Mixed precision (bf16/fp16 autocast through lerobot's Accelerator).

    auto: on CUDA, and on CPUs with AMX bf16 tiles, where bf16 autocast runs the small
    preset's training 1.45x faster (docs/BENCHMARKS.md); plain fp32 elsewhere."""
    if amp not in ("auto", "on", "off"):
        raise TrainError(f"amp must be auto, on or off, not {amp!r}")
    if amp != "auto":
        return amp == "on"
    if device.startswith("cuda"):
        return True
    return device == "cpu" and torch_facts()["amx"]


def augmented(req: TrainRequest, preset: Preset) -> bool:
    """Whether the run trains with lerobot's image augmentation (a resume keeps its own)."""
    if req.resume:
        cfg = json.loads(resume_config(req.out).read_text())
        return bool(cfg["dataset"]["image_transforms"]["enable"])
    return preset.augment if req.augment is None else req.augment


def resume_config(out: Path) -> Path:
    return out / "checkpoints" / "last" / "pretrained_model" / "train_config.json"


def episodes_arg(req: TrainRequest) -> list[str]:
    keep, _ = learnable_episodes(req.dataset, req.include_failed)
    return [] if keep is None else [f"--dataset.episodes=[{','.join(map(str, keep))}]"]


def lerobot_args(
    req: TrainRequest, preset: Preset, device: str, layout: str, amp: bool
) -> list[str]:
    if req.resume:
        cfg = resume_config(req.out)
        if not cfg.is_file():
            raise TrainError(f"nothing to resume: {cfg} does not exist")
        extra = [f"--steps={req.steps}"] if req.steps else []
        extra += [f"--save_freq={req.save_freq}"] if req.save_freq else []
        # the dataset given now: the same folder grown (interventions), or its copy
        return [
            "--resume=true",
            f"--config_path={cfg}",
            f"--dataset.root={req.dataset}",
            *episodes_arg(req),
            *extra,
        ]
    # a warm start takes the parent's policy configuration and weights (lerobot's
    # fine-tune: --policy.path), and the new dataset's normalisation statistics
    policy = [f"--policy.path={req.init_from}"] if req.init_from else ["--policy.type=act"]
    args = [
        f"--dataset.repo_id={req.repo_id}",
        f"--dataset.root={req.dataset}",
        *episodes_arg(req),
        *policy,
        f"--policy.device={device}",
        f"--policy.use_amp={'true' if amp else 'false'}",
        "--policy.push_to_hub=false",
        "--wandb.enable=false",
        f"--output_dir={req.out}",
        f"--job_name=pnr_{req.variant}_{preset.name}",
        f"--steps={req.steps or preset.steps}",
        f"--batch_size={req.batch_size or preset.batch_size}",
        f"--num_workers={preset.num_workers}",
        f"--save_freq={min(req.save_freq or preset.save_freq, req.steps or preset.steps)}",
        f"--log_freq={req.log_freq or preset.log_freq}",
        f"--seed={req.seed}",
    ]
    if augmented(req, preset):
        args.append("--dataset.image_transforms.enable=true")
    if req.init_from:
        return args  # the architecture, learning rates and normalisation are the parent's
    if req.imagenet:
        args.append("--policy.pretrained_backbone_weights=ResNet18_Weights.IMAGENET1K_V1")
    else:
        args.append("--policy.pretrained_backbone_weights=null")
    for key, value in preset.policy.items():
        args.append(f"--policy.{key}={value}")
    if layout == "ftact_env":  # lerobot ACT leaves ENV unnormalized unless told
        args.append(
            '--policy.normalization_mapping={"VISUAL": "MEAN_STD", "STATE": "MEAN_STD", '
            '"ENV": "MEAN_STD", "ACTION": "MEAN_STD"}'
        )
    return args


def chain_steps(record: dict) -> int:
    """A training record's steps in the whole chain: its own and its parents'."""
    return int(record.get("step") or 0) + int((record.get("init_from") or {}).get("step", 0))


def chain_train_s(record: dict) -> float:
    """A training record's training time in the whole chain: its own and its parents'."""
    own = float(record.get("train_s") or 0.0)
    return round(own + float((record.get("init_from") or {}).get("train_s", 0.0)), 1)


def parent_of(req: TrainRequest, preset: Preset, layout: str) -> dict | None:
    """What a warm-started run inherits, kept in its record: the parent's checkpoint, its
    steps and training time counted back through its own parents, and the scenes it learnt
    from (so an evaluation keeps clear of those too). A resume keeps what it had."""
    from trainer.report import training_record

    if req.resume:
        prev = req.out / "pnr_train.json"
        return json.loads(prev.read_text()).get("init_from") if prev.is_file() else None
    if req.init_from is None:
        return None
    cfg_file = req.init_from / "config.json"
    if not cfg_file.is_file():
        raise TrainError(f"--init-from {req.init_from} is not a lerobot pretrained_model folder")
    cfg = json.loads(cfg_file.read_text())
    wrong = {k: (cfg.get(k), v) for k, v in preset.policy.items() if cfg.get(k) != v}
    if wrong:
        raise TrainError(
            f"--init-from {req.init_from} is not a {preset.name}-preset policy: "
            + ", ".join(f"{k} {a!r} (preset: {b!r})" for k, (a, b) in wrong.items())
        )
    features = json.loads((req.dataset / "meta" / "info.json").read_text())["features"]
    for key, feat in cfg.get("input_features", {}).items():  # images: CHW there, HWC here
        have = features.get(key, {}).get("shape")
        if have is None or sorted(have) != sorted(feat["shape"]):
            raise TrainError(
                f"--init-from {req.init_from} reads {key} {feat['shape']}; the {layout} "
                f"dataset has {have or 'none'}"
            )
    rec = training_record(str(req.init_from))
    return {
        "checkpoint": str(req.init_from),
        "step": chain_steps(rec),
        "train_s": chain_train_s(rec),
        "scenarios": rec.get("scenarios") or {},
    }


def parse_step(text: str) -> int:
    mult = {"K": 1_000, "M": 1_000_000, "B": 1_000_000_000}
    if text and text[-1] in mult:
        return int(float(text[:-1]) * mult[text[-1]])
    return int(float(text))


def train(req: TrainRequest, echo=print) -> Path:
    """Run lerobot-train; returns the last checkpoint's pretrained_model folder."""
    if req.variant not in VARIANT_LAYOUT:
        raise TrainError(f"variant must be ftact or act, not {req.variant!r}")
    if req.preset not in PRESETS:
        raise TrainError(f"preset must be one of {', '.join(PRESETS)}, not {req.preset!r}")
    preset = PRESETS[req.preset]
    meta = dataset_layout(req.dataset)
    layout = meta["layout"]
    if layout not in VARIANT_LAYOUT[req.variant]:
        raise TrainError(
            f"{req.dataset} has layout {layout!r}; variant {req.variant} needs "
            f"{' or '.join(VARIANT_LAYOUT[req.variant])} (recorder convert --layout ...)"
        )
    if tuple(meta["image_size"]) != preset.image_size:
        echo(
            f"note: preset {preset.name} expects {preset.image_size[0]}x{preset.image_size[1]} "
            f"images, the dataset has {meta['image_size'][0]}x{meta['image_size'][1]}"
        )
    if req.imagenet and not imagenet_weights_available():
        raise TrainError(
            f"ImageNet weights requested but {IMAGENET_FILE} is not in the torch hub cache; "
            "this tool never downloads: copy it there or train without --imagenet"
        )
    if req.out.exists() and not req.resume:
        raise TrainError(f"{req.out} exists: pass --resume to continue it, or choose a new --out")
    parent = parent_of(req, preset, layout)
    device = req.device or default_device()
    amp = use_amp(req.amp, device)
    args = lerobot_args(req, preset, device, layout, amp)
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_train", *args]
    start = last_step(req.out) if req.resume else 0
    curve = LossCurve(req.out, start)  # lerobot creates req.out; the curve's files follow
    record = RunRecord(
        req.out,
        start,
        {
            "variant": req.variant,
            "preset": preset.name,
            "dataset": str(req.dataset.resolve()),
            **dataset_size(req.dataset),
            "failed_episodes_left_out": learnable_episodes(req.dataset, req.include_failed)[1],
            "layout": layout,
            "image_size": meta["image_size"],
            # every scene it learnt from, so an evaluation can keep clear of them
            "scenarios": merge(dataset_scenarios(req.dataset), (parent or {}).get("scenarios")),
            "init_from": parent,
            "device": device,
            "amp": amp,
            "augment": augmented(req, preset),
            "command": cmd,
        },
    )
    proc = children.popen(  # lerobot-train gets SIGTERM should this command be killed
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
    )
    assert proc.stdout is not None
    clock = StepClock(start, log_freq(req, preset))
    try:
        for line in proc.stdout:
            echo(line.rstrip("\n"))
            m = LOSS_LINE.search(line)
            if m:
                step = clock.next(m.group(1))
                timers = STEP_TIME.search(line)
                per_step = sum(map(float, timers.groups())) if timers else 0.0
                record.update(step, per_step * clock.log_freq)
                curve.add(step, float(m.group(2)), record.doc["train_s"])
    except KeyboardInterrupt:
        proc.terminate()
        proc.wait(30)
        raise
    rc = proc.wait()
    curve.plot()
    if rc != 0:
        raise TrainError(f"lerobot-train exited with {rc}")
    record.update(last_step(req.out), finished=True)
    return req.out / "checkpoints" / "last" / "pretrained_model"


class StepClock:
    """The step of each lerobot log line. lerobot rounds the step it prints past 999
    ("step:1K" is any of 1000..1499), so from there on the lines are counted: lerobot
    logs exactly when step % log_freq == 0."""

    def __init__(self, start: int, log_freq: int):
        self.step, self.log_freq = start, log_freq

    def next(self, printed: str) -> int:
        exact = printed[-1:].isdigit()
        self.step = parse_step(printed) if exact else self.step + self.log_freq
        return self.step


def log_freq(req: TrainRequest, preset: Preset) -> int:
    if req.resume:  # the resumed run keeps its own configuration
        return int(json.loads(resume_config(req.out).read_text())["log_freq"])
    return req.log_freq or preset.log_freq


def last_step(out: Path) -> int:
    """The step of the newest checkpoint (lerobot's training_state/training_step.json)."""
    f = out / "checkpoints" / "last" / "training_state" / "training_step.json"
    return int(json.loads(f.read_text())["step"]) if f.is_file() else 0


class RunRecord:
    """pnr_train.json: what trained this run and how far, rewritten as it goes, so a run
    killed between sessions still tells its step and its time summed over resumes.

    wall_s is elapsed time (start-up included); train_s sums lerobot's own per-step
    timers (update + data wait) over the logged intervals, so it leaves out start-up and
    any time the process was paused. Both are compute spent: steps past the checkpoint a
    resume starts from are trained twice and counted twice; step restarts there."""

    def __init__(self, out: Path, start_step: int, facts: dict):
        self.path = out / "pnr_train.json"
        prev = json.loads(self.path.read_text()) if self.path.is_file() else {}
        self.prior_wall_s = float(prev.get("wall_s", 0.0))
        self.doc = {**facts, "invocations": int(prev.get("invocations", 0)) + 1}
        self.doc["step"] = start_step
        self.doc["train_s"] = float(prev.get("train_s", 0.0))
        self.t0 = time.monotonic()

    def update(self, step: int, train_s: float = 0.0, finished: bool = False) -> None:
        self.doc["step"] = step
        self.doc["train_s"] = round(self.doc["train_s"] + train_s, 1)
        self.doc["wall_s"] = round(self.prior_wall_s + time.monotonic() - self.t0, 1)
        self.doc["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S") if finished else None
        if self.path.parent.is_dir():  # lerobot creates the run folder itself
            self.path.write_text(json.dumps(self.doc, indent=2))


def read_loss_csv(folder: Path) -> list[tuple[int, float, float | None]]:
    """A run's loss.csv rows (step, loss, training time so far: None in rows written
    before that column); [] if it has none."""
    import csv

    path = folder / "loss.csv"
    if not path.is_file():
        return []
    with open(path) as f:
        return [
            (int(r["step"]), float(r["loss"]), float(r["train_s"]) if r.get("train_s") else None)
            for r in csv.DictReader(f)
        ]


class LossCurve:
    """loss.csv and loss.png next to the checkpoints, appended across resumes. A resume
    retrains the steps after its checkpoint, so their old rows are dropped first. Each
    row keeps the run's training time up to it, so a checkpoint older than the run's
    last step still knows its own (trainer.report.training_record)."""

    def __init__(self, out: Path, start_step: int = 0):
        self.csv = out / "loss.csv"
        self.png = out / "loss.png"
        self._last_plot = 0.0
        if self.csv.is_file():
            head, *rows = self.csv.read_text().splitlines()
            kept = [r for r in rows if r and int(r.split(",")[0]) <= start_step]
            self.csv.write_text("\n".join([head, *kept]) + "\n")

    def add(self, step: int, loss: float, train_s: float) -> None:
        if not self.csv.is_file():
            self.csv.parent.mkdir(parents=True, exist_ok=True)
            self.csv.write_text("step,loss,train_s\n")
        with open(self.csv, "a") as f:
            f.write(f"{step},{loss},{train_s}\n")
        if time.monotonic() - self._last_plot > 30:
            self.plot()

    def plot(self) -> None:
        if not self.csv.is_file():
            return
        rows = [r.split(",") for r in self.csv.read_text().splitlines()[1:] if r]
        if not rows:
            return
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        steps = [int(r[0]) for r in rows]
        loss = [float(r[1]) for r in rows]
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.plot(steps, loss, lw=1.2)
        ax.set_xlabel("step")
        ax.set_ylabel("training loss (L1 + KL)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.set_title(self.csv.parent.name)
        fig.tight_layout()
        fig.savefig(self.png, dpi=110)
        plt.close(fig)
        self._last_plot = time.monotonic()
