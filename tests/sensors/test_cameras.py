"""Cameras: image folders, and OpenCV captures of a real video file, an absent device and a silent stream."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from sensors.base import FrameSource, SensorError
from sensors.cameras import ImageFolder, OpenCVCapture


def _images(folder: Path, n: int, size=(32, 24)) -> list[np.ndarray]:
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(n):
        img = np.full((size[1], size[0], 3), 40 * i, np.uint8)
        img[0, 0] = (255, 0, 0)  # red in RGB: checks the BGR -> RGB turn
        cv2.imwrite(str(folder / f"{i:03d}.png"), img[..., ::-1])
        out.append(img)
    return out


def test_image_folder_sorted_looping_and_rgb(tmp_path: Path):
    imgs = _images(tmp_path / "top", 3)
    (tmp_path / "top" / "notes.txt").write_text("not an image")
    cam = ImageFolder(tmp_path / "top", size=(32, 24))
    assert isinstance(cam, FrameSource)
    seen = [cam.read().rgb for _ in range(4)]
    assert all(np.array_equal(a, b) for a, b in zip(seen, [*imgs, imgs[0]]))
    assert tuple(seen[0][0, 0]) == (255, 0, 0)


def test_image_folder_without_loop_ends_clearly(tmp_path: Path):
    _images(tmp_path / "top", 2)
    cam = ImageFolder(tmp_path / "top", loop=False)
    cam.read(), cam.read()
    with pytest.raises(SensorError, match=r"all 2 images were read \(loop is off\)"):
        cam.read()


def test_image_folder_refusals(tmp_path: Path):
    with pytest.raises(SensorError, match="does not exist"):
        ImageFolder(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SensorError, match=r"holds no images .*put the frames there"):
        ImageFolder(tmp_path / "empty")
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "000.png").write_bytes(b"not a png at all")
    with pytest.raises(SensorError, match=r"cannot read image .*000.png.* \(damaged or not an image\)"):
        ImageFolder(tmp_path / "broken").read()
    _images(tmp_path / "sized", 1, size=(32, 24))
    with pytest.raises(SensorError, match=r"frame is 32x24 px, the site file expects 64x48"):
        ImageFolder(tmp_path / "sized", size=(64, 48)).read()


def test_depth_pairs_by_stem_in_metres(tmp_path: Path):
    _images(tmp_path / "rgb", 2)
    (tmp_path / "depth").mkdir()
    depth_mm = np.arange(32 * 24, dtype=np.uint16).reshape(24, 32)
    cv2.imwrite(str(tmp_path / "depth" / "000.png"), depth_mm)
    with pytest.raises(SensorError, match=r"lacks 1 frame\(s\) of rgb/, e.g. '001.png' needs 001.png"):
        ImageFolder(tmp_path / "rgb", depth_dir=tmp_path / "depth")
    cv2.imwrite(str(tmp_path / "depth" / "001.png"), np.zeros((24, 32, 3), np.uint8))  # 8-bit colour: wrong
    cam = ImageFolder(tmp_path / "rgb", depth_dir=tmp_path / "depth", depth_scale_m=0.001)
    frame = cam.read()
    assert frame.depth.dtype == np.float32 and frame.depth[0, 5] == pytest.approx(0.005)
    with pytest.raises(SensorError, match="not a single-channel 16-bit PNG depth image"):
        cam.read()


def test_video_file_through_opencv(tmp_path: Path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    assert writer.isOpened()
    for i in range(5):
        writer.write(np.full((48, 64, 3), 50 * i, np.uint8))
    writer.release()
    cam = OpenCVCapture(str(path), timeout_s=3.0, size=(64, 48))
    try:
        frame = cam.read()
        assert frame.rgb.shape == (48, 64, 3)
    finally:
        cam.close()
    wrong = OpenCVCapture(str(path), timeout_s=3.0, size=(640, 480))
    try:
        with pytest.raises(SensorError, match="frame is 64x48 px, the site file expects 640x480"):
            wrong.read()
    finally:
        wrong.close()


def test_absent_device_is_an_error_not_a_hang():
    cam = OpenCVCapture(57, timeout_s=1.0)  # no /dev/video57 here
    t0 = time.monotonic()
    try:
        with pytest.raises(SensorError, match=r"camera 57 (could not be opened|delivered no frame within 1 s)"):
            cam.read()
    finally:
        cam.close()
    assert time.monotonic() - t0 < 3.0


def test_silent_stream_is_an_error_within_the_timeout():
    """A server that accepts the connection and never sends a byte: OpenCV's FFmpeg open would wait on it."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    accepted: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                accepted.append(server.accept()[0])
            except OSError:
                pass

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{server.getsockname()[1]}/stream.mjpg"
    cam = OpenCVCapture(url, timeout_s=1.0)
    t0 = time.monotonic()
    try:
        with pytest.raises(SensorError, match=r"camera 'http://127.0.0.1:\d+/stream.mjpg' (delivered no frame within "
                                              r"1 s|could not be opened)"):
            cam.read()
        assert time.monotonic() - t0 < 2.5
    finally:
        cam.close()
        stop.set()
        thread.join(2)
        for conn in accepted:
            conn.close()
        server.close()
