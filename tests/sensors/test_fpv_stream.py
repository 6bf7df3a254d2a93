"""FPV frames over real zenoh sessions: encode/decode, the ground FrameSource, silence, refusals, TLS roles."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drone_link.wire.keys import Keys
from drone_link.wire.messages import MessageError
from sensors.base import FrameSource, SensorError
from sensors.fpv_stream import FpvPublisher, FpvSubscriber, RealSensePublisher, decode_frame, encode_frame
from tests.sensors.conftest import wait_until
from world.site import PinholeIntrinsics

H, W = 48, 64
K = PinholeIntrinsics(width=W, height=H, fx=60.0, fy=60.0, cx=31.5, cy=23.5)


def _images(seed=0):
    rng = np.random.default_rng(seed)
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[:, : W // 2] = (200, 30, 30)  # flat areas: JPEG keeps them within a few levels
    rgb[:, W // 2:] = (20, 40, 220)
    depth = rng.uniform(0.3, 6.0, (H, W)).astype(np.float32)
    depth[0, 0] = 0.0  # no reading
    return rgb, depth


def test_png_frames_round_trip_exactly_and_depth_to_the_millimetre():
    rgb, depth = _images()
    seq, frame, k = decode_frame(encode_frame(rgb, depth, 12.5, K, 7, colour_format="png"))
    assert seq == 7 and frame.stamp_s == 12.5 and k == K
    np.testing.assert_array_equal(frame.rgb, rgb)
    assert np.abs(frame.depth - depth).max() <= 0.0005 + 1e-6 and frame.depth[0, 0] == 0.0


def test_bad_payloads_are_refused_with_a_reason():
    rgb, depth = _images()
    good = encode_frame(rgb, depth, 1.0, K, 1)
    flipped = bytearray(good)
    flipped[60] ^= 0xFF
    for bad, reason in [(good[:30], "malformed"), (b"XX" + good[2:], "malformed"), (bytes(flipped), "malformed"),
                        (good[:2] + b"\x09" + good[3:], "wrong_version"), (b"\0" * (9 * 1024 * 1024), "oversized")]:
        with pytest.raises(MessageError) as e:
            decode_frame(bad)
        assert e.value.reason.value == reason
    with pytest.raises(ValueError, match="aligned"):
        encode_frame(rgb, depth[:10], 1.0, K, 1)


def test_ground_reads_the_latest_frame_and_reports_silence(zenoh_pair):
    onboard, ground, did = zenoh_pair
    sub = FpvSubscriber(ground, did, stale_after_s=0.3)
    pub = FpvPublisher(onboard, did)
    try:
        assert isinstance(sub, FrameSource)
        with pytest.raises(SensorError, match="no FPV frame"):
            sub.read()
        rgb, depth = _images()
        time.sleep(0.3)  # the subscriber's declaration reaches the publisher's side
        for i in range(3):
            pub.publish(rgb, depth, 10.0 + i, K)
            time.sleep(0.02)
        assert wait_until(lambda: sub.counters.counts["accepted"] >= 3)
        frame = sub.read()
        assert frame.stamp_s == 12.0 and sub.intrinsics == K
        assert np.abs(frame.rgb.astype(int) - rgb).mean() < 3.0  # JPEG at quality 90
        assert np.abs(frame.depth - depth).max() <= 0.0005 + 1e-6
        ground.put(Keys(did).fpv, b"garbage")  # counted, the stream goes on
        assert wait_until(lambda: sub.counters.counts["malformed"] == 1)
        time.sleep(0.4)
        with pytest.raises(SensorError, match="silent"):
            sub.read()
    finally:
        pub.close()
        sub.close()


def test_over_tls_only_the_onboard_identity_may_publish_frames(tls_sessions):
    ground = tls_sessions("ground", listen=True)
    onboard = tls_sessions("onboard", listen=False)
    other_ground = tls_sessions("ground", listen=False)  # signed by the CA, but not the drone's role
    did = tls_sessions.drone_id
    sub = FpvSubscriber(ground, did)
    rgb, depth = _images()
    time.sleep(0.5)
    FpvPublisher(other_ground, did).publish(rgb, depth, 1.0, K)
    FpvPublisher(onboard, did).publish(rgb, depth, 2.0, K)
    assert wait_until(lambda: sub.counters.counts["accepted"] >= 1)
    time.sleep(0.3)
    assert sub.counters.counts["accepted"] == 1 and sub.read().stamp_s == 2.0
    sub.close()


def test_realsense_publisher_says_how_to_install_pyrealsense2(zenoh_pair):
    try:
        import pyrealsense2  # noqa: F401
    except ImportError:
        with pytest.raises(SensorError, match="pip install pyrealsense2"):
            RealSensePublisher(FpvPublisher(zenoh_pair[0], zenoh_pair[2]))
    else:  # pragma: no cover - a machine with the SDK but (here) no camera
        pytest.skip("pyrealsense2 is installed; the camera test needs the hardware")
