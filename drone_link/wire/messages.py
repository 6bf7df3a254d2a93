"""Compact typed binary messages of the drone link, with strict validation.

Every message is one zenoh payload (little-endian, ``struct``-packed)::

    offset  size  field
    0       2     magic  b"AD"
    2       1     version (WIRE_VERSION = 1)
    3       1     type (MsgType)
    4       4     epoch   u32  random per sender session; a new epoch restarts the sequence check
    8       4     seq     u32  +1 per message of this type from this sender
    12      8     stamp   f64  sender's clock [s] (monotonic; simulated time in sim-clock mode)
    20      2     body length n
    22      n     body (per type, below)
    22+n    4     CRC-32 of bytes 0 … 22+n

Bodies (f32 where centimetre precision is plenty, f64 for the state):

    REF    leg_id u32, s_auth f32 [m], flags u8 (RefFlags)                                          9 B
    STATE  t f64, x 13×f64, mode u8, flags u8 (StateFlags), leg_id u32, progress f32 [m],
           ref_seq u32, ref_stamp f64, solve_ms f32, escapes u16 (NMPC re-routes this leg)        140 B
    EVENT  t f64, code u8 (EventCode), from_mode u8, to_mode u8, cause u8 (Cause, of a transition),
           command u8 (Command, of a command or path event), outcome u8 (Outcome), text (u16 + UTF-8, ≤ 240 B)
    CMD    has_arg u8, arg f32 (e.g. take-off altitude [m])
    REPLY  outcome u8 (Outcome), mode u8, reason (u16 length + UTF-8, ≤ 240 B)
    PATH   leg_id u32, n u16, n × (x, y, z) f32 [m], 1 ≤ n ≤ MAX_PATH_POINTS

Every outcome that crosses the link is a code (:class:`Outcome` of a command or path, :class:`Cause` of a mode
change); the texts beside them are for people and are never parsed.

``decode`` never raises anything but :class:`MessageError`, whose ``reason`` is one of :class:`Reject`;
:class:`StreamGuard` adds the per-stream checks (stale, out of order). Receivers go through :func:`receive`, which
counts every rejection in a :class:`RejectCounter` and carries on.
"""

from __future__ import annotations

import enum
import functools
import math
import operator
import os
import struct
import threading
import zlib
from collections import Counter, OrderedDict
from dataclasses import dataclass

import numpy as np

from world.validation import clean_text

MAGIC = b"AD"
WIRE_VERSION = 2
MAX_PATH_POINTS = 256
MAX_TEXT = 240
MAX_MESSAGE_BYTES = 22 + 6 + 12 * MAX_PATH_POINTS + 4  # the largest valid message (a full PATH)

_HEADER = struct.Struct("<2sBBIIdH")
_CRC = struct.Struct("<I")
_REF = struct.Struct("<IfB")
_STATE = struct.Struct("<d13dBBIfIdfH")
_EVENT = struct.Struct("<dBBBBBBH")
_CMD = struct.Struct("<Bf")
_REPLY = struct.Struct("<BBH")
_PATH = struct.Struct("<IH")


class MsgType(enum.IntEnum):
    REF = 1
    STATE = 2
    EVENT = 3
    CMD = 4
    REPLY = 5
    PATH = 6


class Reject(str, enum.Enum):
    """Why a received message was dropped (the keys of :class:`RejectCounter`)."""

    MALFORMED = "malformed"            # bad magic, length, CRC, enum value, text, implausible field
    WRONG_VERSION = "wrong_version"
    WRONG_TYPE = "wrong_type"          # a valid message on a key that carries another type
    OVERSIZED = "oversized"
    NON_FINITE = "non_finite"          # NaN / inf in a numeric field
    STALE = "stale"                    # older than the stream's max age on arrival
    OUT_OF_ORDER = "out_of_order"      # sequence number not above the last accepted one (or duplicate)
    OUTSIDE_GEOFENCE = "outside_geofence"


