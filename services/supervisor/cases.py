"""Recovery cases the API accepts: each names its policy variant and detectors."""

from __future__ import annotations

from dataclasses import dataclass

from services.stages import StageLimits


@dataclass(frozen=True)
class Case:
    name: str
    variant: str  # which policy the case runs
    limits: StageLimits
    description: str


CASES: dict[str, Case] = {
    "fallen_bottle": Case(
        "fallen_bottle",
        variant="ftact",
        limits=StageLimits(),
        description="pick a bottle lying on its side, press it upright on the table edge, "
        "place it standing (FTACT with Pick/Press/Place detectors)",
    ),
}
