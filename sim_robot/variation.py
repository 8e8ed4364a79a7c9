"""Store variation that a camera cannot resolve: fixtures, bottles, calibration.

Drawn per scenario from its seed and split on a random stream of its own, so a seed
gives the same bottles, poses and lighting with and without variation, and
`variation="none"` is today's scene exactly. The values reach the world model and
SimTruth (evaluation), never the robot's observations.

Ranges (trained; untrained reaches beyond them), and where they come from:
- table height +-15 mm, front edge +-10 mm (untrained +-25 / +-15 mm): the issue's
  figures for shelf and table tolerances; the floor alone allows more, since
  ACI 117 (concrete tolerances, level alignment) lets a slab-on-grade top sit
  +-3/4 in (19 mm) off its design elevation, and the robot stands on that floor
  while the table stands on another spot of it;
- camera extrinsics: gripper camera N(0, 3 mm) per axis and N(0, 1 deg) per angle
  (untrained 1.5x), the issue's "a few mm and about 1 degree" of mounting and
  calibration drift; the head cameras keep the scenario's own jitter (N(0, 1 cm),
  N(0, 1.5 deg)), which every scene has had;
- bottle fill 30-100% of full (untrained 15-100%), the centre of mass with it;
- sliding friction bottle-table and bottle-finger x0.7-1.3 each (untrained
  x0.6-1.4), the issue's +-30% for labels, condensation and table surfaces.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np

Mode = Literal["store", "none"]
MODES: tuple[str, ...] = ("store", "none")


@dataclass(frozen=True)
class Ranges:
    table_dz_m: float
    table_dx_m: float
    cam_pos_sigma_m: float
    cam_rot_sigma_deg: float
    fill: tuple[float, float]
    friction_scale: tuple[float, float]


RANGES: dict[str, Ranges] = {
    "trained": Ranges(0.015, 0.010, 0.003, 1.0, (0.30, 1.0), (0.7, 1.3)),
    "untrained": Ranges(0.025, 0.015, 0.0045, 1.5, (0.15, 1.0), (0.6, 1.4)),
}


@dataclass(frozen=True)
class SceneVariation:
    """Offsets from the nominal world; the defaults are no variation at all."""

    mode: Mode = "none"
    table_dz: float = 0.0  # m, table top above its nominal height
    table_dx: float = 0.0  # m, front edge further from the robot than nominal
    gripper_cam_error: tuple[float, ...] = field(default=(0.0,) * 6)  # dx dy dz (m), rx ry rz
    fill: float | None = None  # the lying bottle's fill; None: its kind's
    friction_table: float = 1.0  # x bottle-table sliding friction
    friction_finger: float = 1.0  # x bottle-finger sliding friction

    def summary(self) -> dict:
        return asdict(self)


def draw(seed: int, split: str, mode: Mode = "store") -> SceneVariation:
    """The variation of scenario (seed, split); mode "none" is none at all."""
    if mode not in MODES:
        raise ValueError(f"variation must be one of {', '.join(MODES)}, not {mode!r}")
    if mode == "none":
        return SceneVariation()
    r = RANGES[split]
    rng = np.random.default_rng([seed, 0 if split == "trained" else 1, 9])
    cam = np.concatenate(
        [rng.normal(0, r.cam_pos_sigma_m, 3), rng.normal(0, np.deg2rad(r.cam_rot_sigma_deg), 3)]
    )
    return SceneVariation(
        mode="store",
        table_dz=float(rng.uniform(-r.table_dz_m, r.table_dz_m)),
        table_dx=float(rng.uniform(-r.table_dx_m, r.table_dx_m)),
        gripper_cam_error=tuple(float(v) for v in cam),
        fill=float(rng.uniform(*r.fill)),
        friction_table=float(rng.uniform(*r.friction_scale)),
        friction_finger=float(rng.uniform(*r.friction_scale)),
    )