class MessageError(ValueError):
    """A payload that was rejected; ``reason`` says which check failed, the message says how."""

    def __init__(self, reason: Reject, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


class Mode(enum.IntEnum):
    """Onboard flight / watchdog modes (see docs/link.md for the transition table)."""

    LANDED = 0      # on the floor, motors idle; accepts takeoff
    TAKEOFF = 1     # climbing to the take-off altitude
    HOVER = 2       # airborne, holding position, no leg to fly; a path reference starts TRACK
    TRACK = 3       # flying the streamed leg
    COAST = 4       # reference older than 3 periods: flying on to the end of the last authorised horizon
    HOLD = 5        # failsafe / commanded hold: position hold; leaves only on resume (or land)
    LAND = 6        # landing in place
    DESCEND = 7     # state estimate stale: attitude hold with slow blind descent

    @property
    def label(self) -> str:
        return self.name.lower()


class RefFlags(enum.IntFlag):
    FOLLOW = 1      # fly path ``leg_id`` (else: hover where you are)


class StateFlags(enum.IntFlag):
    LOCKSTEP = 1    # the node runs on the simulated clock, one step per reference
    AIRBORNE = 2
    COLLIDED = 4    # the simulated vehicle has touched an obstacle (sim only)
    STALLED = 8     # the NMPC reports stalled progress
    SOLVER_FAIL = 16
    STATE_STALE = 32
    REPEAT = 64     # a simulated-clock node waiting for the ground repeats its last state (same t): a heartbeat


class EventCode(enum.IntEnum):
    TRANSITION = 1  # mode change (from_mode → to_mode); cause = why
    COMMAND = 2     # a command was answered; command, outcome
    REJECT = 3      # summary of rejected messages, text = counts
    INFO = 4
    PATH = 5        # a path was answered; outcome

    @property
    def label(self) -> str:
        return self.name.lower()


class Command(enum.IntEnum):
    """The commands of the ``cmd/<name>`` queryables (``label`` is the key's name)."""

    NONE = 0        # (an event that is not about a command)
    TAKEOFF = 1
    LAND = 2
    HOLD = 3
    ABORT = 4
    RESUME = 5
    PATH = 6

    @property
    def label(self) -> str:
        return self.name.lower()


class Outcome(enum.IntEnum):
    """What the node made of a command or a path: the code the ground acts on (the reply's text says more)."""

    ACCEPTED = 0
    REFUSED_IN_MODE = 1     # not possible in the current mode (already airborne, nothing to resume, ...)
    NO_STATE = 2            # no fresh state estimate (motion capture)
    NO_GROUND = 3           # resume without the ground's liveliness
    STALE_REFERENCE = 4     # resume before references stream again
    UNKNOWN_COMMAND = 5
    REJECTED_MESSAGE = 6    # the query's payload failed a check (malformed, stale, replayed, ...)
    OUTSIDE_GEOFENCE = 7    # a path leaving the geofence
    BAD_PATH = 8            # a path that is not a usable polyline
    ARMING_BUSY = 9         # a take-off while the flight controller is still arming for another
    ARMING_FAILED = 10      # the flight controller would not arm
    NO_REPLY = 11           # (ground only: no node answered; never on the wire)
    TOO_CLOSE = 12          # resume while another drone of the fleet is closer than the minimum separation

    @property
    def label(self) -> str:
        return self.name.lower()


class Cause(enum.IntEnum):
    """Why the mode changed (the cause of a TRANSITION event)."""

    NONE = 0
    TAKEOFF_COMMANDED = 1
    TAKEOFF_DONE = 2
    LAND_COMMANDED = 3
    ABORT_COMMANDED = 4
    HOLD_COMMANDED = 5        # an operator's hold: theirs to end, never auto-resumed
    RESUME_COMMANDED = 6
    LEG_STARTED = 7
    LEG_CLEARED = 8
    REFERENCE_LATE = 9        # TRACK -> COAST
    REFERENCE_FRESH = 10      # COAST -> TRACK / HOVER
    REFERENCE_LOST = 11       # -> HOLD
    NO_REFERENCE_LANDING = 12
    GROUND_LOST = 13          # -> HOLD
    STATE_STALE = 14          # -> DESCEND
    STATE_FRESH = 15          # DESCEND -> HOLD
    TOUCHED_DOWN = 16
    TOUCHED_DOWN_BLIND = 17
    GEOFENCE_BREACH = 18
    SEPARATION = 19           # another drone of the fleet closer than the minimum separation -> HOLD

    @property
    def label(self) -> str:
        return self.name.lower()

    @property
    def failsafe(self) -> bool:
        """A hold or landing the watchdog chain chose (the ground may ask to resume once the link is fresh)."""
        return self in _FAILSAFE_CAUSES


_FAILSAFE_CAUSES = frozenset({Cause.REFERENCE_LOST, Cause.NO_REFERENCE_LANDING, Cause.GROUND_LOST,
                              Cause.STATE_STALE, Cause.STATE_FRESH, Cause.GEOFENCE_BREACH, Cause.SEPARATION})


@dataclass(frozen=True, slots=True)
class Header:
    type: MsgType
    epoch: int
    seq: int
    stamp: float


@dataclass(frozen=True, slots=True)
class RefMsg:
    leg_id: int
    s_auth: float
    flags: RefFlags


@dataclass(frozen=True, slots=True)
class StateMsg:
    t: float
    x: np.ndarray  # (13,)
    mode: Mode
    flags: StateFlags
    leg_id: int
    progress: float
    ref_seq: int
    ref_stamp: float
    solve_ms: float
    escapes: int = 0


@dataclass(frozen=True, slots=True)
class EventMsg:
    t: float
    code: EventCode
    from_mode: Mode
    to_mode: Mode
    text: str
    cause: Cause = Cause.NONE
    command: Command = Command.NONE
    outcome: Outcome = Outcome.ACCEPTED


@dataclass(frozen=True, slots=True)
class CommandMsg:
    arg: float | None


@dataclass(frozen=True, slots=True)
class ReplyMsg:
    outcome: Outcome
    mode: Mode
    reason: str

    @property
    def accepted(self) -> bool:
        return self.outcome is Outcome.ACCEPTED


@dataclass(frozen=True, slots=True)
class PathMsg:
    leg_id: int
    points: np.ndarray  # (n, 3) float64


Body = RefMsg | StateMsg | EventMsg | CommandMsg | ReplyMsg | PathMsg


@dataclass(frozen=True, slots=True)
class Message:
    header: Header
    body: Body


# ---- encoding ------------------------------------------------------------------------------------------------

def new_epoch() -> int:
    return int.from_bytes(os.urandom(4), "little") or 1


def _text(s: str) -> bytes:
    b = s.encode("utf-8", "replace")[:MAX_TEXT]
    # never cut a multi-byte character in half
    return b.decode("utf-8", "ignore").encode("utf-8")


def _pack(mtype: MsgType, epoch: int, seq: int, stamp: float, body: bytes) -> bytes:
    head = _HEADER.pack(MAGIC, WIRE_VERSION, int(mtype), epoch & 0xFFFFFFFF, seq & 0xFFFFFFFF, float(stamp),
                        len(body))
    raw = head + body
    return raw + _CRC.pack(zlib.crc32(raw))


def encode_body(body: Body) -> tuple[MsgType, bytes]:
    if isinstance(body, RefMsg):
        return MsgType.REF, _REF.pack(body.leg_id, body.s_auth, int(body.flags))
    if isinstance(body, StateMsg):
        return MsgType.STATE, _STATE.pack(body.t, *np.asarray(body.x, float).reshape(13).tolist(), int(body.mode),
                                          int(body.flags), body.leg_id, body.progress, body.ref_seq & 0xFFFFFFFF,
                                          body.ref_stamp, body.solve_ms, min(int(body.escapes), 0xFFFF))
    if isinstance(body, EventMsg):
        t = _text(body.text)
        return MsgType.EVENT, _EVENT.pack(body.t, int(body.code), int(body.from_mode), int(body.to_mode),
                                          int(body.cause), int(body.command), int(body.outcome), len(t)) + t
    if isinstance(body, CommandMsg):
        has = body.arg is not None
        return MsgType.CMD, _CMD.pack(int(has), float(body.arg) if has else 0.0)
    if isinstance(body, ReplyMsg):
        r = _text(body.reason)
        return MsgType.REPLY, _REPLY.pack(int(body.outcome), int(body.mode), len(r)) + r
    if isinstance(body, PathMsg):
        pts = np.asarray(body.points, dtype="<f4").reshape(-1, 3)
        if not 1 <= len(pts) <= MAX_PATH_POINTS:
            raise MessageError(Reject.OVERSIZED, f"a path carries 1..{MAX_PATH_POINTS} points, got {len(pts)}; "
                                                 "resample the path (drone_link.ground.client.resample_path)")
        return MsgType.PATH, _PATH.pack(body.leg_id, len(pts)) + pts.tobytes()
    raise TypeError(f"not a link message body: {type(body).__name__}")


class Encoder:
    """Stamps and numbers the messages of one sender (one sequence per message type)."""

    def __init__(self, epoch: int | None = None) -> None:
        self.epoch = new_epoch() if epoch is None else epoch
        self._seq: dict[MsgType, int] = {}
        self._lock = threading.Lock()  # several threads publish (control loop, zenoh callbacks)

    def encode(self, body: Body, stamp: float) -> bytes:
        mtype, raw = encode_body(body)
        with self._lock:
            seq = self._seq.get(mtype, 0) + 1
            self._seq[mtype] = seq
        return _pack(mtype, self.epoch, seq, stamp, raw)

    def last_seq(self, mtype: MsgType) -> int:
        return self._seq.get(mtype, 0)


# ---- decoding ------------------------------------------------------------------------------------------------

def _finite(*values: float) -> bool:
    return all(map(math.isfinite, values))


# Wire values to enum members by table: an enum call runs the enum module's Python code, which costs ~100 µs when
# a message wakes an idle process (its caches cold); a dict lookup does not.
_MSG_TYPES = {int(m): m for m in MsgType}
_MODES = {int(m): m for m in Mode}
_EVENT_CODES = {int(m): m for m in EventCode}
_CAUSES = {int(m): m for m in Cause}
_COMMANDS = {int(m): m for m in Command}
_OUTCOMES = {int(m): m for m in Outcome if m is not Outcome.NO_REPLY}
_REF_FLAGS = {v: RefFlags(v) for v in range(int(RefFlags.FOLLOW) * 2)}
_STATE_FLAG_BITS = int(functools.reduce(operator.or_, StateFlags))  # every defined bit
_STATE_FLAGS = {v: StateFlags(v) for v in range(_STATE_FLAG_BITS + 1)}


def state_flags(bits: int) -> StateFlags:
    """The :class:`StateFlags` of an int of flag bits, by table (see above); bits no flag defines are dropped."""
    return _STATE_FLAGS[bits & _STATE_FLAG_BITS]


def _member(table: dict, v: int, what: str):
    m = table.get(v)
    if m is None:
        raise MessageError(Reject.MALFORMED, f"unknown {what} {v}")
    return m


def _mode(v: int) -> Mode:
    return _member(_MODES, v, "mode")


def _utf8(b: bytes) -> str:
    try:
        text = b.decode("utf-8")
    except UnicodeDecodeError:
        raise MessageError(Reject.MALFORMED, "text field is not UTF-8") from None
    # the text reaches mission events, logs and the dashboard: no ESC sequences, NUL or bidi overrides
    return clean_text(text)


def _ref(b: bytes) -> RefMsg:
    if len(b) != _REF.size:
        raise MessageError(Reject.MALFORMED, f"REF body has {len(b)} bytes, expected {_REF.size}")
    leg, s_auth, flags = _REF.unpack(b)
    if not _finite(s_auth):
        raise MessageError(Reject.NON_FINITE, "REF s_auth is NaN/inf")
    ref_flags = _REF_FLAGS.get(flags)
    if ref_flags is None:
        raise MessageError(Reject.MALFORMED, f"REF has unknown flag bits {flags:#x}")
    return RefMsg(leg, float(s_auth), ref_flags)


def _state(b: bytes) -> StateMsg:
    if len(b) != _STATE.size:
        raise MessageError(Reject.MALFORMED, f"STATE body has {len(b)} bytes, expected {_STATE.size}")
    # checked on the unpacked Python floats: numpy's per-call cost is paid ~10x over when a message wakes an
    # idle process (measured: 190 µs for this decode after 10 ms asleep, 21 µs back to back)
    v = _STATE.unpack(b)
    t = v[0]
    mode, flags, leg, prog, ref_seq, ref_stamp, solve_ms, escapes = v[14:]
    if not _finite(*v[:14], prog, ref_stamp, solve_ms):
        raise MessageError(Reject.NON_FINITE, "STATE has NaN/inf")
    qw, qx, qy, qz = v[7:11]
    qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)  # a finite 1e308 squares to inf: rejected below
    if not 0.9 < qn < 1.1:
        raise MessageError(Reject.MALFORMED, f"STATE quaternion norm {qn:.3f} is not ≈ 1")
    return StateMsg(t, np.array(v[1:14]), _mode(mode), state_flags(flags), leg, float(prog), ref_seq,
                    ref_stamp, float(solve_ms), escapes)


