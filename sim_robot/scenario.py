"""Scenarios from a seed: bottle kinds, poses, lighting, camera jitter, store variation.

Split "trained" draws kinds, poses and arrangements that demonstrations cover;
"untrained" draws held-out kinds for the lying bottle, lying yaws outside the
trained range and a different arrangement of the standing bottles (the paper's
Table I columns). Store variation (sim_robot/variation.py: table, bottle fill and
friction, camera calibration) comes on top from its own random stream; "none" leaves
today's scenes as they were.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np

from sim_robot.model.bottles import KINDS, TRAINED_KINDS, UNTRAINED_KINDS, lying_quat
from sim_robot.model.world import TABLE_Z
from sim_robot.variation import Mode, SceneVariation, draw

Split = Literal["trained", "untrained"]

# What a scenario seed is for. Demonstrations are collected from the first block,
# evaluations draw from the second, the flywheel's recoveries from the third, so an
# evaluation never meets a scene a policy was trained on (trainer.seeds checks it).
COLLECT_SEEDS = range(0, 1_000_000)
EVAL_SEEDS = range(1_000_000, 2_000_000)
FLYWHEEL_SEEDS = range(2_000_000, 3_000_000)
TRAINED_YAW = np.deg2rad(35.0)
UNTRAINED_YAW = (np.deg2rad(35.0), np.deg2rad(60.0))


@dataclass(frozen=True)
class Placement:
    name: str
    kind: str
    lying: bool
    x: float
    y: float
    yaw: float

    def pose(self, table_z: float = TABLE_Z) -> tuple[tuple[float, float, float], tuple]:
        k = KINDS[self.kind]
        if self.lying:
            return (self.x, self.y, table_z + k.radius + 0.001), tuple(lying_quat(self.yaw))
        q = (float(np.cos(self.yaw / 2)), 0.0, 0.0, float(np.sin(self.yaw / 2)))
        return (self.x, self.y, table_z + k.height / 2 + 0.001), q


@dataclass(frozen=True)
class Scenario:
    seed: int
    split: Split
    bottles: tuple[Placement, ...]  # bottles[0] is the lying one
    light_dir: tuple[float, float, float] = (0.3, 0.2, -1.0)
    light_diffuse: float = 0.7
    light_ambient: float = 0.35
    head_jitter: tuple[float, ...] = field(default=(0.0,) * 6)  # dx dy dz, dyaw dpitch droll
    variation: SceneVariation = field(default_factory=SceneVariation)

    @property
    def lying(self) -> Placement:
        return self.bottles[0]

    @property
    def table_z(self) -> float:
        return TABLE_Z + self.variation.table_dz

    def summary(self) -> dict:
        d = asdict(self)
        d["kinds"] = [b.kind for b in self.bottles]
        return d


def generate(
    seed: int,
    split: Split = "trained",
    kinds: list[str] | None = None,
    variation: Mode = "store",
) -> Scenario:
    """A reproducible scenario: the same seed, split and variation give the same world."""
    if split not in ("trained", "untrained"):
        raise ValueError(f"unknown split {split!r}")
    scene = draw(seed, split, variation)
    rng = np.random.default_rng([seed, 0 if split == "trained" else 1])
    pool = TRAINED_KINDS if split == "trained" else UNTRAINED_KINDS
    if kinds:
        unknown = [k for k in kinds if k not in KINDS]
        if unknown:
            raise ValueError(f"unknown bottle kinds {unknown}; known: {sorted(KINDS)}")
        chosen = list(kinds) + [str(rng.choice(TRAINED_KINDS)) for _ in range(4 - len(kinds))]
    else:
        chosen = [str(rng.choice(pool))] + [str(rng.choice(TRAINED_KINDS)) for _ in range(3)]

    if split == "trained":
        lx, ly = rng.uniform(0.48, 0.60), rng.uniform(-0.12, 0.12)
        yaw = rng.uniform(-TRAINED_YAW, TRAINED_YAW)
    else:
        lx, ly = rng.uniform(0.45, 0.64), rng.uniform(-0.2, 0.2)
        yaw = rng.uniform(*UNTRAINED_YAW) * rng.choice([-1.0, 1.0])
    placements = [Placement("bottle_0", chosen[0], True, lx, ly, float(yaw))]

    spots = _standing_spots(rng, split, (lx, ly))
    for i, (x, y) in enumerate(spots, start=1):
        placements.append(
            Placement(f"bottle_{i}", chosen[i], False, x, y, float(rng.uniform(-np.pi, np.pi)))
        )
    return Scenario(
        seed=seed,
        split=split,
        bottles=tuple(placements),
        light_dir=(
            float(rng.uniform(-0.5, 0.5)),
            float(rng.uniform(-0.5, 0.5)),
            -1.0,
        ),
        light_diffuse=float(rng.uniform(0.55, 0.85)),
        light_ambient=float(rng.uniform(0.25, 0.45)),
        head_jitter=tuple(
            float(v)
            for v in np.concatenate([rng.normal(0, 0.01, 3), rng.normal(0, np.deg2rad(1.5), 3)])
        ),
        variation=scene,
    )


def _standing_spots(rng, split: Split, lying_xy) -> list[tuple[float, float]]:
    """Three standing bottles clear of the lying one and of each other."""
    spots: list[tuple[float, float]] = []
    for _ in range(1000):
        if len(spots) == 3:
            break
        if split == "trained":  # a back row behind the lying bottle
            x, y = rng.uniform(0.74, 0.88), rng.uniform(-0.42, 0.42)
        else:  # around the lying bottle, to its sides
            x, y = rng.uniform(0.45, 0.88), rng.uniform(-0.5, 0.5)
        if np.hypot(x - lying_xy[0], y - lying_xy[1]) < 0.24:
            continue
        if any(np.hypot(x - sx, y - sy) < 0.12 for sx, sy in spots):
            continue
        spots.append((float(x), float(y)))
    if len(spots) < 3:
        raise RuntimeError("could not place the standing bottles")
    return spots
