"""The mission state machine of the onboard runner.

connect -> wait for arming and the control mode (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS) -> take off to
the trajectory start -> tele-operation -> land. Failsafes add pose-hold, failsafe landing and link
loss. A transition not in :data:`TRANSITIONS`, or whose guard fails, is refused; every transition and
every refusal is logged as an event and passed to the listeners (the operator's display).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum


class State(StrEnum):
    CONNECTING = "connecting"
    WAITING = "waiting"  # for arming and the control mode
    TAKEOFF = "takeoff"  # to the trajectory start
    TELEOP = "teleop"
    POSE_HOLD = "pose_hold"  # pose lost: hold on the predicted position
    LANDING = "landing"  # our own controlled descent
    FAILSAFE_LAND = "failsafe_land"  # the autopilot lands (MAV_CMD_NAV_LAND)
    LANDED = "landed"
    LINK_LOST = "link_lost"
    ABORTED = "aborted"


TERMINAL = frozenset({State.LANDED, State.LINK_LOST, State.ABORTED})
_LOSS = {State.LINK_LOST, State.ABORTED}
TRANSITIONS: dict[State, frozenset[State]] = {
    State.CONNECTING: frozenset({State.WAITING, *_LOSS}),
    State.WAITING: frozenset({State.TAKEOFF, *_LOSS}),
    State.TAKEOFF: frozenset({State.TELEOP, State.LANDING, State.POSE_HOLD, *_LOSS}),
    State.TELEOP: frozenset({State.LANDING, State.POSE_HOLD, *_LOSS}),
    State.POSE_HOLD: frozenset({State.TAKEOFF, State.TELEOP, State.LANDING, State.FAILSAFE_LAND, *_LOSS}),
    State.LANDING: frozenset({State.LANDED, State.POSE_HOLD, *_LOSS}),
    State.FAILSAFE_LAND: frozenset({State.LANDED, *_LOSS}),
    State.LANDED: frozenset(),
    State.LINK_LOST: frozenset(),
    State.ABORTED: frozenset(),
}

STATE_CODES = {s: k for k, s in enumerate(State)}

Guard = Callable[[], tuple[bool, str]]


@dataclass(frozen=True)
class Event:
    """A transition (or a refused one)."""

    time: float  # s, the runner's clock
    source: State
    target: State
    reason: str
    accepted: bool

    def text(self) -> str:
        verb = "->" if self.accepted else "refused ->"
        return f"{self.source.value} {verb} {self.target.value}: {self.reason}"


class Mission:
    """The state machine.

    Args:
        guards: per target state, a check that must pass before entering it (returns ok, why not).
        listeners: called with every event (log, STATUSTEXT to the ground station, GUI).
    """

    def __init__(
        self,
        guards: dict[State, Guard] | None = None,
        listeners: list[Callable[[Event], None]] | None = None,
    ) -> None:
        self.state = State.CONNECTING
        self.guards = dict(guards or {})
        self.listeners = list(listeners or [])
        self.events: list[Event] = []
        self.entered_at = 0.0
        self.previous = State.CONNECTING

    @property
    def done(self) -> bool:
        return self.state in TERMINAL

    def request(self, target: State, now: float, reason: str) -> bool:
        """Move to ``target`` if allowed and its guard passes; log the event either way."""
        if target == self.state:
            return True
        ok = target in TRANSITIONS[self.state]
        why = reason
        if not ok:
            why = f"not allowed from {self.state.value} ({reason})"
        elif target in self.guards:
            ok, guard_why = self.guards[target]()
            if not ok:
                why = f"{reason}; refused: {guard_why}"
        ev = Event(now, self.state, target, why, ok)
        self.events.append(ev)
        if ok:
            self.previous = self.state
            self.state = target
            self.entered_at = now
        for listener in self.listeners:
            listener(ev)
        return ok
