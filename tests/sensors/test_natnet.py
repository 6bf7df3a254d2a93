"""The NatNet client against a real UDP stream whose packets follow the SDK's documented layout."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from sensors.base import PoseSource, SensorError
from sensors.natnet import NatNetConfig, NatNetPoseSource, motive_to_enu
from tests.sensors.conftest import wait_until
from tests.sensors.natnet_server import Body, FakeMotive, frame


def _client(server: FakeMotive, **kw) -> NatNetPoseSource:
    return NatNetPoseSource(NatNetConfig(server_address="127.0.0.1", command_port=server.port, multicast_group=None,
                                         local_address="127.0.0.1", **kw))


@pytest.mark.parametrize("version", [(4, 1), (3, 1)])
def test_named_bodies_in_enu_with_lost_tracking_and_a_stale_stream(version):
    # Motive Y-up: the drone 1.2 m up at x=0.5, 2 m towards -z (= +y ours); yawed 90° about Motive's up axis
    half = math.radians(90) / 2
    drone = Body(1, "drone", (0.5, 1.2, -2.0), (0.0, math.sin(half), 0.0, math.cos(half)))
    box = Body(7, "blue_box", (-1.0, 0.1, 0.5))
    server = FakeMotive([drone, box], version=version)
    src = _client(server)
    try:
        assert isinstance(src, PoseSource)
        assert src.version == version
        for n in range(5):
            server.send_frame(n)
            time.sleep(0.005)
        assert wait_until(lambda: {"drone", "blue_box"} <= set(src.latest()) and src.counters.frames >= 5)
        poses = src.latest()  # after the last of the five frames: stamps no longer move
        np.testing.assert_allclose(poses["drone"].position, [0.5, 2.0, 1.2], atol=1e-6)
        np.testing.assert_allclose(poses["blue_box"].position, [-1.0, -0.5, 0.1], atol=1e-6)
        # a rotation about Motive's up (y) axis is a yaw about our z
        q = poses["drone"].quaternion
        np.testing.assert_allclose(q, [math.cos(half), 0.0, 0.0, math.sin(half)], atol=1e-6)
        assert poses["drone"].tracked and src.counters.model_definitions >= 1

        # the box loses tracking: last good pose, marked lost, its stamp no longer moves
        stamp_before = poses["blue_box"].stamp_s
        box.tracked, box.position = False, (0.0, 0.0, 0.0)
        server.send_frame(10)
        assert wait_until(lambda: not src.latest()["blue_box"].tracked)
        lost = src.latest()["blue_box"]
        np.testing.assert_allclose(lost.position, [-1.0, -0.5, 0.1], atol=1e-6)
        assert lost.stamp_s == stamp_before

        # the stream stops: the drone keeps its last stamp, which ages
        last = src.latest()["drone"].stamp_s
        time.sleep(0.3)
        assert src.latest()["drone"].stamp_s == last and time.monotonic() - last >= 0.3
    finally:
        src.close()
        server.close()


def test_malformed_and_truncated_datagrams_are_counted_not_fatal():
    drone = Body(1, "drone", (0.0, 1.0, 0.0))
    server = FakeMotive([drone])
    src = _client(server)
    try:
        good = frame(1, [drone], (4, 1))
        server.send(good[: len(good) // 2])                 # truncated: header count larger than the datagram
        half = good[: len(good) // 2]
        server.send(half[:2] + (len(half) - 4).to_bytes(2, "little") + half[4:])  # consistent header, body cut
        server.send(b"\x07")                                 # not even a header
        bad_count = bytearray(good)
        bad_count[8:12] = (2_000_000_000).to_bytes(4, "little")  # impossible marker-set count
        server.send(bytes(bad_count))
        assert wait_until(lambda: src.counters.rejected["malformed"] >= 4)
        server.send_frame(2)  # the client is still alive and parses the next good frame
        assert wait_until(lambda: "drone" in src.latest())
        np.testing.assert_allclose(src.latest()["drone"].position, [0.0, 0.0, 1.0], atol=1e-6)
    finally:
        src.close()
        server.close()


def test_unnamed_bodies_until_the_model_definitions_arrive_and_keepalives():
    drone = Body(3, "drone", (0.0, 1.0, 0.0))
    server = FakeMotive([drone], answer_modeldef=False)
    src = _client(server, keepalive_s=0.05)
    try:
        server.send_frame(1)
        assert wait_until(lambda: "id:3" in src.latest())
        server.answer_modeldef = True
        time.sleep(0.6)  # the client asks again (rate-limited) when a frame carries an unnamed id
        server.send_frame(2)
        assert wait_until(lambda: "drone" in src.latest())
        assert "id:3" not in src.latest()
        assert server.modeldef_requests >= 2
        assert wait_until(lambda: server.keepalives >= 2)  # unicast: Motive drops quiet clients
    finally:
        src.close()
        server.close()


def test_no_server_and_unsupported_versions_are_refused_clearly():
    with pytest.raises(SensorError, match="no NatNet server answered"):
        NatNetPoseSource(NatNetConfig(command_port=9, multicast_group=None, local_address="127.0.0.1",
                                      connect_timeout_s=0.3))
    with pytest.raises(ValueError, match="not supported"):
        NatNetPoseSource(NatNetConfig(multicast_group=None, local_address="127.0.0.1", version=(2, 9)))


def test_z_up_streams_pass_through():
    p, q = motive_to_enu((1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 2.0), up_axis="z")
    np.testing.assert_allclose(p, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0])
