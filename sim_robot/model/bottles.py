"""The bottle catalog: 12+ kinds of bottles and cans, and their MJCF bodies.

Friction and mass vary across kinds on purpose: the press and the placement depend
on them in ways a camera cannot see (measured in ../shared/NOTES.md, outside this
repository: "Press-to-reorient is physically feasible"), which is what makes force/torque
useful.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

Shape = Literal["round", "square", "can"]


@dataclass(frozen=True)
class BottleKind:
    name: str
    shape: Shape
    radius: float  # m (half-width for square bottles)
    height: float  # m, body without the neck
    mass: float  # kg when full
    fill: float  # 0..1: how full; lowers the centre of mass and the mass
    friction: float  # sliding friction of the bottle surface
    rgba: tuple[float, float, float, float]
    neck: bool = True  # cans have none

    @property
    def total_mass(self) -> float:
        return 0.04 + (self.mass - 0.04) * self.fill

    @property
    def total_height(self) -> float:
        return self.height + (self.neck_height if self.neck else 0.0)

    @property
    def neck_height(self) -> float:
        return 0.035 if self.neck else 0.0

    def com_z(self) -> float:
        """Centre of mass above the bottle's bottom: liquid sits low when partly full."""
        liquid = self.fill * self.height / 2
        shell = self.height / 2
        w_liquid = (self.mass - 0.04) * self.fill
        return (liquid * w_liquid + shell * 0.04) / max(self.total_mass, 1e-6)


CATALOG: tuple[BottleKind, ...] = (
    BottleKind("water_500", "round", 0.033, 0.185, 0.52, 1.0, 0.8, (0.6, 0.8, 1.0, 0.9)),
    BottleKind("cola_500", "round", 0.034, 0.180, 0.55, 1.0, 0.9, (0.5, 0.15, 0.1, 0.95)),
    BottleKind("tea_600", "round", 0.035, 0.195, 0.62, 0.9, 0.7, (0.7, 0.55, 0.2, 0.95)),
    BottleKind("juice_350", "round", 0.030, 0.150, 0.38, 1.0, 1.0, (1.0, 0.6, 0.1, 0.95)),
    BottleKind("sports_500", "round", 0.033, 0.190, 0.52, 0.7, 0.85, (0.2, 0.5, 0.9, 0.95)),
    BottleKind("milk_tea_500", "square", 0.031, 0.180, 0.53, 1.0, 0.9, (0.9, 0.85, 0.7, 1.0)),
    BottleKind("green_tea_525", "square", 0.032, 0.185, 0.55, 0.8, 0.75, (0.3, 0.6, 0.3, 0.95)),
    BottleKind("soy_milk_450", "square", 0.030, 0.170, 0.47, 1.0, 1.0, (0.95, 0.95, 0.9, 1.0)),
    BottleKind("can_350", "can", 0.033, 0.122, 0.37, 1.0, 0.6, (0.8, 0.1, 0.1, 1.0), neck=False),
    BottleKind("can_500", "can", 0.033, 0.168, 0.52, 1.0, 0.6, (0.2, 0.2, 0.8, 1.0), neck=False),
    BottleKind(
        "coffee_can_185", "can", 0.026, 0.105, 0.20, 1.0, 0.7, (0.35, 0.2, 0.1, 1.0), neck=False
    ),
    BottleKind(
        "energy_can_250", "can", 0.027, 0.135, 0.27, 1.0, 0.55, (0.1, 0.8, 0.3, 1.0), neck=False
    ),
    BottleKind("water_600_half", "round", 0.035, 0.200, 0.62, 0.5, 0.8, (0.7, 0.85, 1.0, 0.85)),
    BottleKind("carbonated_450", "round", 0.032, 0.175, 0.47, 1.0, 1.1, (0.9, 0.9, 0.2, 0.95)),
)
KINDS = {k.name: k for k in CATALOG}

# Held out of training data and trained policies (the paper's "untrained" bottles).
UNTRAINED_KINDS = ("tea_600", "soy_milk_450", "energy_can_250", "water_600_half")
TRAINED_KINDS = tuple(k.name for k in CATALOG if k.name not in UNTRAINED_KINDS)


def bottle_xml(name: str, kind: BottleKind, pos, quat) -> str:
    """A free body whose frame sits at the centre of the body part (without neck)."""
    r, h = kind.radius, kind.height
    # Inertia of a solid cylinder/box of the total mass: good enough for contacts.
    m = kind.total_mass
    ixx = m * (3 * r * r + h * h) / 12
    izz = m * r * r / 2
    com = kind.com_z() - h / 2
    cond = f'condim="4" friction="{kind.friction} 0.005 0.0001" contype="1" conaffinity="15"'
    if kind.shape == "square":
        body = f'<geom name="{name}_body" type="box" size="{r} {r} {h / 2}" {cond}'
    else:
        body = f'<geom name="{name}_body" type="cylinder" size="{r} {h / 2}" {cond}'
    rgba = " ".join(f"{c:.3f}" for c in kind.rgba)
    neck = ""
    if kind.neck:
        nr = r * 0.45
        neck = (
            f'<geom name="{name}_neck" type="cylinder" size="{nr:.4f} {kind.neck_height / 2:.4f}" '
            f'pos="0 0 {h / 2 + kind.neck_height / 2:.4f}" rgba="{rgba}" {cond}/>'
            f'<geom name="{name}_cap" type="cylinder" size="{nr * 1.05:.4f} 0.007" '
            f'pos="0 0 {h / 2 + kind.neck_height - 0.007:.4f}" rgba="0.95 0.95 0.95 1" '
            f'contype="0" conaffinity="0"/>'
        )
    if kind.shape == "square":
        label_geom, label_size = "box", f"{r * 1.005:.4f} {r * 1.005:.4f} {h * 0.18:.4f}"
    else:
        label_geom, label_size = "cylinder", f"{r * 1.005:.4f} {h * 0.18:.4f}"
    label = (
        f'<geom type="{label_geom}" size="{label_size}" rgba="1 1 1 1" '
        f'contype="0" conaffinity="0"/>'
    )
    px, py, pz = pos
    qw, qx, qy, qz = quat
    return f"""
<body name="{name}" pos="{px:.5f} {py:.5f} {pz:.5f}" quat="{qw:.6f} {qx:.6f} {qy:.6f} {qz:.6f}">
  <freejoint name="{name}_free"/>
  <inertial pos="0 0 {com:.5f}" mass="{m:.4f}" diaginertia="{ixx:.6f} {ixx:.6f} {izz:.6f}"/>
  {body} rgba="{rgba}"/>
  {neck}
  {label}
</body>"""


def lying_quat(yaw: float) -> np.ndarray:
    """Quaternion of a bottle lying on its side, its cap pointing along `yaw`."""
    # Rotate the bottle axis (z) onto x with +90 deg about y, then yaw about world z.
    q_pitch = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])
    q_yaw = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    return quat_mul(q_yaw, q_pitch)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )
