"""OptiTrack NatNet client: rigid bodies from Motive's UDP stream, as a :class:`sensors.base.PoseSource`.

Why our own parser rather than PyPI's ``natnet`` 0.3.0: that package reads packets in threads that die on the
first truncated or malformed datagram (``struct.error`` is not caught, so the stream silently stops), prints
instead of counting rejects, compares versions incorrectly when they have different lengths (4 == 4.1), and
needs the NAT_CONNECT handshake even when the version is known. The layout below is small enough to own.

Protocol (NatNet SDK 3.x/4.x, ``NatNetClient.py`` of the SDK, little-endian; versions 3.0 to 4.1 supported)::

    every message      u16 message id, u16 byte count of what follows
    NAT_CONNECT 0      client -> server command port (1510): "Ping\\0"
    NAT_SERVERINFO 1   server -> client: app name (256 B, NUL padded), app version 4×u8, NatNet version 4×u8, ...
    NAT_REQUEST_MODELDEF 4   client -> server: empty
    NAT_MODELDEF 5     i32 dataset count, then per dataset: i32 type, [4.1+: i32 byte count of the dataset]
        type 0 marker set   name\\0, i32 n, n × name\\0
        type 1 rigid body   name\\0, i32 id, i32 parent id, 3 × f32 offset, i32 n, n × 3 f32 marker positions,
                            n × i32 active labels, [4.0+: n × name\\0]
        type 2 skeleton     name\\0, i32 id, i32 n, n × rigid-body description (as type 1)
        others (force plate 3, device 4, camera 5, asset 6): skipped by their byte count (4.1+); before 4.1
        parsing stops there, keeping what was read
    NAT_FRAMEOFDATA 7  i32 frame number, then blocks, each i32 count [4.1+: i32 byte count] ...:
        marker sets         per set: name\\0, i32 n, n × 3 f32
        unlabeled markers   n × 3 f32
        rigid bodies        per body: i32 id, 3 f32 position, 4 f32 quaternion (qx, qy, qz, qw),
                            f32 mean marker error, i16 params (bit 0: tracking valid)
        skeletons           per skeleton: i32 id, i32 n, n × rigid body
        assets (4.1+)       per asset: i32 id, i32 n, n × (i32, 3 f32, 4 f32, f32, i16), i32 m, m × (i32, 3 f32, f32,
                            i16, f32)
        labeled markers     per marker: i32 id, 3 f32, f32 size, i16 params, f32 residual
        force plates        per plate: i32 id, i32 channels, per channel: i32 n, n × f32
        devices             as force plates
        suffix              u32 timecode, u32 subframe, f64 timestamp [s], 3 × u64 high-resolution stamps,
                            [4.1+: u32 precision seconds, u32 fraction], i16 params, i32 end of data (0)

Transport: multicast (Motive's default, group 239.255.42.99, data port 1511) or unicast, where Motive sends the
frames to the address the client's command socket pinged from (so the command socket is read too) and drops a
client that stops sending keep-alives.

Frames: Motive streams Y-up by default (x, y up, z; right-handed, metres). Our world is ENU z-up
(docs/architecture.md): with ``up_axis="y"`` a point (x, y, z) becomes (x, -z, y) — a rotation by +90° about x —
and a quaternion (w, x, y, z) becomes (w, x, -z, y), which assumes the rigid body was created level (its local
axes Motive's world axes, so its local Y is up as well) and makes its local frame our body frame z-up too. With
Motive set to stream Z-up, ``up_axis="z"`` leaves everything as it is.
"""

from __future__ import annotations

import logging
import math
import selectors
import socket
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sensors.base import RigidBodyPose, SensorError

log = logging.getLogger(__name__)

