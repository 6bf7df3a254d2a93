"""Cameras as ``FrameSource``: a live OpenCV capture (device index, URL, video file) and a folder of images.

A live camera is read by its own thread that keeps only the newest frame: a caller gets what the camera sees
now, not a frame that waited in a buffer, and an absent or silent camera becomes a ``SensorError`` after
``timeout_s`` instead of a call that never returns (OpenCV's own open/read can block for as long as the device or
the network decides; V4L2 and FFmpeg do not honour a timeout everywhere).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import cv2
import numpy as np

from sensors.base import Frame, SensorError
from world.site import CameraSource

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
DEPTH_SUFFIX = ".png"


class OpenCVCapture:
    """A device index, URL or video file read by OpenCV on a background thread (latest frame wins).

    ``read()`` waits up to ``timeout_s`` for the first frame and afterwards refuses a frame older than
    ``timeout_s``; either way the error says which source and what to check. ``size`` (width, height), when given,
    is what the frames must measure (what the camera was calibrated at).
    """

    def __init__(self, source: int | str, *, timeout_s: float = 2.0, size: tuple[int, int] | None = None,
                 clock=time.monotonic) -> None:
        self.source, self.timeout_s, self.size, self._clock = source, float(timeout_s), size, clock
        self._cond = threading.Condition()
        self._frame: Frame | None = None
        self._failure: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera-{source}", daemon=True)
        self._thread.start()

    def _open(self) -> cv2.VideoCapture:
        ms = int(self.timeout_s * 1000)
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, ms]
        return cv2.VideoCapture(self.source, cv2.CAP_ANY, params)

    def _run(self) -> None:
        cap = self._open()
        try:
            if not cap.isOpened():
                self._fail("could not be opened")
                return
            while not self._stop.is_set():
                ok, bgr = cap.read()
                if not ok or bgr is None:
                    self._fail("stopped delivering frames (end of a file, unplugged, or the stream closed)")
                    return
                frame = Frame(rgb=np.ascontiguousarray(bgr[..., ::-1]), stamp_s=self._clock())
                with self._cond:
                    self._frame = frame
                    self._cond.notify_all()
        finally:
            cap.release()

    def _fail(self, why: str) -> None:
        with self._cond:
            self._failure = why
            self._cond.notify_all()

    def read(self) -> Frame:
        deadline = self._clock() + self.timeout_s
        with self._cond:
            while self._frame is None and self._failure is None:
                left = deadline - self._clock()
                if left <= 0:
                    raise SensorError(f"camera {self.source!r} delivered no frame within {self.timeout_s:g} s; check "
                                      "that it is plugged in / reachable and that no other program holds it")
                self._cond.wait(left)
            frame, failure = self._frame, self._failure
        if frame is None or (failure is not None and self._clock() - frame.stamp_s > self.timeout_s):
            raise SensorError(f"camera {self.source!r} {failure}; check the cable, the URL and the device index")
        if self._clock() - frame.stamp_s > self.timeout_s:
            raise SensorError(f"camera {self.source!r} has sent nothing for {self._clock() - frame.stamp_s:.1f} s "
                              f"(more than {self.timeout_s:g} s); check the camera and its link")
        _check_size(frame, self.size, str(self.source))
        return frame

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=self.timeout_s)  # a thread stuck inside OpenCV is a daemon: it cannot hold us


class ImageFolder:
    """Images of a folder, sorted by name, one per ``read()``; ``loop`` starts again after the last. With
    ``depth_dir`` each colour image ``<stem>.*`` is paired with the 16-bit PNG ``depth_dir/<stem>.png`` scaled by
    ``depth_scale_m`` metres per unit (0 = no reading), as a RealSense recording stores it."""

    def __init__(self, folder: Path | str, *, loop: bool = True, depth_dir: Path | str | None = None,
                 depth_scale_m: float = 0.001, size: tuple[int, int] | None = None, clock=time.monotonic) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise SensorError(f"image folder {str(self.folder)!r} does not exist; check the site file's path")
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        if not self.files:
            raise SensorError(f"image folder {str(self.folder)!r} holds no images ({', '.join(IMAGE_SUFFIXES)}); "
                              "put the frames there or point the site file at the right folder")
        self.depth_dir = Path(depth_dir) if depth_dir is not None else None
        if self.depth_dir is not None:
            missing = [p.name for p in self.files if not (self.depth_dir / (p.stem + DEPTH_SUFFIX)).is_file()]
            if missing:
                raise SensorError(f"depth folder {str(self.depth_dir)!r} lacks {len(missing)} frame(s) of "
                                  f"{self.folder.name}/, e.g. {missing[0]!r} needs {Path(missing[0]).stem}.png")
        self.loop, self.depth_scale_m, self.size, self._clock = loop, float(depth_scale_m), size, clock
        self._next = 0
        self._lock = threading.Lock()

    def read(self) -> Frame:
        with self._lock:
            if self._next >= len(self.files):
                if not self.loop:
                    raise SensorError(f"image folder {str(self.folder)!r}: all {len(self.files)} images were read "
                                      "(loop is off)")
                self._next = 0
            path = self.files[self._next]
            self._next += 1
        frame = Frame(rgb=_read_rgb(path), stamp_s=self._clock(),
                      depth=None if self.depth_dir is None else self._read_depth(path.stem))
        _check_size(frame, self.size, str(path))
        return frame

    def _read_depth(self, stem: str) -> np.ndarray:
        path = self.depth_dir / (stem + DEPTH_SUFFIX)
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.ndim != 2 or raw.dtype != np.uint16:
            raise SensorError(f"{str(path)!r} is not a single-channel 16-bit PNG depth image; write depth as "
                              "uint16 (millimetres for depth_scale_m 0.001)")
        return raw.astype(np.float32) * np.float32(self.depth_scale_m)

    def close(self) -> None:
        pass


def _read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise SensorError(f"cannot read image {str(path)!r} (damaged or not an image); replace or remove it")
    return np.ascontiguousarray(bgr[..., ::-1])


def _check_size(frame: Frame, size: tuple[int, int] | None, what: str) -> None:
    if size is None:
        return
    h, w = frame.rgb.shape[:2]
    if (w, h) != tuple(size):
        raise SensorError(f"{what}: frame is {w}x{h} px, the site file expects {size[0]}x{size[1]}; set the "
                          "camera's resolution or fix width/height (and recalibrate at that size)")
    if frame.depth is not None and frame.depth.shape != (h, w):
        raise SensorError(f"{what}: depth is {frame.depth.shape[1]}x{frame.depth.shape[0]} px, colour {w}x{h}; "
                          "record depth aligned to colour")


def open_camera(source: CameraSource, *, timeout_s: float = 2.0, size: tuple[int, int] | None = None,
                loop: bool = True):
    """The ``FrameSource`` a site file's camera ``source`` names."""
    if source.kind == "folder":
        return ImageFolder(source.path, loop=loop, size=size)
    target = source.device if source.kind == "device" else source.url if source.kind == "url" else str(source.path)
    return OpenCVCapture(target, timeout_s=timeout_s, size=size)
