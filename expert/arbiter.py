"""The arbiter: each rule of the expert proposes candidates (objects that may slow the ego down),
every candidate becomes an IDM leader, and the one asking for the lowest speed leads (PDM-Lite)."""

from __future__ import annotations

from dataclasses import dataclass

from expert.idm import idm_target_speed
from expert.plan import LeadingObject, LeadingType, Source


@dataclass
class Candidate:
    type: LeadingType  # the leading-object type reported
    id: str
    gap: float  # metres from the ego's front bumper
    lead_speed: float = 0.0
    relative_yaw: float = 0.0
    source: Source = Source.AHEAD
    detail: str = ""  # for the commentary: a vehicle's kind, "yellow" for a light turning red
    gap_rule: LeadingType | None = None  # the IDM gap to keep where not its type's own

    def leading(self) -> LeadingObject:
        return LeadingObject(
            self.type, self.id, max(self.gap, 0.0), self.relative_yaw, self.lead_speed, self.source
        )


# Ties between candidates asking for the same speed go to the one a driver would name first.
_PRIORITY = {
    LeadingType.RED_LIGHT: 0,
    LeadingType.STOP_SIGN: 1,
    LeadingType.WALKER: 2,
    LeadingType.VEHICLE: 3,
    LeadingType.OBSTACLE: 4,
}


@dataclass(frozen=True)
class Decision:
    target: float  # the speed to drive at
    chosen: Candidate | None  # the leading candidate; None where nothing asks for less than desired
    asked: dict[LeadingType, float]  # per type, the lowest speed its candidates asked for

    @property
    def leading(self) -> LeadingObject:
        return LeadingObject() if self.chosen is None else self.chosen.leading()


def arbitrate(candidates: list[Candidate], speed: float, desired: float) -> Decision:
    """The target speed at `speed` wanting `desired`, and the candidate that sets it."""
    asked: dict[LeadingType, float] = {}
    best = None
    for c in candidates:
        v = idm_target_speed(speed, desired, max(c.gap, 0.0), c.lead_speed, c.gap_rule or c.type)
        asked[c.type] = min(asked.get(c.type, desired), v)
        key = (v, _PRIORITY[c.type])
        if best is None or key < best[0]:
            best = (key, c)
    if best is not None and best[0][0] < desired:
        return Decision(best[0][0], best[1], asked)
    return Decision(idm_target_speed(speed, desired, None, 0.0, LeadingType.VEHICLE), None, asked)