NAT_CONNECT, NAT_SERVERINFO, NAT_REQUEST_MODELDEF, NAT_MODELDEF, NAT_FRAMEOFDATA, NAT_KEEPALIVE = 0, 1, 4, 5, 7, 10
DEFAULT_MULTICAST_GROUP = "239.255.42.99"
MIN_VERSION, MAX_VERSION = (3, 0), (4, 1)
MAX_COUNT = 100_000  # no real frame has this many items of one kind: a corrupt count, not a big scene

_U16, _I16, _I32, _U32, _F32, _F64 = (struct.Struct(f) for f in ("<H", "<h", "<i", "<I", "<f", "<d"))
_HEADER = struct.Struct("<HH")
_RIGID_BODY = struct.Struct("<i3f4ffh")


class NatNetPacketError(ValueError):
    """A datagram that does not follow the NatNet layout (truncated, impossible count, bad version)."""


class _Reader:
    """Bounds-checked little-endian reads over one datagram."""

    def __init__(self, data: bytes | memoryview, offset: int = 0, end: int | None = None) -> None:
        self.data = memoryview(data)
        self.pos = offset
        self.end = len(self.data) if end is None else end

    def take(self, st: struct.Struct) -> tuple:
        if self.pos + st.size > self.end:
            raise NatNetPacketError(f"truncated: needed {st.size} bytes at offset {self.pos}, packet ends at {self.end}")
        values = st.unpack_from(self.data, self.pos)
        self.pos += st.size
        return values

    def i32(self) -> int:
        return self.take(_I32)[0]

    def count(self) -> int:
        n = self.i32()
        if not 0 <= n <= MAX_COUNT:
            raise NatNetPacketError(f"impossible item count {n} at offset {self.pos - 4}")
        return n

    def skip(self, n: int) -> None:
        if n < 0 or self.pos + n > self.end:
            raise NatNetPacketError(f"truncated: cannot skip {n} bytes at offset {self.pos}")
        self.pos += n

    def string(self) -> str:
        raw = bytes(self.data[self.pos:self.end])
        nul = raw.find(b"\0")
        if nul < 0:
            raise NatNetPacketError(f"unterminated string at offset {self.pos}")
        self.pos += nul + 1
        return raw[:nul].decode("utf-8", errors="replace")


# ---- parsed records ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RigidBodySample:
    """One rigid body of a frame, in Motive's axes: position (3,) [m], quaternion (qx, qy, qz, qw) as sent."""

    id: int
    position: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    mean_error: float
    tracking_valid: bool


@dataclass(frozen=True)
class FrameOfData:
    frame_number: int
    rigid_bodies: list[RigidBodySample]
    timestamp_s: float


@dataclass(frozen=True)
class ServerInfo:
    application: str
    version: tuple[int, int]


def _version_at_least(version: tuple[int, int], major: int, minor: int = 0) -> bool:
    return tuple(version) >= (major, minor)


def _check_version(version: tuple[int, int]) -> None:
    if not MIN_VERSION <= tuple(version)[:2] <= MAX_VERSION:
        raise NatNetPacketError(f"NatNet {version[0]}.{version[1]} is not supported (3.0 to 4.1 are); set Motive's "
                                "streaming 'Bitstream version' to 4.1 or 3.1")


def _block_count(r: _Reader, version: tuple[int, int]) -> int:
    n = r.count()
    if _version_at_least(version, 4, 1):
        r.i32()  # byte count of the block: the items are parsed, not skipped
    return n


def _rigid_body(r: _Reader) -> RigidBodySample:
    rid, x, y, z, qx, qy, qz, qw, err, params = r.take(_RIGID_BODY)
    return RigidBodySample(rid, (x, y, z), (qx, qy, qz, qw), err, bool(params & 0x01))


def _skip_channels(r: _Reader) -> None:
    r.i32()  # id
    for _ in range(r.count()):
        r.skip(4 * r.count())


