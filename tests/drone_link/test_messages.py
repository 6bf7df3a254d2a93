"""Wire format: round trips and every rejection reason."""

import math
import struct
import zlib

import numpy as np
import pytest

from control.quadrotor import hover_state
from drone_link.wire.messages import (
    MAX_PATH_POINTS,
    CommandMsg,
    Encoder,
    EventCode,
    EventMsg,
    MessageError,
    Mode,
    MsgType,
    PathMsg,
    RefFlags,
    RefMsg,
    Reject,
    ReplyMsg,
    StateFlags,
    StateMsg,
    StreamGuard,
    decode,
)


def _state(x=None):
    return StateMsg(t=1.25, x=hover_state((0.1, -0.2, 1.0)) if x is None else x, mode=Mode.TRACK,
                    flags=StateFlags.AIRBORNE | StateFlags.LOCKSTEP, leg_id=3, progress=0.5, ref_seq=41,
                    ref_stamp=1.24, solve_ms=1.5, escapes=2)


def _reseal(raw: bytes) -> bytes:
    """Recompute the CRC of a tampered message (so the check under test is the one that fires)."""
    body = raw[:-4]
    return body + struct.pack("<I", zlib.crc32(body))


def test_round_trip_every_type():
    enc = Encoder(epoch=7)
    bodies = [RefMsg(2, 1.5, RefFlags.FOLLOW), _state(), EventMsg(3.0, EventCode.TRANSITION, Mode.TRACK, Mode.HOLD,
              "référence 0.5 s old"), CommandMsg(1.25), CommandMsg(None), ReplyMsg(False, Mode.HOLD, "why not"),
              PathMsg(5, np.array([[0, 0, 1], [1.0, 0.5, 1.2]]))]
    for i, b in enumerate(bodies):
        m = decode(enc.encode(b, stamp=10.0 + i))
        assert m.header.epoch == 7 and m.header.stamp == 10.0 + i
        if isinstance(b, StateMsg):
            assert np.array_equal(m.body.x, b.x) and m.body.mode is Mode.TRACK and m.body.escapes == 2
            assert m.body.flags & StateFlags.LOCKSTEP
        elif isinstance(b, PathMsg):
            assert np.allclose(m.body.points, b.points, atol=1e-6) and m.body.leg_id == 5
        elif isinstance(b, RefMsg):
            assert m.body == RefMsg(2, 1.5, RefFlags.FOLLOW)
        else:
            assert m.body == b
    # one sequence per message type
    assert decode(enc.encode(RefMsg(2, 1.0, RefFlags(0)), 0.0)).header.seq == 2


def test_every_combination_of_state_flags_survives_the_wire():
    """The node builds its flags as int bits (``state_flags``, cheaper than IntFlag operators at 100 Hz): each
    combination comes back as the same StateFlags member, bits no flag defines are dropped."""
    from drone_link.wire.messages import state_flags

    enc = Encoder()
    every = [StateFlags(0)]
    for f in StateFlags:
        every += [g | f for g in every]
    assert len(every) == 2 ** len(StateFlags)
    for flags in every:
        assert state_flags(int(flags)) is flags
        body = decode(enc.encode(StateMsg(1.0, hover_state(), Mode.TRACK, state_flags(int(flags)), 1, 0.0, 0, 0.0,
                                          0.0), 1.0)).body
        assert body.flags == flags and isinstance(body.flags, StateFlags)
    assert state_flags(int(StateFlags.AIRBORNE) | 1 << 12) is StateFlags.AIRBORNE


def test_state_is_compact():
    assert len(Encoder().encode(_state(), 0.0)) == 22 + 140 + 4
    assert len(Encoder().encode(RefMsg(1, 1.0, RefFlags.FOLLOW), 0.0)) == 22 + 9 + 4


@pytest.mark.parametrize("payload, reason", [
    (b"", Reject.MALFORMED),
    (b"garbage" * 3, Reject.MALFORMED),
    (bytes(range(256)) * 40, Reject.OVERSIZED),
])
def test_garbage_is_rejected(payload, reason):
    with pytest.raises(MessageError) as e:
        decode(payload)
    assert e.value.reason is reason


