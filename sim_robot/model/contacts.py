"""Explicit contact pairs that give one bottle its own friction against the table and
against the finger pads.

MuJoCo combines two geoms' friction by taking the larger, so a geom's friction alone
cannot set bottle-table and bottle-finger friction apart. An explicit <pair> can, but
it takes none of its geoms' parameters: its condim, solref, solimp, margin and gap
come from the defaults. So each pair is written with what MuJoCo would have mixed for
the two geoms (mj_contactParam: the higher priority wins; else condim and friction
are the larger, solref/solimp the solmix-weighted mean, margin/gap the larger), and
only the sliding friction scaled. The dynamic contacts of those bodies are excluded,
so no contact is counted twice.
"""

from __future__ import annotations

import mujoco
import numpy as np

MIN = mujoco.mjMINVAL


def mixed(model: mujoco.MjModel, g1: int, g2: int) -> dict:
    """The contact parameters MuJoCo uses for a dynamic contact of geoms g1 and g2."""
    m = model
    p1, p2 = m.geom_priority[g1], m.geom_priority[g2]
    if p1 != p2:
        g = g1 if p1 > p2 else g2
        return {
            "condim": int(m.geom_condim[g]),
            "friction": m.geom_friction[g].copy(),
            "solref": m.geom_solref[g].copy(),
            "solimp": m.geom_solimp[g].copy(),
            "margin": max(m.geom_margin[g1], m.geom_margin[g2]),
            "gap": max(m.geom_gap[g1], m.geom_gap[g2]),
        }
    s1, s2 = m.geom_solmix[g1], m.geom_solmix[g2]
    if s1 < MIN and s2 < MIN:
        mix = 0.5
    elif s1 < MIN or s2 < MIN:
        mix = 0.0 if s1 < MIN else 1.0
    else:
        mix = s1 / (s1 + s2)
    r1, r2 = m.geom_solref[g1], m.geom_solref[g2]
    if r1[0] > 0 and r2[0] > 0:
        solref = mix * r1 + (1 - mix) * r2
    else:  # direct (negative) references: the smaller of each
        solref = np.minimum(r1, r2)
    return {
        "condim": int(max(m.geom_condim[g1], m.geom_condim[g2])),
        "friction": np.maximum(m.geom_friction[g1], m.geom_friction[g2]),
        "solref": solref,
        "solimp": mix * m.geom_solimp[g1] + (1 - mix) * m.geom_solimp[g2],
        "margin": max(m.geom_margin[g1], m.geom_margin[g2]),
        "gap": max(m.geom_gap[g1], m.geom_gap[g2]),
    }


def _fmt(v) -> str:
    return " ".join(f"{x:.6g}" for x in np.atleast_1d(v))


def friction_pairs(model: mujoco.MjModel, bottle: str, scale: dict[str, tuple[str, float]]) -> str:
    """<exclude>/<pair> MJCF for `bottle`'s colliding geoms against other bodies' geoms.

    `scale` maps a body name to (one of its geoms, sliding-friction factor), e.g.
    {"table": ("table_top", 0.8), "finger_left": ("pad_left", 1.2)}.
    """
    bid = model.body(bottle).id
    own = [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == bid and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]
    rows = [f'<exclude body1="{bottle}" body2="{body}"/>' for body in scale]
    for geom, factor in scale.values():
        other = model.geom(geom).id
        for g in own:
            p = mixed(model, g, other)
            slide, spin, roll = p["friction"]
            friction = np.array([slide * factor, slide * factor, spin, roll, roll])
            rows.append(
                f'<pair geom1="{model.geom(g).name}" geom2="{geom}" condim="{p["condim"]}" '
                f'friction="{_fmt(friction)}" solref="{_fmt(p["solref"])}" '
                f'solimp="{_fmt(p["solimp"])}" margin="{p["margin"]:.6g}" gap="{p["gap"]:.6g}"/>'
            )
    return "\n    ".join(rows)