def parse_frame(r: _Reader, version: tuple[int, int]) -> FrameOfData:
    """The body of a NAT_FRAMEOFDATA message (see the module docstring)."""
    frame_number = r.i32()
    for _ in range(_block_count(r, version)):  # marker sets
        r.string()
        r.skip(12 * r.count())
    r.skip(12 * _block_count(r, version))  # unlabeled markers
    bodies = [_rigid_body(r) for _ in range(_block_count(r, version))]
    for _ in range(_block_count(r, version)):  # skeletons: their bones are rigid bodies too, not tracked objects
        r.i32()
        for _ in range(r.count()):
            _rigid_body(r)
    if _version_at_least(version, 4, 1):
        for _ in range(_block_count(r, version)):  # assets
            r.i32()
            r.skip(r.count() * 38)
            r.skip(r.count() * 26)
    r.skip(_block_count(r, version) * 26)  # labeled markers: i32, 3 f32, f32, i16, f32
    for _ in range(_block_count(r, version)):  # force plates
        _skip_channels(r)
    for _ in range(_block_count(r, version)):  # devices
        _skip_channels(r)
    r.skip(8)  # timecode, subframe
    (timestamp,) = r.take(_F64)
    r.skip(24 + (8 if _version_at_least(version, 4, 1) else 0) + 2)
    return FrameOfData(frame_number, bodies, timestamp)


def _rigid_body_description(r: _Reader, version: tuple[int, int]) -> tuple[int, str]:
    name = r.string()
    rid = r.i32()
    r.skip(4 + 12)  # parent id, offset
    n = r.count()
    r.skip(n * 12 + n * 4)
    if _version_at_least(version, 4, 0):
        for _ in range(n):
            r.string()
    return rid, name


def parse_model_definitions(r: _Reader, version: tuple[int, int]) -> dict[int, str]:
    """Rigid-body id -> name from a NAT_MODELDEF body (skeleton bones included, under their own names)."""
    names: dict[int, str] = {}
    for _ in range(r.count()):
        kind = r.i32()
        size = r.i32() if _version_at_least(version, 4, 1) else None
        start = r.pos
        if kind == 0:
            r.string()
            for _ in range(r.count()):
                r.string()
        elif kind == 1:
            rid, name = _rigid_body_description(r, version)
            names[rid] = name
        elif kind == 2:
            r.string()
            r.i32()
            for _ in range(r.count()):
                _rigid_body_description(r, version)
        elif size is not None:
            r.skip(size)
        else:
            break  # an older stream gives no byte count to skip an unknown description with
        if size is not None and r.pos != start + size:
            raise NatNetPacketError(f"model description of type {kind} is {r.pos - start} bytes, header says {size}")
    return names


def parse_server_info(r: _Reader) -> ServerInfo:
    raw = bytes(r.data[r.pos:r.pos + 256])
    r.skip(256)
    app = raw.split(b"\0", 1)[0].decode("utf-8", errors="replace")
    r.skip(4)
    major, minor, _, _ = r.take(struct.Struct("<4B"))
    return ServerInfo(app, (major, minor))


def split_message(data: bytes) -> tuple[int, _Reader]:
    """(message id, a reader over its body); refuses a datagram whose byte count disagrees with its length."""
    r = _Reader(data)
    msg_id, size = r.take(_HEADER)
    if size > len(data) - _HEADER.size:
        raise NatNetPacketError(f"message {msg_id} says {size} bytes, the datagram carries {len(data) - 4}")
    r.end = _HEADER.size + size
    return msg_id, r


def command_packet(msg_id: int, text: str = "") -> bytes:
    body = (text.encode() + b"\0") if msg_id == NAT_CONNECT else b""
    return _HEADER.pack(msg_id, len(body)) + body


# ---- frames --------------------------------------------------------------------------------------------------------

