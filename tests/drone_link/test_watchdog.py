"""The mode machine on synthetic ages: each link of the chain and the resume rules."""

import math

from drone_link.onboard.watchdog import Watchdog, WatchdogConfig
from drone_link.wire.messages import Cause, Command, Mode, Outcome

FRESH = dict(ref_age=0.01, state_age=0.01, ground_alive=True, follow=True)


def run(wd, t0, t1, **ages):
    """Step every 10 ms with ages growing from their given value; returns the transitions."""
    out = []
    base = dict(FRESH, **ages)
    grow = {k for k in ("ref_age", "state_age") if k in ages}
    t = t0
    while t < t1:
        a = {k: (base[k] + (t - t0) if k in grow else base[k]) for k in base}
        out += wd.step(t, **a)
        t += 0.01
    return out


def test_reference_chain_coast_hold_land():
    wd = Watchdog(WatchdogConfig(), Mode.TRACK)
    trs = run(wd, 0.0, 6.0, ref_age=0.0)
    modes = [tr.to_mode for tr in trs]
    assert modes == [Mode.COAST, Mode.HOLD, Mode.LAND]
    assert 0.03 <= trs[0].t <= 0.05 and 0.49 <= trs[1].t <= 0.52 and 4.99 <= trs[2].t <= 5.02


def test_coast_recovers_by_itself_but_hold_needs_resume():
    wd = Watchdog(WatchdogConfig(), Mode.TRACK)
    assert [t.to_mode for t in wd.step(0.0, **dict(FRESH, ref_age=0.05))] == [Mode.COAST]
    assert [t.to_mode for t in wd.step(0.01, **FRESH)] == [Mode.TRACK]
    wd.step(0.02, **dict(FRESH, ref_age=0.6))
    assert wd.mode is Mode.HOLD
    assert wd.step(0.03, **FRESH) == [] and wd.mode is Mode.HOLD       # fresh data alone does not resume
    outcome, why, trs = wd.command(0.04, Command.RESUME, **FRESH)
    assert outcome is Outcome.ACCEPTED and wd.mode is Mode.TRACK, why


def test_ground_liveliness_lost_holds_at_once():
    wd = Watchdog(WatchdogConfig(), Mode.TRACK)
    trs = wd.step(0.0, **dict(FRESH, ground_alive=False))
    assert trs[0].to_mode is Mode.HOLD and trs[0].cause is Cause.GROUND_LOST and "liveliness" in trs[0].text
    outcome, why, _ = wd.command(0.1, Command.RESUME, **dict(FRESH, ground_alive=False))
    assert outcome is Outcome.NO_GROUND and "liveliness" in why


def test_stale_state_descends_then_holds_until_resume():
    wd = Watchdog(WatchdogConfig(), Mode.TRACK)
    trs = run(wd, 0.0, 0.5, state_age=0.0)
    assert [t.to_mode for t in trs] == [Mode.DESCEND] and 0.2 <= trs[0].t <= 0.22
    outcome, why, _ = wd.command(0.5, Command.RESUME, **dict(FRESH, state_age=0.5))
    assert outcome is not Outcome.ACCEPTED and wd.mode is Mode.DESCEND
    assert [t.to_mode for t in wd.step(0.6, **FRESH)] == [Mode.HOLD]
    outcome, why, _ = wd.command(0.7, Command.RESUME, **dict(FRESH, ref_age=0.3))
    assert outcome is Outcome.STALE_REFERENCE and "reference" in why                                # resume needs fresh references too
    outcome, _, _ = wd.command(0.8, Command.RESUME, **FRESH)
    assert outcome is Outcome.ACCEPTED and wd.mode is Mode.TRACK


def test_blind_descent_ends_landed():
    wd = Watchdog(WatchdogConfig(), Mode.HOVER)
    wd.step(0.0, **dict(FRESH, state_age=1.0))
    assert wd.mode is Mode.DESCEND
    wd.step(5.0, **dict(FRESH, state_age=6.0), touched_down=True)
    assert wd.mode is Mode.LANDED


def test_watchdog_landing_is_resumable_commanded_landing_is_not():
    wd = Watchdog(WatchdogConfig(), Mode.HOLD)
    wd.step(0.0, **dict(FRESH, ref_age=5.5))
    assert wd.mode is Mode.LAND
    outcome, _, _ = wd.command(0.1, Command.RESUME, **FRESH)
    assert outcome is Outcome.ACCEPTED and wd.mode is Mode.TRACK
    outcome, _, _ = wd.command(0.2, Command.LAND, **FRESH)
    assert outcome is Outcome.ACCEPTED and wd.mode is Mode.LAND
    outcome, why, _ = wd.command(0.3, Command.RESUME, **FRESH)
    assert outcome is Outcome.REFUSED_IN_MODE and "nothing to resume" in why


def test_commands_reply_with_reasons():
    wd = Watchdog(WatchdogConfig(), Mode.LANDED)
    assert wd.step(0.0, **dict(FRESH, ref_age=math.inf)) == []          # the chain is off on the floor
    outcome, why, _ = wd.command(0.0, Command.HOLD, **FRESH)
    assert outcome is not Outcome.ACCEPTED and "landed" in why
    outcome, why, _ = wd.command(0.0, Command.TAKEOFF, **dict(FRESH, state_age=1.0))
    assert outcome is Outcome.NO_STATE and "state" in why
    outcome, _, _ = wd.command(0.0, Command.TAKEOFF, **FRESH)
    assert outcome is Outcome.ACCEPTED and wd.mode is Mode.TAKEOFF
    outcome, why, _ = wd.command(0.1, Command.TAKEOFF, **FRESH)
    assert outcome is not Outcome.ACCEPTED and "airborne" in why
    assert [t.to_mode for t in wd.step(1.0, **FRESH, takeoff_done=True)] == [Mode.HOVER]
    assert [t.to_mode for t in wd.step(1.01, **FRESH)] == [Mode.TRACK]  # a leg is being streamed
    outcome, why, _ = wd.command(1.1, Command.NONE, **FRESH)
    assert outcome is Outcome.UNKNOWN_COMMAND and "unknown" in why
    outcome, _, _ = wd.command(1.2, Command.ABORT, **FRESH)
    assert outcome is Outcome.ACCEPTED and wd.mode is Mode.LAND
    assert [t.to_mode for t in wd.step(2.0, **FRESH, touched_down=True)] == [Mode.LANDED]


def test_every_transition_names_its_cause_as_a_code():
    wd = Watchdog(WatchdogConfig(), Mode.TRACK)
    causes = [tr.cause for tr in run(wd, 0.0, 6.0, ref_age=0.0)]
    assert causes == [Cause.REFERENCE_LATE, Cause.REFERENCE_LOST, Cause.NO_REFERENCE_LANDING]
    assert all(c.failsafe for c in causes[1:]) and not Cause.HOLD_COMMANDED.failsafe
    _, _, trs = wd.command(6.0, Command.RESUME, **FRESH)
    assert [tr.cause for tr in trs] == [Cause.RESUME_COMMANDED]
