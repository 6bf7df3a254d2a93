"""The mode machine on synthetic ages: each link of the chain and the resume rules."""

import math

from drone_link.messages import Mode
from drone_link.watchdog import Watchdog, WatchdogConfig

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
    ok, why, trs = wd.command(0.04, "resume", **FRESH)
    assert ok and wd.mode is Mode.TRACK, why


def test_ground_liveliness_lost_holds_at_once():
    wd = Watchdog(WatchdogConfig(), Mode.TRACK)
    trs = wd.step(0.0, **dict(FRESH, ground_alive=False))
    assert trs[0].to_mode is Mode.HOLD and "liveliness" in trs[0].cause
    ok, why, _ = wd.command(0.1, "resume", **dict(FRESH, ground_alive=False))
    assert not ok and "liveliness" in why


def test_stale_state_descends_then_holds_until_resume():
    wd = Watchdog(WatchdogConfig(), Mode.TRACK)
    trs = run(wd, 0.0, 0.5, state_age=0.0)
    assert [t.to_mode for t in trs] == [Mode.DESCEND] and 0.2 <= trs[0].t <= 0.22
    ok, why, _ = wd.command(0.5, "resume", **dict(FRESH, state_age=0.5))
    assert not ok and wd.mode is Mode.DESCEND
    assert [t.to_mode for t in wd.step(0.6, **FRESH)] == [Mode.HOLD]
    ok, why, _ = wd.command(0.7, "resume", **dict(FRESH, ref_age=0.3))
    assert not ok and "reference" in why                                # resume needs fresh references too
    ok, _, _ = wd.command(0.8, "resume", **FRESH)
    assert ok and wd.mode is Mode.TRACK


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
    ok, _, _ = wd.command(0.1, "resume", **FRESH)
    assert ok and wd.mode is Mode.TRACK
    ok, _, _ = wd.command(0.2, "land", **FRESH)
    assert ok and wd.mode is Mode.LAND
    ok, why, _ = wd.command(0.3, "resume", **FRESH)
    assert not ok and "nothing to resume" in why


def test_commands_reply_with_reasons():
    wd = Watchdog(WatchdogConfig(), Mode.LANDED)
    assert wd.step(0.0, **dict(FRESH, ref_age=math.inf)) == []          # the chain is off on the floor
    ok, why, _ = wd.command(0.0, "hold", **FRESH)
    assert not ok and "landed" in why
    ok, why, _ = wd.command(0.0, "takeoff", **dict(FRESH, state_age=1.0))
    assert not ok and "state" in why
    ok, _, _ = wd.command(0.0, "takeoff", **FRESH)
    assert ok and wd.mode is Mode.TAKEOFF
    ok, why, _ = wd.command(0.1, "takeoff", **FRESH)
    assert not ok and "airborne" in why
    assert [t.to_mode for t in wd.step(1.0, **FRESH, takeoff_done=True)] == [Mode.HOVER]
    assert [t.to_mode for t in wd.step(1.01, **FRESH)] == [Mode.TRACK]  # a leg is being streamed
    ok, why, _ = wd.command(1.1, "dance", **FRESH)
    assert not ok and "unknown" in why
    ok, _, _ = wd.command(1.2, "abort", **FRESH)
    assert ok and wd.mode is Mode.LAND
    assert [t.to_mode for t in wd.step(2.0, **FRESH, touched_down=True)] == [Mode.LANDED]