def _event(b: bytes) -> EventMsg:
    if len(b) < _EVENT.size:
        raise MessageError(Reject.MALFORMED, "EVENT body too short")
    t, code, fm, tm, cause, command, outcome, n = _EVENT.unpack_from(b)
    if len(b) != _EVENT.size + n or n > MAX_TEXT:
        raise MessageError(Reject.MALFORMED, "EVENT text length does not match the body")
    if not _finite(t):
        raise MessageError(Reject.NON_FINITE, "EVENT time is NaN/inf")
    return EventMsg(t, _member(_EVENT_CODES, code, "event code"), _mode(fm), _mode(tm), _utf8(b[_EVENT.size:]),
                    _member(_CAUSES, cause, "cause"), _member(_COMMANDS, command, "command"),
                    _member(_OUTCOMES, outcome, "outcome"))


def _command(b: bytes) -> CommandMsg:
    if len(b) != _CMD.size:
        raise MessageError(Reject.MALFORMED, f"CMD body has {len(b)} bytes, expected {_CMD.size}")
    has, arg = _CMD.unpack(b)
    if has not in (0, 1):
        raise MessageError(Reject.MALFORMED, "CMD has_arg must be 0 or 1")
    if has and not _finite(arg):
        raise MessageError(Reject.NON_FINITE, "CMD argument is NaN/inf")
    return CommandMsg(float(arg) if has else None)


