"""The scripted operator's hand and senses, apart from its plan.

A hand's sway (Tremor), what it feels through the wrist while pressing (PressFeel,
WristFeel), the hand's state each tick (Hand), and the habits drawn per episode
(Style). services/teleop/scripted.py plans and acts with these.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from schemas import CONTROL_PERIOD_S, Wrench

TICK = CONTROL_PERIOD_S
MISTAKES = ("miss", "drop", "shallow", "deep", "short", "nearly")  # see Style.mistake
MARKED = ("deep", "short", "nearly")  # the mistakes an operator marks (menu) and recovers from
CONTACT_N = 3.0  # a rise of |F| over the resting load that means "touching"
PRESS_DONE_FRACTION = 0.15  # the press has turned the bottle when its push fell to this
PRESS_DONE_N = 2.5  # ... or to this, whichever is larger
PRESS_DRAG_N = 1.5  # the table drags the turning bottle down by more than this ...
PRESS_SNAP_N = 8.0  # ... and the drag snaps back up by this much: upright on the edge


class Tremor:
    """A hand's sway: a slow, smooth random drift (a random walk pulled back to the
    rest position, 0.25 s, then smoothed again over 0.15 s).

    Drawn afresh every tick it would be white noise at 50 Hz: 1 mm of that asks the
    arm for 5 m/s^2 and the wrist feels a held bottle shake by newtons, which no hand
    and no VR tracker produces; one smoothing still leaves a jerky velocity.
    """

    TAU_S = 0.25
    SMOOTH_S = 0.15

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.drift = np.zeros(3)
        self.offset = np.zeros(3)

    def step(self, sigma: float) -> np.ndarray:
        a = TICK / self.TAU_S
        self.drift += -a * self.drift + sigma * np.sqrt(2 * a) * self.rng.normal(0.0, 1.0, 3)
        self.offset += (TICK / self.SMOOTH_S) * (self.drift - self.offset)
        return self.offset.copy()


class PressFeel:
    """When the press has turned the bottle upright, from what the wrist feels.

    The push rises as the table edge starts turning the bottle and falls as it comes
    upright, while the table's reaction swings from lifting the bottle's end to
    dragging it down. The bottle has turned when its push has died away (below a
    fraction of its peak), or when that downward drag snaps back up: the end has
    slipped off the table top and the upright bottle leans on the edge. A push that
    only grows again (a short can wedged on the edge) is neither: keep pressing.
    """

    def __init__(self) -> None:
        self.peak = 0.0
        self.quiet = 0
        self.drag = 0.0  # the most the table has pulled the held bottle down (N, < 0)

    def update(self, delta: np.ndarray) -> bool:
        """`delta`: the force over the load at rest, sensor frame (z along the tool)."""
        push = float(np.linalg.norm(delta))
        self.peak = max(self.peak, push)
        floor = max(PRESS_DONE_FRACTION * self.peak, PRESS_DONE_N)
        self.quiet = self.quiet + 1 if push < floor else 0
        self.drag = min(self.drag, float(delta[2]))
        snapped = self.drag < -PRESS_DRAG_N and delta[2] - self.drag > PRESS_SNAP_N
        return self.quiet >= 2 or snapped


class WristFeel:
    """What the operator feels at the wrist: |F| over the load at rest (bias, payload)."""

    def __init__(self, history: int = 8):
        self.samples: deque[np.ndarray] = deque(maxlen=history)
        self.rest = np.zeros(3)

    def on_wrench(self, msg: Wrench, _key: str) -> None:
        self.samples.append(np.asarray(msg.force, dtype=float))

    def settle(self) -> None:
        """Take what it feels now as the load at rest."""
        if self.samples:
            self.rest = np.median(np.array(self.samples), axis=0)

    def delta(self) -> np.ndarray:
        """F - rest of the last two samples (40 Hz), newtons; zero before any sample."""
        if not self.samples:
            return np.zeros(3)
        return np.mean(list(self.samples)[-2:], axis=0) - self.rest

    def excess(self) -> float:
        """|F - rest|, newtons."""
        return float(np.linalg.norm(self.delta()))


@dataclass
class Hand:
    """What the operator's hand does this tick."""

    pos: np.ndarray
    yaw: float
    trigger: float
    engage: bool = True
    a: bool = False
    b: bool = False
    menu: bool = False


@dataclass
class Style:
    """Per-episode randomisation of the operator."""

    speed: float
    approach_h: float
    grasp_offset: float
    place_xy: tuple[float, float]
    tremor: float  # m, the hand's slow sway (standard deviation per axis)
    # A deliberate failure, for failed demonstrations (detector tests, negative data):
    # "miss" grasps 6 cm beside the bottle, "drop" opens the hand mid-press, "shallow"
    # stops pressing early and places the still tilted bottle; "deep" comes down past
    # the grasp into the table, pushes, marks the moment (menu) and recovers: lifts off
    # and picks (only what follows the mark is learnt, HG-DAgger style: `recorder
    # convert --from-mark`); "short" stops the press before the bottle has turned,
    # backs off the edge and hovers, marks, and recovers: presses again and places;
    # "nearly" stops the press 25-45 deg short of upright on the edge, marks, and
    # recovers: presses on until upright and places.
    mistake: str | None = None
    # m: where the eyes place the table's front edge, off the true one (+: further out).
    # The press is placed from it; its depth and end are found by feel, so they vary
    # with the error (`recorder collect --edge-error`).
    edge_error: float = 0.0
    # m: how far before the seen edge the press meets the table. The demonstrator stands
    # the bottle from about 20-40 mm (docs/RESULTS.md, issue 17); 35 mm is every earlier
    # dataset's (`recorder collect --press-from`).
    press_setback: float = 0.035

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Style:
        return cls(
            speed=float(rng.uniform(0.8, 1.3)),
            approach_h=float(rng.uniform(0.10, 0.14)),
            grasp_offset=float(rng.uniform(-0.008, 0.008)),
            place_xy=(float(rng.uniform(0.42, 0.50)), float(rng.uniform(-0.08, 0.08))),
            tremor=float(rng.uniform(0.0005, 0.0015)),
        )
