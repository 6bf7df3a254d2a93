"""The onboard mode machine: watchdog chain and commands, as a pure object (no I/O, no clock of its own).

The node calls :meth:`Watchdog.step` once per control period with the ages it measured and
:meth:`Watchdog.command` for each command; both return what changed, and the node publishes every
:class:`Transition` as an event. Ages are in seconds on the node's clock (simulated or wall).

Chain (thresholds in :class:`WatchdogConfig`):

    reference older than 3 periods          TRACK → COAST   (fly on to the end of the last authorised horizon)
    reference fresh again                   COAST → TRACK   (automatic)
    reference older than 0.5 s, or
    ground liveliness lost                  TAKEOFF/HOVER/TRACK/COAST → HOLD
    reference older than 5 s                any airborne mode but DESCEND → LAND (in place)
    state estimate older than 0.2 s         any airborne mode → DESCEND (attitude hold, slow blind descent)
    state estimate fresh again              DESCEND → HOLD
    resume command, with fresh reference,
    fresh state and the ground alive        HOLD (or a watchdog LAND still airborne) → TRACK / HOVER
"""

from __future__ import annotations

from dataclasses import dataclass

from drone_link.wire.messages import Cause, Command, Mode, Outcome

AIRBORNE = (Mode.TAKEOFF, Mode.HOVER, Mode.TRACK, Mode.COAST, Mode.HOLD, Mode.LAND, Mode.DESCEND)


@dataclass(frozen=True)
class WatchdogConfig:
    """Thresholds [s]. ``period`` is the control period (100 Hz)."""

    period: float = 0.01
    coast_periods: float = 3.0
    hold_after: float = 0.5
    land_after: float = 5.0
    state_stale_after: float = 0.2
    resume_max_ref_age: float = 0.1

    @property
    def coast_after(self) -> float:
        return self.coast_periods * self.period


@dataclass(frozen=True)
class Transition:
    """A mode change: ``cause`` is the code on the wire, ``text`` the sentence for people."""

    t: float
    from_mode: Mode
    to_mode: Mode
    cause: Cause
    text: str