def _reply(b: bytes) -> ReplyMsg:
    if len(b) < _REPLY.size:
        raise MessageError(Reject.MALFORMED, "REPLY body too short")
    outcome, mode, n = _REPLY.unpack_from(b)
    if len(b) != _REPLY.size + n:
        raise MessageError(Reject.MALFORMED, "REPLY body inconsistent")
    return ReplyMsg(_member(_OUTCOMES, outcome, "outcome"), _mode(mode), _utf8(b[_REPLY.size:]))


def _path(b: bytes) -> PathMsg:
    if len(b) < _PATH.size:
        raise MessageError(Reject.MALFORMED, "PATH body too short")
    leg, n = _PATH.unpack_from(b)
    if not 1 <= n <= MAX_PATH_POINTS:
        raise MessageError(Reject.OVERSIZED if n > MAX_PATH_POINTS else Reject.MALFORMED,
                           f"PATH has {n} points, allowed 1..{MAX_PATH_POINTS}")
    if len(b) != _PATH.size + 12 * n:
        raise MessageError(Reject.MALFORMED, "PATH length does not match its point count")
    pts = np.frombuffer(b, dtype="<f4", count=3 * n, offset=_PATH.size).reshape(n, 3).astype(float)
    if not np.all(np.isfinite(pts)):
        raise MessageError(Reject.NON_FINITE, "PATH has NaN/inf points")
    return PathMsg(leg, pts)


