"""The drone's camera over zenoh: an onboard publisher (colour + aligned depth, compressed) and the ground's
:class:`~sensors.base.FrameSource` that reads it.

Key ``ad/v2/<drone_id>/fpv`` (``drone_link.wire.keys.Keys.fpv``); beyond loopback the session is the drone link's
(mutual TLS; the access control lets only the drone's onboard identity put there, ``drone_link/security.py``).
One payload per frame, little-endian::

    offset  size  field
    0       2     magic b"AF"
    2       1     version (1)
    3       1     colour format: 1 JPEG, 2 PNG
    4       4     seq u32 (+1 per frame of this publisher)
    8       8     stamp f64: capture time on the publisher's clock [s]
    16      4     width u16, height u16
    20      16    fx, fy, cx, cy f32 [px] (OpenCV convention, of the colour image; depth is aligned to it)
    36      4     colour byte count u32 (c)
    40      4     depth byte count u32 (d; 0 = no depth)
    44      c     colour image (cv2.imencode, BGR inside the codec as OpenCV writes it)
    44+c    d     depth: 16-bit single-channel PNG, millimetres along the optical axis (0 = no reading)
    44+c+d  4     CRC-32 of everything before it

The subscriber refuses (and counts, by reason, in a ``drone_link.wire.messages.RejectCounter``) a payload that is too
long, has a bad magic, version, CRC or size, does not decode, or whose images disagree with the header's size.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
import zlib

import cv2
import numpy as np

from drone_link.transport.session import STATE_QOS
from drone_link.wire.keys import Keys
from drone_link.wire.messages import MessageError, Reject, RejectCounter
from sensors.base import Frame, SensorError
from world.site import PinholeIntrinsics

log = logging.getLogger(__name__)

MAGIC = b"AF"
VERSION = 1
JPEG, PNG = 1, 2
FORMATS = {"jpeg": JPEG, "png": PNG}
MAX_FRAME_BYTES = 8 * 1024 * 1024  # a 1280x720 PNG pair stays well below
MAX_SIDE_PX = 4096
_HEAD = struct.Struct("<2sBBIdHH4fII")
_CRC = struct.Struct("<I")


def encode_frame(rgb: np.ndarray, depth_m: np.ndarray | None, stamp: float, intrinsics: PinholeIntrinsics, seq: int, *,
                 colour_format: str = "jpeg", jpeg_quality: int = 90) -> bytes:
    """One payload (see the module docstring) from an (H, W, 3) uint8 RGB image and (H, W) depth in metres."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"colour must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    h, w = rgb.shape[:2]
    if (w, h) != (intrinsics.width, intrinsics.height):
        raise ValueError(f"intrinsics are for {intrinsics.width}x{intrinsics.height}, the image is {w}x{h}")
    fmt = FORMATS[colour_format]
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == JPEG else []
    ok, colour = cv2.imencode(".jpg" if fmt == JPEG else ".png", np.ascontiguousarray(rgb[..., ::-1]), params)
    depth_bytes = b""
    if depth_m is not None:
        depth_m = np.asarray(depth_m, np.float32)
        if depth_m.shape != (h, w):
            raise ValueError(f"depth must be aligned to the colour image ({h}x{w}), got {depth_m.shape}")
        mm = np.clip(np.nan_to_num(depth_m * 1000.0, nan=0.0, posinf=0.0, neginf=0.0), 0, 65535).round()
        ok_d, buf = cv2.imencode(".png", mm.astype(np.uint16))
        ok = ok and ok_d
        depth_bytes = buf.tobytes()
    if not ok:  # pragma: no cover - cv2 fails only on malformed arrays
        raise ValueError("OpenCV could not encode the frame")
    body = _HEAD.pack(MAGIC, VERSION, fmt, seq & 0xFFFFFFFF, float(stamp), w, h, intrinsics.fx, intrinsics.fy,
                      intrinsics.cx, intrinsics.cy, len(colour), len(depth_bytes)) + colour.tobytes() + depth_bytes
    return body + _CRC.pack(zlib.crc32(body))