def test_each_check_fires():
    enc = Encoder()
    good = enc.encode(RefMsg(1, 1.0, RefFlags.FOLLOW), 1.0)
    # corrupted byte -> CRC
    bad = bytearray(good)
    bad[25] ^= 0xFF
    with pytest.raises(MessageError, match="CRC") as e:
        decode(bytes(bad))
    assert e.value.reason is Reject.MALFORMED
    # wrong version
    v = bytearray(good)
    v[2] = 9
    with pytest.raises(MessageError) as e:
        decode(_reseal(bytes(v)))
    assert e.value.reason is Reject.WRONG_VERSION
    # wrong type for the key
    with pytest.raises(MessageError) as e:
        decode(good, MsgType.STATE)
    assert e.value.reason is Reject.WRONG_TYPE
    # NaN in the body, in the header stamp, in a state
    with pytest.raises(MessageError) as e:
        decode(enc.encode(RefMsg(1, math.nan, RefFlags.FOLLOW), 1.0))
    assert e.value.reason is Reject.NON_FINITE
    with pytest.raises(MessageError) as e:
        decode(enc.encode(RefMsg(1, 1.0, RefFlags.FOLLOW), math.inf))
    assert e.value.reason is Reject.NON_FINITE
    x = hover_state()
    x[4] = np.inf
    with pytest.raises(MessageError) as e:
        decode(enc.encode(_state(x), 1.0))
    assert e.value.reason is Reject.NON_FINITE
    # implausible quaternion
    x = hover_state()
    x[6:10] = 0
    with pytest.raises(MessageError, match="quaternion"):
        decode(enc.encode(_state(x), 1.0))
    # an unknown message type, unknown REF flag bits, an unknown mode, a finite quaternion whose norm overflows
    t = bytearray(good)
    t[3] = 42  # the type byte after magic and version
    with pytest.raises(MessageError, match="unknown message type 42") as e:
        decode(_reseal(bytes(t)))
    assert e.value.reason is Reject.MALFORMED
    f = bytearray(good)
    f[22 + 8] = 0x6  # REF body: leg (4), s_auth (4), flags (1)
    with pytest.raises(MessageError, match="unknown flag bits 0x6"):
        decode(_reseal(bytes(f)))
    s = bytearray(enc.encode(_state(), 1.0))
    s[22 + 8 + 13 * 8] = 99  # STATE body: t, x (13 doubles), mode
    with pytest.raises(MessageError, match="unknown mode 99"):
        decode(_reseal(bytes(s)))
    x = hover_state()
    x[6] = 1e308
    with pytest.raises(MessageError, match="quaternion norm inf"):
        decode(enc.encode(_state(x), 1.0))
    # truncated body with a consistent length field and CRC
    trunc = bytearray(good[:-5])
    trunc[20:22] = struct.pack("<H", len(trunc) - 22)
    with pytest.raises(MessageError) as e:
        decode(_reseal(bytes(trunc) + b"\0\0\0\0"))
    assert e.value.reason is Reject.MALFORMED
    # a path that is too long cannot even be encoded
    with pytest.raises(MessageError) as e:
        enc.encode(PathMsg(1, np.zeros((MAX_PATH_POINTS + 1, 3))), 0.0)
    assert e.value.reason is Reject.OVERSIZED


def test_stream_guard_orders_and_ages():
    enc = Encoder()
    g = StreamGuard(max_age=0.03)
    m1 = decode(enc.encode(RefMsg(1, 1, RefFlags(0)), 100.0))   # sender clock 100 s, receiver 5 s
    m2 = decode(enc.encode(RefMsg(1, 1, RefFlags(0)), 100.01))
    m3 = decode(enc.encode(RefMsg(1, 1, RefFlags(0)), 100.02))
    g.check(m1.header, 5.000)
    g.check(m2.header, 5.011)
    with pytest.raises(MessageError) as e:       # replay
        g.check(m2.header, 5.012)
    assert e.value.reason is Reject.OUT_OF_ORDER
    with pytest.raises(MessageError) as e:       # 0.2 s late
        g.check(m3.header, 5.22)
    assert e.value.reason is Reject.STALE
    # a restarted sender (new epoch) is accepted from seq 1
    m_new = decode(Encoder().encode(RefMsg(1, 1, RefFlags(0)), 0.0))
    g.check(m_new.header, 6.0)


def test_stream_guard_tracks_several_senders_and_catches_old_epoch_replays():
    g = StreamGuard(max_age=1.0)
    a, b = Encoder(), Encoder()
    a1, a2 = (decode(a.encode(CommandMsg(None), 0.0)) for _ in range(2))
    b1 = decode(b.encode(CommandMsg(None), 0.0))
    g.check(a1.header, 0.0)
    g.check(b1.header, 0.0)      # a second commander (dashboard) interleaves: fine
    g.check(a2.header, 0.0)
    with pytest.raises(MessageError) as e:
        g.check(a1.header, 0.0)  # replay from the first sender after the switch
    assert e.value.reason is Reject.OUT_OF_ORDER



def test_a_reject_counter_sums_while_another_thread_adds_reasons():
    """The node's loop sums its counters while zenoh's threads add new reasons to them (it once died of "dictionary
    changed size during iteration")."""
    import sys
    import threading

    from drone_link.wire.messages import MessageError, Reject, RejectCounter

    ctr = RejectCounter()
    done = threading.Event()
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # hand the GIL over as often as possible: the race needs a switch mid-iteration

    def add() -> None:
        for i in range(3000):  # a new key every time: the dict grows while it is summed
            ctr.counts[f"reason-{i}"] += 1
        done.set()

    th = threading.Thread(target=add)
    th.start()
    try:
        while not done.is_set():
            ctr.rejected
    finally:
        th.join()
        sys.setswitchinterval(old)
    ctr.reject(MessageError(Reject.STALE, "late"))
    assert ctr.rejected == sum(ctr.counts.values()) == 3001