class Watchdog:
    """Holds the current mode and why the vehicle is in it."""

    def __init__(self, config: WatchdogConfig | None = None, mode: Mode = Mode.LANDED) -> None:
        self.config = config or WatchdogConfig()
        self.mode = mode
        self.cause = Cause.NONE
        self.cause_text = "start"
        self.watchdog_landing = False  # LAND entered by the watchdog (resumable while airborne)

    def _go(self, t: float, to: Mode, cause: Cause, text: str) -> list[Transition]:
        if to is self.mode:
            return []
        tr = Transition(t, self.mode, to, cause, text)
        self.mode, self.cause, self.cause_text = to, cause, text
        return [tr]

    def force(self, t: float, to: Mode, cause: Cause, text: str) -> list[Transition]:
        """Enter a mode for a reason the node found itself (geofence breach, touchdown, solver trouble)."""
        if to is Mode.LAND:
            self.watchdog_landing = True
        return self._go(t, to, cause, text)

    def step(self, t: float, *, ref_age: float, state_age: float, ground_alive: bool, follow: bool,
             takeoff_done: bool = False, touched_down: bool = False) -> list[Transition]:
        """One period of the chain. ``ref_age``/``state_age`` may be ``inf`` (never received)."""
        c, m = self.config, self.mode
        if m is Mode.LANDED:
            return []
        if state_age > c.state_stale_after:
            if m is Mode.DESCEND:
                return self._go(t, Mode.LANDED, Cause.TOUCHED_DOWN_BLIND, "touched down blind") if touched_down else []
            return self._go(t, Mode.DESCEND, Cause.STATE_STALE,
                            f"state estimate {state_age:.2f} s old (> {c.state_stale_after} s): "
                            "attitude hold, slow descent")
        if m is Mode.DESCEND:
            if touched_down:
                return self._go(t, Mode.LANDED, Cause.TOUCHED_DOWN, "touched down")
            return self._go(t, Mode.HOLD, Cause.STATE_FRESH, "state estimate fresh again: holding, waiting for resume")
        if m is Mode.LAND:
            return self._go(t, Mode.LANDED, Cause.TOUCHED_DOWN, "touched down") if touched_down else []
        if ref_age > c.land_after:
            self.watchdog_landing = True
            return self._go(t, Mode.LAND, Cause.NO_REFERENCE_LANDING,
                            f"no reference for {c.land_after:.0f} s: landing in place")
        if m is Mode.HOLD:
            return []
        if not ground_alive:
            return self._go(t, Mode.HOLD, Cause.GROUND_LOST, "ground liveliness lost: holding position")
        if ref_age > c.hold_after:
            return self._go(t, Mode.HOLD, Cause.REFERENCE_LOST,
                            f"reference {ref_age:.2f} s old (> {c.hold_after} s): holding position")
        if m is Mode.TRACK:
            if ref_age > c.coast_after:
                return self._go(t, Mode.COAST, Cause.REFERENCE_LATE,
                                f"reference {ref_age * 1e3:.0f} ms old: flying the rest of the last horizon")
            if not follow:
                return self._go(t, Mode.HOVER, Cause.LEG_CLEARED, "ground cleared the leg")
        elif m is Mode.COAST:
            if ref_age <= c.coast_after:
                return self._go(t, Mode.TRACK if follow else Mode.HOVER, Cause.REFERENCE_FRESH, "reference fresh again")
        elif m is Mode.HOVER:
            if follow and ref_age <= c.coast_after:
                return self._go(t, Mode.TRACK, Cause.LEG_STARTED, "leg started")
        elif m is Mode.TAKEOFF:
            if takeoff_done:
                return self._go(t, Mode.HOVER, Cause.TAKEOFF_DONE, "take-off altitude reached")
        return []

    def command(self, t: float, command: Command, *, ref_age: float, state_age: float, ground_alive: bool,
                follow: bool) -> tuple[Outcome, str, list[Transition]]:
        """Apply a command; returns (outcome, reason, transitions)."""
        c, m = self.config, self.mode
        refused = Outcome.REFUSED_IN_MODE
        if command is Command.TAKEOFF:
            if m is not Mode.LANDED:
                return refused, f"already airborne ({m.label})", []
            if state_age > c.state_stale_after:
                return Outcome.NO_STATE, "no fresh state estimate (motion capture): cannot take off", []
            self.watchdog_landing = False
            return Outcome.ACCEPTED, "taking off", self._go(t, Mode.TAKEOFF, Cause.TAKEOFF_COMMANDED,
                                                             "take-off commanded")
        if command is Command.LAND:
            if m is Mode.LANDED:
                return refused, "already landed", []
            if m is Mode.DESCEND:
                return refused, "descending blind (state stale); the vehicle lands on its own", []
            self.watchdog_landing = False
            return Outcome.ACCEPTED, "landing in place", self._go(t, Mode.LAND, Cause.LAND_COMMANDED, "land commanded")
        if command is Command.ABORT:
            if m is Mode.LANDED:
                return Outcome.ACCEPTED, "already landed; leg discarded", []
            if m is Mode.DESCEND:
                return Outcome.ACCEPTED, "descending blind; leg discarded", []
            self.watchdog_landing = False
            return Outcome.ACCEPTED, "leg aborted; landing in place", self._go(t, Mode.LAND, Cause.ABORT_COMMANDED,
                                                                                "abort commanded")
        if command is Command.HOLD:
            if m in (Mode.LANDED, Mode.LAND, Mode.DESCEND, Mode.TAKEOFF):
                return refused, f"cannot hold while {m.label}", []
            return Outcome.ACCEPTED, "holding position", self._go(t, Mode.HOLD, Cause.HOLD_COMMANDED, "hold commanded")
        if command is Command.RESUME:
            resumable = m is Mode.HOLD or (m is Mode.LAND and self.watchdog_landing)
            if not resumable:
                return refused, f"nothing to resume in mode {m.label}", []
            if state_age > c.state_stale_after:
                return Outcome.NO_STATE, f"state estimate {state_age:.2f} s old: wait for motion capture", []
            if not ground_alive:
                return Outcome.NO_GROUND, "ground liveliness not seen", []
            if ref_age > c.resume_max_ref_age:
                return Outcome.STALE_REFERENCE, f"reference {ref_age:.2f} s old: stream references before resuming", []
            self.watchdog_landing = False
            to = Mode.TRACK if follow else Mode.HOVER
            return Outcome.ACCEPTED, f"resuming ({to.label})", self._go(t, to, Cause.RESUME_COMMANDED,
                                                                         "resume commanded")
        return Outcome.UNKNOWN_COMMAND, f"unknown command {command!r}; known: takeoff, land, hold, abort, resume", []
