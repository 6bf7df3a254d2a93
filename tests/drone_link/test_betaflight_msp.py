"""MSP codec and the serial transport, on a pty pair (a real serial-like device) — no firmware needed."""

from __future__ import annotations

import os
import struct
import threading
import time
import tty

import pytest

from drone_link.vehicles.betaflight.msp import (
    ARMING_DISABLE_NAMES,
    GYRO_DPS_PER_COUNT,
    MspCode,
    MspDecoder,
    crc8_dvb_s2,
    encode_v1,
    encode_v2,
    pack_set_raw_rc,
    parse_attitude,
    parse_raw_imu,
    parse_status_ex,
)
from drone_link.vehicles.betaflight.msp_client import MspClient, MspPortError, MspTimeout

pytest.importorskip("serial")


def test_v1_frame_layout_and_checksum():
    f = encode_v1(MspCode.ATTITUDE)
    assert f == b"$M<\x00\x6c\x6c"  # size 0, cmd 108, xor = 108
    payload = bytes([1, 2, 3])
    f = encode_v1(200, payload, ">")
    assert f[:3] == b"$M>" and f[3] == 3 and f[4] == 200 and f[5:8] == payload
    assert f[8] == 3 ^ 200 ^ 1 ^ 2 ^ 3


def test_crc8_dvb_s2_known_value():
    # the check value of CRC-8/DVB-S2 over "123456789"
    assert crc8_dvb_s2(b"123456789") == 0xBC


def test_decoder_round_trip_v1_v2_in_odd_chunks_with_noise():
    stream = (b"garbage$" + encode_v1(105, b"\x01\x02", ">") + b"\r\nCLI text\r\n"
              + encode_v2(0x1F01, bytes(i % 256 for i in range(300)), ">") + encode_v1(150, b"", "!"))
    dec = MspDecoder()
    frames = []
    for i in range(0, len(stream), 7):
        frames += dec.feed(stream[i:i + 7])
    assert [(f.version, f.cmd, f.direction) for f in frames] == [(1, 105, ">"), (2, 0x1F01, ">"), (1, 150, "!")]
    assert frames[1].payload == bytes(i % 256 for i in range(300)) and frames[2].is_error


def test_decoder_drops_bad_checksum():
    bad = bytearray(encode_v1(108, b"\x00" * 6, ">"))
    bad[-1] ^= 0xFF
    dec = MspDecoder()
    assert dec.feed(bytes(bad) + encode_v1(108, b"\x01" * 6, ">"))[0].payload == b"\x01" * 6
    assert dec.bad_checksums == 1


def _status_ex_payload(modes: int, arming: int, extra_mode_bytes: int = 1) -> bytes:
    head = struct.pack("<HHHIBH", 125, 0, 0x21, modes, 0, 3) + bytes([3, 0])
    return head + bytes([extra_mode_bytes]) + b"\x00" * extra_mode_bytes + bytes([29]) + struct.pack("<I", arming) + b"\x00" * 4


def test_status_ex_arming_flags_by_name():
    calib, throttle = 1 << ARMING_DISABLE_NAMES.index("CALIB"), 1 << ARMING_DISABLE_NAMES.index("THROTTLE")
    st = parse_status_ex(_status_ex_payload(0, calib | throttle))
    assert st.arming_blocks == ["THROTTLE", "CALIB"] and not st.armed and st.cycle_time_us == 125
    assert parse_status_ex(_status_ex_payload(1, 0, extra_mode_bytes=2)).armed


