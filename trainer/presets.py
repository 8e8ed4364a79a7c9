"""Training presets: lerobot ACT settings per compute budget (dataclass configs, no fork).

paper: the paper's settings (batch 96, chunk 50, 300k steps, 480x640 inputs) on
       lerobot's ACT defaults (ResNet18, dim 512, 4 encoder layers, VAE). A GPU job.
small: the CPU preset (whether it trains a useful policy is what Table I says): 96x128 datasets
       (`recorder convert --image-size 96x128`), dim 256, 2 encoder layers, feed-forward
       1024, chunk 50, batch 32 (4x lerobot's ACT default of 8, so the learning rate is
       scaled 4x from its 1e-5), 10k steps = 320k samples, about 4 passes over 100
       episodes (17 M parameters; 1.2 s a step on 2 cores with bf16 autocast: about
       3.4 h; a checkpoint every 1000 steps, so --resume loses little).
       Image augmentation on (lerobot's image_transforms: up to 3 of colour jitter,
       sharpness and a small affine shift/rotation per sample): 400 demonstrations from
       scratch is few, and shift augmentation is the standard remedy for visuomotor
       policies that overfit where things are in the image.
tiny:  for tests: a 32-wide transformer, 20 steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Preset:
    name: str
    steps: int
    batch_size: int
    image_size: tuple[int, int]  # the dataset resolution it expects (ACT does not resize)
    policy: dict = field(default_factory=dict)  # ACTConfig fields beyond lerobot's defaults
    save_freq: int = 20_000
    log_freq: int = 200
    num_workers: int = 4
    augment: bool = False  # lerobot image_transforms (colour jitter, sharpness, affine)


PRESETS: dict[str, Preset] = {
    "paper": Preset(
        "paper",
        steps=300_000,
        batch_size=96,
        image_size=(480, 640),
        policy={"chunk_size": 50, "n_action_steps": 50},
        save_freq=20_000,
        log_freq=200,
        num_workers=8,
    ),
    "small": Preset(
        "small",
        steps=10_000,
        batch_size=32,
        image_size=(96, 128),
        policy={
            "optimizer_lr": 4e-5,
            "optimizer_lr_backbone": 4e-5,
            "chunk_size": 50,
            "n_action_steps": 50,
            "dim_model": 256,
            "n_heads": 8,
            "dim_feedforward": 1024,
            "n_encoder_layers": 2,
            "n_vae_encoder_layers": 2,
        },
        save_freq=1_000,
        log_freq=50,
        num_workers=2,
        augment=True,
    ),
    "tiny": Preset(
        "tiny",
        steps=20,
        batch_size=2,
        image_size=(32, 32),
        policy={
            "chunk_size": 10,
            "n_action_steps": 10,
            "dim_model": 32,
            "n_heads": 2,
            "dim_feedforward": 64,
            "n_encoder_layers": 1,
            "n_decoder_layers": 1,
            "n_vae_encoder_layers": 1,
            "latent_dim": 8,
        },
        save_freq=20,
        log_freq=5,
        num_workers=0,
    ),
}