_BODY_DECODERS = {MsgType.REF: _ref, MsgType.STATE: _state, MsgType.EVENT: _event, MsgType.CMD: _command,
                  MsgType.REPLY: _reply, MsgType.PATH: _path}


def decode(payload: bytes | bytearray | memoryview, expect: MsgType | None = None) -> Message:
    """Parse and validate one payload. Raises only :class:`MessageError`."""
    try:
        b = bytes(payload)
    except Exception:  # noqa: BLE001 - anything that is not bytes-like is malformed, never a crash
        raise MessageError(Reject.MALFORMED, "payload is not bytes") from None
    if len(b) > MAX_MESSAGE_BYTES:
        raise MessageError(Reject.OVERSIZED, f"{len(b)} bytes > {MAX_MESSAGE_BYTES}")
    if len(b) < _HEADER.size + _CRC.size:
        raise MessageError(Reject.MALFORMED, f"{len(b)} bytes is shorter than a header")
    magic, version, mtype, epoch, seq, stamp, n = _HEADER.unpack_from(b)
    if magic != MAGIC:
        raise MessageError(Reject.MALFORMED, "bad magic (not a drone-link message)")
    if version != WIRE_VERSION:
        raise MessageError(Reject.WRONG_VERSION, f"wire version {version}, this node speaks {WIRE_VERSION}")
    if len(b) != _HEADER.size + n + _CRC.size:
        raise MessageError(Reject.MALFORMED, "length field does not match the payload size")
    (crc,) = _CRC.unpack_from(b, len(b) - _CRC.size)
    if crc != zlib.crc32(b[: len(b) - _CRC.size]):
        raise MessageError(Reject.MALFORMED, "CRC mismatch (corrupted payload)")
    mt = _MSG_TYPES.get(mtype)
    if mt is None:
        raise MessageError(Reject.MALFORMED, f"unknown message type {mtype}")
    if expect is not None and mt is not expect:
        raise MessageError(Reject.WRONG_TYPE, f"got {mt.name}, this key carries {expect.name}")
    if not math.isfinite(stamp):
        raise MessageError(Reject.NON_FINITE, "header stamp is NaN/inf")
    body = _BODY_DECODERS[mt](b[_HEADER.size: _HEADER.size + n])
    return Message(Header(mt, epoch, seq, stamp), body)