def motive_to_enu(position, quaternion_xyzw, up_axis: Literal["y", "z"] = "y") -> tuple[np.ndarray, np.ndarray]:
    """Our world position (3,) and quaternion (w, x, y, z) from Motive's (see the module docstring)."""
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in quaternion_xyzw)
    if up_axis == "y":
        p, q = np.array([x, -z, y]), np.array([qw, qx, -qz, qy])
    else:
        p, q = np.array([x, y, z]), np.array([qw, qx, qy, qz])
    norm = float(np.linalg.norm(q))
    return p, q / norm if norm > 0 else np.array([1.0, 0.0, 0.0, 0.0])


# ---- the client ----------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class NatNetConfig:
    """Where Motive streams. ``multicast_group`` None = unicast (frames come back to the command socket).
    ``version`` None = ask the server (NAT_CONNECT); give it when the server does not answer commands.
    ``local_address``: the interface to receive on (the one facing Motive)."""

    server_address: str = "127.0.0.1"
    command_port: int = 1510
    data_port: int = 1511
    multicast_group: str | None = DEFAULT_MULTICAST_GROUP
    local_address: str = "0.0.0.0"
    version: tuple[int, int] | None = None
    up_axis: Literal["y", "z"] = "y"
    connect_timeout_s: float = 3.0
    keepalive_s: float = 1.0


@dataclass
class NatNetCounters:
    """What the stream delivered and what was refused, by reason (visible in ``counters``)."""

    frames: int = 0
    model_definitions: int = 0
    rejected: Counter = field(default_factory=Counter)


