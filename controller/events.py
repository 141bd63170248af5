"""What the coaching session makes of the service's positioning verdicts: is somebody there, standing
where the exercise will be scored, and what the tablet should tell them.

The first verdict after nobody was visible fires ``person_seen`` (and ``person_back``); a change of
"positioned" fires ``positioned`` / ``not_positioned``. Positioned means framed well on two verdicts
in a row without moving (``STEADY_OFFSET``): someone walking through the tolerance is not yet
standing where the exercise will be scored. A verdict on fewer than ``MIN_USABLE_JOINTS`` visible
joints (:data:`gwr.positioning.MIN_USABLE_JOINTS`, the service's own rule for a usable pose) is
nobody (``person_lost`` comes from the service).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from gwr.body25 import N_JOINTS
from gwr.messages import Positioning
from gwr.positioning import MIN_USABLE_JOINTS

STEADY_OFFSET = 0.01  # fraction of the frame width (~5 px, ~4 cm at 3 m): standing still between verdicts


def instruction(moves: list[str] | tuple[str, ...]) -> str:
    """The tablet's line from the service's directions: "Step left, turn right"."""
    parts = [m if m.split(" ", 1)[0] in ("turn", "come") else f"step {m}" for m in moves]
    text = ", ".join(parts)
    return text[:1].upper() + text[1:]


@dataclass
class Verdict:
    """What one positioning verdict changes: the triggers it fires, the tablet's instruction."""

    triggers: list[str] = field(default_factory=list)
    instruction: str | None = None


@dataclass
class Perception:
    """The person as the session perceives them through the service's events."""

    visible: bool = False
    positioned: bool = False
    in_view: bool = False  # every joint in the frame on the latest verdict (framed well or not)
    moves: list[str] = field(default_factory=list)  # the latest verdict's directions
    last_offset: float | None = None

    def positioning(self, event: Positioning) -> Verdict | None:
        """Take a verdict in; None when it is nobody (too few joints seen)."""
        if len(event.missing) > N_JOINTS - MIN_USABLE_JOINTS:
            return None
        previous, self.last_offset = self.last_offset, event.offset
        self.in_view = not event.missing
        steady = event.offset is not None and previous is not None and abs(event.offset - previous) <= STEADY_OFFSET
        ok = event.ok and (steady or self.positioned)
        self.moves = list(event.moves)
        verdict = Verdict(instruction=instruction(self.moves) if self.moves and not ok else None)
        changed = ok != self.positioned
        self.positioned = ok
        if not self.visible:
            self.visible = True
            verdict.triggers += ["person_seen", "person_back"]
        if changed:
            verdict.triggers.append("positioned" if ok else "not_positioned")
        return verdict

    def lost(self) -> None:
        """Nobody visible any more."""
        self.visible = self.positioned = self.in_view = False
        self.last_offset = None