# ---- per-stream checks and counters ------------------------------------------------------------------------------

class RejectCounter:
    """Counts accepted and rejected messages by reason; thread-safe enough for counters (GIL)."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()

    def accept(self) -> None:
        self.counts["accepted"] += 1

    def reject(self, err: MessageError) -> None:
        self.counts[err.reason.value] += 1

    @property
    def rejected(self) -> int:
        # a copy first (one C call under the GIL): a receiver's thread may add a reason while the loop sums
        return sum(v for k, v in dict(self.counts).items() if k != "accepted")

    def as_dict(self) -> dict[str, int]:
        return dict(self.counts)


class StreamGuard:
    """Stale and out-of-order checks for one stream (one key; one or a few senders).

    Sender and receiver clocks need not agree: per sender epoch the guard keeps ``offset`` = the smallest
    (receive time − stamp) seen, i.e. clock offset + the fastest delivery, and calls a message stale when it
    arrived more than ``max_age`` seconds later than that. Sequence numbers are tracked per epoch (the last
    ``max_senders`` epochs), so a replay of an older session's messages is caught as well, and a restarted
    sender (new epoch) starts fresh.
    """

    def __init__(self, max_age: float, max_senders: int = 8) -> None:
        self.max_age = max_age
        self.max_senders = max_senders
        self._epochs: OrderedDict[int, list[float]] = OrderedDict()  # epoch -> [last_seq, offset]

    def check(self, header: Header, now: float) -> None:
        delay = now - header.stamp
        rec = self._epochs.get(header.epoch)
        if rec is None:
            rec = self._epochs[header.epoch] = [0, delay]
            while len(self._epochs) > self.max_senders:
                self._epochs.popitem(last=False)
        self._epochs.move_to_end(header.epoch)
        if header.seq <= rec[0]:
            raise MessageError(Reject.OUT_OF_ORDER, f"seq {header.seq} after {int(rec[0])}")
        rec[1] = min(rec[1], delay)
        if delay - rec[1] > self.max_age:
            raise MessageError(Reject.STALE, f"arrived {delay - rec[1]:.3f} s late (max {self.max_age:.3f} s)")
        rec[0] = header.seq


def receive(payload, expect: MsgType, counter: RejectCounter, guard: StreamGuard | None = None,
            now: float | None = None) -> Message | None:
    """Decode ``payload`` as a message of type ``expect``, run the stream's ``guard`` at receive time ``now`` (None:
    the message's own stamp, which checks order only) and count the outcome in ``counter``: the message, or None
    when it was rejected. Never raises: what a peer sends is counted, never a crash. Both sides of the link
    receive through this."""
    try:
        msg = decode(payload, expect)
        if guard is not None:
            guard.check(msg.header, msg.header.stamp if now is None else now)
    except MessageError as e:
        counter.reject(e)
        return None
    except Exception as e:  # noqa: BLE001 - never let a payload kill the receiver
        counter.reject(MessageError(Reject.MALFORMED, repr(e)))
        return None
    counter.accept()
    return msg
