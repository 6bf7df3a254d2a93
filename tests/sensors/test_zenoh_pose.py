"""Poses over real zenoh sessions, and the bridge into the onboard node's motion-capture input."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drone_link.transport.session import free_tcp_port
from drone_link.vehicles.betaflight.links import PoseReceiver
from drone_link.wire.keys import Keys
from drone_link.wire.messages import MessageError
from sensors.base import PoseSource, RigidBodyPose
from sensors.mocap_bridge import PoseForwarder
from sensors.natnet import NatNetConfig, NatNetPoseSource
from sensors.zenoh_pose import ZenohPosePublisher, ZenohPoseSource, decode_pose, encode_pose
from tests.sensors.conftest import wait_until
from tests.sensors.natnet_server import Body, FakeMotive

Q0 = np.array([1.0, 0.0, 0.0, 0.0])


def _pose(name="drone", x=0.5, stamp=1.0, tracked=True):
    return RigidBodyPose(name, np.array([x, -0.2, 1.0]), Q0, stamp, tracked)


def test_payload_round_trip_and_refusals():
    header, pose = decode_pose(encode_pose(_pose(), 7, 3), "drone")
    assert (header.epoch, header.seq) == (7, 3) and pose.name == "drone" and pose.stamp_s == 1.0
    np.testing.assert_allclose(pose.position, [0.5, -0.2, 1.0])
    good = encode_pose(_pose(), 7, 3)
    corrupt = bytearray(good)
    corrupt[25] ^= 1
    nan = RigidBodyPose("drone", np.array([np.nan, 0, 0]), Q0, 1.0)
    skewed = RigidBodyPose("drone", np.zeros(3), np.array([2.0, 0, 0, 0]), 1.0)
    for bad, key, reason in [(bytes(corrupt), "drone", "malformed"), (good[:40], "drone", "malformed"),
                             (encode_pose(nan, 1, 1), "drone", "non_finite"), (encode_pose(skewed, 1, 1), "drone",
                                                                                "malformed"),
                             (good, "other", "malformed"), (good + b"\0" * 100, "drone", "oversized")]:
        with pytest.raises(MessageError) as e:
            decode_pose(bad, key)
        assert e.value.reason.value == reason
    with pytest.raises(ValueError, match="key chunk"):
        encode_pose(_pose(name="drone/../x"), 1, 1)


def test_source_over_real_sessions_lost_bodies_and_replays(zenoh_pair):
    a, b, did = zenoh_pair
    src = ZenohPoseSource(b, did)
    pub = ZenohPosePublisher(a, did)
    try:
        assert isinstance(src, PoseSource)
        time.sleep(0.3)
        pub.publish(_pose(stamp=1.0))
        pub.publish(_pose("blue_box", x=-1.0, stamp=1.0))
        assert wait_until(lambda: {"drone", "blue_box"} <= set(src.latest()))
        first = src.latest()["drone"]
        assert first.tracked and abs(first.stamp_s - time.monotonic()) < 2.0  # arrival on this machine's clock
        pub.publish(_pose(x=9.0, stamp=1.01, tracked=False))  # lost: the last good pose stays, marked
        assert wait_until(lambda: not src.latest()["drone"].tracked)
        np.testing.assert_allclose(src.latest()["drone"].position, [0.5, -0.2, 1.0])
        # a replayed payload (same epoch, old seq) and garbage on the key are counted, not used
        a.put(Keys(did).mocap("drone"), encode_pose(_pose(x=5.0, stamp=1.02), pub.epoch, 1))
        a.put(Keys(did).mocap("drone"), b"junk")
        assert wait_until(lambda: src.counters.counts["out_of_order"] == 1 and src.counters.counts["malformed"] == 1)
        assert src.latest()["drone"].position[0] == 0.5
    finally:
        pub.close()
        src.close()


def test_over_tls_the_vehicle_takes_poses_from_the_ground_only(tls_sessions):
    onboard = tls_sessions("onboard", listen=True)
    ground = tls_sessions("ground", listen=False)
    other_onboard = tls_sessions("onboard", listen=False)  # a valid certificate of the wrong role
    did = tls_sessions.drone_id
    src = ZenohPoseSource(onboard, did)
    time.sleep(0.5)
    ZenohPosePublisher(other_onboard, did).publish(_pose(x=3.0))
    ZenohPosePublisher(ground, did).publish(_pose("blue_box", x=1.0))
    assert wait_until(lambda: "blue_box" in src.latest())
    time.sleep(0.3)
    assert "drone" not in src.latest() and src.counters.counts["accepted"] == 1
    src.close()


def test_bridge_feeds_the_betaflight_adapters_pose_receiver_from_natnet():
    drone = Body(1, "drone", (0.3, 1.1, -0.4))  # Motive Y-up
    server = FakeMotive([drone, Body(2, "blue_box", (1.0, 0.1, 1.0))])
    natnet = NatNetPoseSource(NatNetConfig(command_port=server.port, multicast_group=None, local_address="127.0.0.1"))
    port = free_tcp_port()  # a free number; the receiver binds it for UDP
    receiver = PoseReceiver(port)
    fwd = PoseForwarder(natnet, drone_body="drone", udp_target=("127.0.0.1", port))
    try:
        server.send_frame(1)
        assert wait_until(lambda: "drone" in natnet.latest())
        assert fwd.step() == 1 and fwd.step() == 0  # each new pose once
        assert wait_until(lambda: receiver.latest() is not None)
        sample = receiver.latest()
        np.testing.assert_allclose(sample.position, [0.3, 0.4, 1.1], atol=1e-9)
        assert sample.t == natnet.latest()["drone"].stamp_s
        drone.tracked = False  # lost in Motive: nothing more reaches the vehicle, its estimate goes stale
        server.send_frame(2)
        assert wait_until(lambda: not natnet.latest()["drone"].tracked)
        assert fwd.step() == 0 and fwd.sent_udp == 1
    finally:
        fwd.close()
        receiver.close()
        natnet.close()
        server.close()
