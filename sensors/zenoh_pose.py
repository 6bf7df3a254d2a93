"""Motion-capture poses over zenoh: a publisher and a :class:`~sensors.base.PoseSource` that subscribes.

Key ``ad/v2/<drone_id>/mocap/<body>`` (``drone_link.wire.keys.Keys.mocap``), one payload per rigid body and frame.
Beyond loopback the session is the drone link's (mutual TLS): its access control lets the ground identity put
there and the drone's onboard identity receive (``drone_link/security.py``), so poses that steer the vehicle are
authenticated. Little-endian::

    offset  size  field
    0       2     magic b"AP"
    2       1     version (1)
    3       1     flags: bit 0 tracked
    4       4     epoch u32 (random per publisher; a new one restarts the sequence check)
    8       4     seq u32 (+1 per payload of this body from this publisher)
    12      8     stamp f64: capture time on the publisher's clock [s]
    20      24    position 3 × f64 [m], world ENU
    44      32    quaternion 4 × f64 (w, x, y, z), body to world
    76      1     name length n (1..64), then n bytes of the body's name (A-Z a-z 0-9 _ - .), = the key's last chunk
    77+n    4     CRC-32 of everything before it

Checks as on the link (``drone_link.wire.messages``): length, magic, version, CRC, finite numbers, a quaternion of
norm 1 ± 0.1 (normalised), the name matching the key, then per body a ``StreamGuard`` (stale: later than
``max_age_s`` beyond the fastest delivery seen; out of order / replayed). Every refusal is counted by reason.
``stamp_s`` of a received pose is this machine's ``time.monotonic()`` at arrival, like the NatNet client's.
"""

from __future__ import annotations

import re
import struct
import threading
import time
import zlib

import numpy as np

from drone_link.transport.session import STATE_QOS
from drone_link.wire.keys import Keys
from drone_link.wire.messages import Header, MessageError, MsgType, Reject, RejectCounter, StreamGuard, new_epoch
from sensors.base import RigidBodyPose

MAGIC = b"AP"
VERSION = 1
MAX_NAME = 64
_BODY = struct.Struct("<2sBBIId3d4dB")
_CRC = struct.Struct("<I")
_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


def check_body_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ValueError(f"rigid-body name {name!r} cannot be a key chunk: use 1-64 characters from A-Z a-z 0-9 _ - . "
                         "(rename the body in Motive / the motion-capture software)")
    return name


def encode_pose(pose: RigidBodyPose, epoch: int, seq: int) -> bytes:
    name = check_body_name(pose.name).encode()
    body = _BODY.pack(MAGIC, VERSION, 1 if pose.tracked else 0, epoch & 0xFFFFFFFF, seq & 0xFFFFFFFF,
                      float(pose.stamp_s), *np.asarray(pose.position, float), *np.asarray(pose.quaternion, float),
                      len(name)) + name
    return body + _CRC.pack(zlib.crc32(body))


def decode_pose(payload: bytes, key_body: str | None = None) -> tuple[Header, RigidBodyPose]:
    """(header for the stream checks, pose with the publisher's stamp); :class:`MessageError` otherwise."""
    if len(payload) > _BODY.size + MAX_NAME + _CRC.size:
        raise MessageError(Reject.OVERSIZED, f"{len(payload)} bytes")
    if len(payload) < _BODY.size + 1 + _CRC.size:
        raise MessageError(Reject.MALFORMED, f"{len(payload)} bytes is shorter than a pose")
    magic, version, flags, epoch, seq, stamp, *rest = _BODY.unpack_from(payload)
    if magic != MAGIC:
        raise MessageError(Reject.MALFORMED, "bad magic")
    if version != VERSION:
        raise MessageError(Reject.WRONG_VERSION, f"version {version}, this side reads {VERSION}")
    n = rest[-1]
    if _BODY.size + n + _CRC.size != len(payload):
        raise MessageError(Reject.MALFORMED, "name length disagrees with the payload")
    if _CRC.unpack_from(payload, len(payload) - 4)[0] != zlib.crc32(payload[:-4]):
        raise MessageError(Reject.MALFORMED, "CRC mismatch")
    values = np.array([stamp, *rest[:7]], float)
    if not np.isfinite(values).all():
        raise MessageError(Reject.NON_FINITE, "stamp, position or quaternion not finite")
    q = values[4:8]
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 0.1:
        raise MessageError(Reject.MALFORMED, f"quaternion norm {norm:.3f}")
    try:
        name = check_body_name(payload[_BODY.size:_BODY.size + n].decode())
    except (UnicodeDecodeError, ValueError):
        raise MessageError(Reject.MALFORMED, "body name is not a valid key chunk") from None
    if key_body is not None and name != key_body:
        raise MessageError(Reject.MALFORMED, f"body {name!r} arrived on the key of {key_body!r}")
    pose = RigidBodyPose(name, values[1:4], q / norm, float(stamp), bool(flags & 1))
    return Header(MsgType.STATE, epoch, seq, float(stamp)), pose


class ZenohPosePublisher:
    """Publishes :class:`RigidBodyPose` s on a drone's motion-capture keys (``session``: the link's)."""

    def __init__(self, session, drone_id: str) -> None:
        self.session, self.keys = session, Keys(drone_id)
        self.epoch = new_epoch()
        self._seq: dict[str, int] = {}
        self._publishers: dict[str, object] = {}

    def publish(self, pose: RigidBodyPose) -> None:
        name = check_body_name(pose.name)
        if name not in self._publishers:
            self._publishers[name] = self.session.declare_publisher(self.keys.mocap(name), **STATE_QOS)
        self._seq[name] = self._seq.get(name, 0) + 1
        self._publishers[name].put(encode_pose(pose, self.epoch, self._seq[name]))

    def close(self) -> None:
        for p in self._publishers.values():
            p.undeclare()
        self._publishers.clear()


class ZenohPoseSource:
    """A :class:`~sensors.base.PoseSource` on a drone's motion-capture keys (all bodies, or ``bodies`` only)."""

    def __init__(self, session, drone_id: str, *, bodies: list[str] | None = None, max_age_s: float = 0.5) -> None:
        self.keys = Keys(drone_id)
        self.bodies = set(bodies) if bodies else None
        self.max_age_s = max_age_s
        self.counters = RejectCounter()
        self._guards: dict[str, StreamGuard] = {}
        self._poses: dict[str, RigidBodyPose] = {}
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(self.keys.mocap_any, self._on_sample)

    def _on_sample(self, sample) -> None:
        now = time.monotonic()
        key_body = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            header, pose = decode_pose(sample.payload.to_bytes(), key_body)
            with self._lock:
                self._guards.setdefault(pose.name, StreamGuard(self.max_age_s)).check(header, now)
        except MessageError as e:
            self.counters.reject(e)
            return
        if self.bodies is not None and pose.name not in self.bodies:
            return
        with self._lock:
            old = self._poses.get(pose.name)
            if pose.tracked:
                self._poses[pose.name] = RigidBodyPose(pose.name, pose.position, pose.quaternion, now, True)
            elif old is not None:  # lost: keep the last good pose, marked, with its old stamp
                self._poses[pose.name] = RigidBodyPose(pose.name, old.position, old.quaternion, old.stamp_s, False)
        self.counters.accept()

    def latest(self) -> dict[str, RigidBodyPose]:
        with self._lock:
            return dict(self._poses)

    def close(self) -> None:
        self._sub.undeclare()