def decode_frame(payload: bytes) -> tuple[int, Frame, PinholeIntrinsics]:
    """(seq, frame, intrinsics) of one payload; raises :class:`MessageError` with the reason otherwise."""
    if len(payload) > MAX_FRAME_BYTES:
        raise MessageError(Reject.OVERSIZED, f"{len(payload)} bytes (max {MAX_FRAME_BYTES})")
    if len(payload) < _HEAD.size + _CRC.size:
        raise MessageError(Reject.MALFORMED, f"{len(payload)} bytes is shorter than a frame header")
    magic, version, fmt, seq, stamp, w, h, fx, fy, cx, cy, nc, nd = _HEAD.unpack_from(payload)
    if magic != MAGIC:
        raise MessageError(Reject.MALFORMED, "bad magic")
    if version != VERSION:
        raise MessageError(Reject.WRONG_VERSION, f"version {version}, this side reads {VERSION}")
    if _HEAD.size + nc + nd + _CRC.size != len(payload):
        raise MessageError(Reject.MALFORMED, f"sizes say {_HEAD.size + nc + nd + 4} bytes, payload has {len(payload)}")
    if _CRC.unpack_from(payload, len(payload) - 4)[0] != zlib.crc32(payload[:-4]):
        raise MessageError(Reject.MALFORMED, "CRC mismatch")
    if fmt not in (JPEG, PNG) or not (0 < w <= MAX_SIDE_PX and 0 < h <= MAX_SIDE_PX):
        raise MessageError(Reject.MALFORMED, f"format {fmt}, size {w}x{h}")
    if not all(np.isfinite([stamp, fx, fy, cx, cy])) or fx <= 0 or fy <= 0:
        raise MessageError(Reject.NON_FINITE, "stamp or intrinsics not finite / not positive")
    start = _HEAD.size
    bgr = cv2.imdecode(np.frombuffer(payload, np.uint8, nc, start), cv2.IMREAD_COLOR)
    if bgr is None or bgr.shape[:2] != (h, w):
        raise MessageError(Reject.MALFORMED, "colour image does not decode to the header's size")
    depth = None
    if nd:
        mm = cv2.imdecode(np.frombuffer(payload, np.uint8, nd, start + nc), cv2.IMREAD_UNCHANGED)
        if mm is None or mm.dtype != np.uint16 or mm.shape != (h, w):
            raise MessageError(Reject.MALFORMED, "depth does not decode to a 16-bit image of the header's size")
        depth = mm.astype(np.float32) / 1000.0
    frame = Frame(rgb=np.ascontiguousarray(bgr[..., ::-1]), stamp_s=float(stamp), depth=depth)
    return seq, frame, PinholeIntrinsics(width=w, height=h, fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy))


class FpvPublisher:
    """Onboard side: ``publish(rgb, depth_m, stamp, intrinsics)`` puts one frame on the drone's FPV key.
    ``session``: a zenoh session (``drone_link.transport.session.open_session``, the link's TLS configuration)."""

    def __init__(self, session, drone_id: str, *, colour_format: str = "jpeg", jpeg_quality: int = 90) -> None:
        if colour_format not in FORMATS:
            raise ValueError(f"colour_format must be one of {sorted(FORMATS)}, got {colour_format!r}")
        self.colour_format, self.jpeg_quality = colour_format, jpeg_quality
        # newest frame wins: an old frame is worth nothing once the next exists
        self._pub = session.declare_publisher(Keys(drone_id).fpv, **STATE_QOS)
        self.seq = 0

    def publish(self, rgb: np.ndarray, depth_m: np.ndarray | None, stamp: float, intrinsics: PinholeIntrinsics) -> int:
        self.seq += 1
        payload = encode_frame(rgb, depth_m, stamp, intrinsics, self.seq, colour_format=self.colour_format,
                               jpeg_quality=self.jpeg_quality)
        self._pub.put(payload)
        return len(payload)

    def close(self) -> None:
        self._pub.undeclare()