class NatNetPoseSource:
    """Motion capture from Motive: ``latest()`` gives every named rigid body seen, in our ENU frame.

    A body Motive reports as not tracked keeps its last good pose with ``tracked=False`` and its old stamp; a
    stream that stops leaves every stamp old (the reader decides what stale means, as the watchdog does). Bodies
    are named from the model definitions (requested at start and again whenever a frame carries an id without a
    name); until then they are called ``id:<n>``. Malformed datagrams are counted in ``counters.rejected``.
    ``stamp_s`` is this machine's ``time.monotonic()`` at arrival.
    """

    def __init__(self, config: NatNetConfig | None = None) -> None:
        self.config = cfg = config or NatNetConfig()
        self.counters = NatNetCounters()
        self.version: tuple[int, int] | None = tuple(cfg.version) if cfg.version else None
        if self.version is not None:
            _check_version(self.version)
        self.server_application = ""
        self._names: dict[int, str] = {}
        self._poses: dict[str, RigidBodyPose] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._last_modeldef_request = -math.inf
        self._command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._data = self._open_data_socket() if cfg.multicast_group else None
        try:
            self._command.bind((cfg.local_address if cfg.multicast_group is None else "0.0.0.0", 0))
            self._connect()
        except BaseException:
            self.close()
            raise
        self._thread = threading.Thread(target=self._run, name="natnet-rx", daemon=True)
        self._thread.start()

    def _open_data_socket(self) -> socket.socket:
        cfg = self.config
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("", cfg.data_port))
            iface = "0.0.0.0" if cfg.local_address in ("", "0.0.0.0") else cfg.local_address
            s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                         socket.inet_aton(cfg.multicast_group) + socket.inet_aton(iface))
        except OSError as e:
            s.close()
            raise SensorError(f"cannot receive NatNet multicast {cfg.multicast_group}:{cfg.data_port} on "
                              f"{cfg.local_address} ({e}); check the interface address, or stream unicast "
                              "(multicast_group: null)") from e
        return s

    def _send(self, msg_id: int, text: str = "") -> None:
        try:
            self._command.sendto(command_packet(msg_id, text), (self.config.server_address, self.config.command_port))
        except OSError as e:
            log.warning("NatNet command to %s:%d failed: %s", self.config.server_address, self.config.command_port, e)

    def _connect(self) -> None:
        """Ping the server for its version (unless configured) and ask for the model definitions."""
        cfg = self.config
        if self.version is None:
            self._command.settimeout(0.2)
            deadline = time.monotonic() + cfg.connect_timeout_s
            while self.version is None:
                if time.monotonic() > deadline:
                    raise SensorError(f"no NatNet server answered at {cfg.server_address}:{cfg.command_port} within "
                                      f"{cfg.connect_timeout_s:.0f} s; check that Motive streams (Edit > Settings > "
                                      "Streaming, 'Broadcast Frame Data' on) and the address, or set the version")
                self._send(NAT_CONNECT, "Ping")
                try:
                    self._handle(self._command.recv(65536))
                except (TimeoutError, BlockingIOError):
                    continue
        self._request_model_definitions()

    def _request_model_definitions(self) -> None:
        now = time.monotonic()
        if now - self._last_modeldef_request > 0.5:
            self._last_modeldef_request = now
            self._send(NAT_REQUEST_MODELDEF)

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        for s in (self._command, self._data):
            if s is not None:
                s.setblocking(False)
                sel.register(s, selectors.EVENT_READ)
        next_keepalive = time.monotonic() + self.config.keepalive_s
        while not self._stop.is_set():
            try:
                ready = sel.select(timeout=0.1)
            except (OSError, ValueError):
                return  # closed
            for key, _ in ready:
                try:
                    data = key.fileobj.recv(65536)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    return
                self._handle(data)
            if self.config.multicast_group is None and time.monotonic() > next_keepalive:
                self._send(NAT_KEEPALIVE)  # unicast: Motive forgets a client that stays quiet
                next_keepalive = time.monotonic() + self.config.keepalive_s

    def _handle(self, data: bytes) -> None:
        """One datagram; anything malformed is counted and dropped, never raised."""
        try:
            msg_id, r = split_message(data)
            if msg_id == NAT_SERVERINFO:
                info = parse_server_info(r)
                if self.config.version is None:
                    _check_version(info.version)
                    self.version = info.version
                self.server_application = info.application
            elif msg_id in (NAT_MODELDEF, NAT_FRAMEOFDATA):
                if self.version is None:
                    self.counters.rejected["before_server_info"] += 1
                elif msg_id == NAT_MODELDEF:
                    names = parse_model_definitions(r, self.version)
                    with self._lock:
                        self._names.update(names)
                        for rid, name in names.items():  # a body seen before its name: under its name now
                            if f"id:{rid}" in self._poses:
                                old = self._poses.pop(f"id:{rid}")
                                self._poses[name] = RigidBodyPose(name, old.position, old.quaternion, old.stamp_s,
                                                                  old.tracked)
                    self.counters.model_definitions += 1
                else:
                    self._on_frame(parse_frame(r, self.version))
        except NatNetPacketError as e:
            self.counters.rejected["malformed"] += 1
            log.debug("NatNet datagram refused: %s", e)

    def _on_frame(self, frame: FrameOfData) -> None:
        now = time.monotonic()
        unknown = False
        with self._lock:
            for body in frame.rigid_bodies:
                name = self._names.get(body.id)
                if name is None:
                    unknown = True
                    name = f"id:{body.id}"
                values = (*body.position, *body.quaternion_xyzw)
                if not all(math.isfinite(v) for v in values):
                    self.counters.rejected["non_finite"] += 1
                    continue
                if body.tracking_valid:
                    p, q = motive_to_enu(body.position, body.quaternion_xyzw, self.config.up_axis)
                    self._poses[name] = RigidBodyPose(name, p, q, now, True)
                elif name in self._poses:  # lost: the last good pose, marked, with its old stamp
                    old = self._poses[name]
                    self._poses[name] = RigidBodyPose(name, old.position, old.quaternion, old.stamp_s, False)
            self.counters.frames += 1
        if unknown:
            self._request_model_definitions()

    def latest(self) -> dict[str, RigidBodyPose]:
        with self._lock:
            return dict(self._poses)

    def close(self) -> None:
        self._stop.set()
        thread = getattr(self, "_thread", None)
        if thread is not None and thread is not threading.current_thread():
            thread.join(1.0)
        for s in (self._command, self._data):
            if s is not None:
                s.close()