def test_attitude_raw_imu_and_set_raw_rc_payloads():
    att = parse_attitude(struct.pack("<hhh", -123, 45, 270))
    assert (att.roll_deg, att.pitch_deg, att.yaw_deg) == (-12.3, 4.5, 270.0)
    imu = parse_raw_imu(struct.pack("<9h", 0, 0, 256, 16384, -16384, 0, 0, 0, 0))
    assert imu.acc == (0, 0, 256) and imu.gyro_dps[0] == pytest.approx(16384 * GYRO_DPS_PER_COUNT)
    assert pack_set_raw_rc([1500, 1500, 1000, 1500, 2000]) == struct.pack("<5H", 1500, 1500, 1000, 1500, 2000)
    with pytest.raises(ValueError):
        pack_set_raw_rc([1500, 1500, 3000, 1500])


# ---- serial transport on a pty ----------------------------------------------------------------------------------

@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    os.close(master)
    os.close(slave)


def test_absent_port_is_a_clear_error():
    with pytest.raises(MspPortError, match="cannot open the MSP port '/dev/ttyNOPE0'"):
        MspClient("/dev/ttyNOPE0")


def test_silent_port_times_out_instead_of_hanging(pty_pair):
    _master, path = pty_pair
    client = MspClient(path, timeout=0.3)
    t0 = time.monotonic()
    with pytest.raises(MspTimeout, match="no MSP reply to MSP_STATUS_EX"):
        client.status_ex()
    assert time.monotonic() - t0 < 1.0
    client.close()


def _fake_fc(master: int, stop: threading.Event, seen: list) -> None:
    """Answer MSP v1 requests on the pty's master side as a flight controller would."""
    dec = MspDecoder()
    replies = {MspCode.ATTITUDE: struct.pack("<hhh", 50, -20, 90),
               MspCode.STATUS_EX: _status_ex_payload(0, 1 << ARMING_DISABLE_NAMES.index("BOOTGRACE")),
               MspCode.SET_RAW_RC: b""}
    os.set_blocking(master, False)
    while not stop.is_set():
        try:
            data = os.read(master, 256)
        except BlockingIOError:
            time.sleep(0.002)
            continue
        for frame in dec.feed(data):
            seen.append((frame.cmd, frame.payload))
            os.write(master, encode_v1(frame.cmd, replies.get(frame.cmd, b""), ">"))


def test_requests_and_rc_over_a_pty(pty_pair):
    master, path = pty_pair
    stop, seen = threading.Event(), []
    th = threading.Thread(target=_fake_fc, args=(master, stop, seen), daemon=True)
    th.start()
    try:
        client = MspClient(path, timeout=1.0)
        assert client.attitude().roll_deg == 5.0
        assert client.status_ex().arming_blocks == ["BOOTGRACE"]
        client.set_raw_rc([1500, 1500, 1000, 1500, 1000, 1000], wait=True)
        assert (MspCode.SET_RAW_RC, struct.pack("<6H", 1500, 1500, 1000, 1500, 1000, 1000)) in seen
        client.close()
    finally:
        stop.set()
        th.join(1.0)


# ---- the onboard CLI on the serial path: bad ports are clear errors, never a hang ----------------------------------

def _onboard_serial(port: str, timeout: float = 60.0) -> tuple[int, str, float]:
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "server.cli", "onboard", "--vehicle", "betaflight-serial", "--port",
                           port, "--listen", "tcp/127.0.0.1:0"], cwd=repo, capture_output=True, text=True,
                          timeout=timeout)
    return proc.returncode, proc.stderr + proc.stdout, time.monotonic() - t0


def test_onboard_serial_absent_port_exits_with_the_reason():
    rc, out, _ = _onboard_serial("/dev/ttyNOPE0")
    assert rc == 2 and "cannot open the MSP port '/dev/ttyNOPE0'" in out, out


def test_onboard_serial_silent_port_exits_with_the_reason(pty_pair):
    _master, path = pty_pair  # a port that opens and never answers: no firmware behind it
    rc, out, wall = _onboard_serial(path)
    assert rc == 2 and "no MSP reply" in out and "is a Betaflight flight controller on this port" in out, out
    assert wall < 45.0  # start-up of the CLI + three 1 s telemetry timeouts, never a hang