class FpvSubscriber:
    """Ground side, a :class:`~sensors.base.FrameSource`: ``read()`` is the newest frame, or a
    :class:`SensorError` when none came within ``stale_after_s`` (the stream is silent). ``intrinsics`` is the
    newest frame's; ``counters`` counts accepted and refused payloads by reason."""

    def __init__(self, session, drone_id: str, *, stale_after_s: float = 0.5) -> None:
        self.drone_id, self.stale_after_s = drone_id, stale_after_s
        self.counters = RejectCounter()
        self.intrinsics: PinholeIntrinsics | None = None
        self._latest: Frame | None = None
        self._received = -float("inf")
        self._last_seq = 0
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(Keys(drone_id).fpv, self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            seq, frame, intrinsics = decode_frame(sample.payload.to_bytes())
        except MessageError as e:
            self.counters.reject(e)
            return
        with self._lock:
            if seq <= self._last_seq and seq > 1:  # a restarted publisher begins at 1 again
                self.counters.reject(MessageError(Reject.OUT_OF_ORDER, f"seq {seq} after {self._last_seq}"))
                return
            self._last_seq = seq
            self._latest, self.intrinsics, self._received = frame, intrinsics, time.monotonic()
        self.counters.accept()

    def read(self) -> Frame:
        with self._lock:
            frame, age = self._latest, time.monotonic() - self._received
        if frame is None:
            raise SensorError(f"no FPV frame from drone {self.drone_id!r} yet: is `agentic-diffusion fpv publish` "
                              "running on the onboard computer, connected to this ground station?")
        if age > self.stale_after_s:
            raise SensorError(f"the FPV stream of drone {self.drone_id!r} is silent: the last frame came "
                              f"{age:.1f} s ago (limit {self.stale_after_s:.1f} s); check the camera and the link")
        return frame

    def close(self) -> None:
        self._sub.undeclare()


class RealSensePublisher:
    """A RealSense (D435i) on the onboard computer: colour and depth aligned to colour, published at the
    camera's rate through :class:`FpvPublisher`. Needs ``pyrealsense2`` (``pip install pyrealsense2`` on the
    onboard computer; it ships wheels for x86-64 and, from 2.55, for arm64 Linux)."""

    def __init__(self, publisher: FpvPublisher, *, width: int = 640, height: int = 480, fps: int = 30) -> None:
        try:
            import pyrealsense2 as rs
        except ImportError as e:
            raise SensorError("pyrealsense2 is not installed: run `pip install pyrealsense2` on the onboard "
                              "computer (the RealSense SDK's Python wheel), then plug the camera in") from e
        self.rs, self.publisher = rs, publisher
        self.pipeline = rs.pipeline()
        config = rs.config()
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        try:
            profile = self.pipeline.start(config)
        except RuntimeError as e:
            raise SensorError(f"the RealSense did not start ({e}); check the USB 3 cable and `rs-enumerate-devices`")
        self.depth_scale = profile.get_device().first_depth_sensor().get_depth_scale()  # metres per unit
        self.align = rs.align(rs.stream.color)
        k = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.intrinsics = PinholeIntrinsics(width=k.width, height=k.height, fx=k.fx, fy=k.fy, cx=k.ppx, cy=k.ppy)

    def publish_next(self, timeout_ms: int = 1000) -> int:
        """Wait for the next frame pair, align depth to colour, publish; returns the payload size."""
        frames = self.align.process(self.pipeline.wait_for_frames(timeout_ms))
        colour, depth = frames.get_color_frame(), frames.get_depth_frame()
        rgb = np.asanyarray(colour.get_data())
        depth_m = np.asanyarray(depth.get_data()).astype(np.float32) * self.depth_scale
        return self.publisher.publish(rgb, depth_m, colour.get_timestamp() / 1000.0, self.intrinsics)

    def close(self) -> None:
        self.pipeline.stop()
