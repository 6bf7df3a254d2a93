"""MultiWii Serial Protocol (MSP) v1 and v2: frames, checksums, a stream decoder, and the payloads we use.

v1: ``$M<`` (request) / ``$M>`` (reply) / ``$M!`` (error), size u8, cmd u8, payload, XOR of size, cmd, payload.
v2: ``$X<`` / ``$X>`` / ``$X!``, flag u8, cmd u16 LE, size u16 LE, payload, CRC-8/DVB-S2 of flag..payload.
Betaflight answers a request in the version it came in. Payloads are little-endian (see ``msp/msp.c``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum


class MspCode(IntEnum):
    API_VERSION = 1
    FC_VARIANT = 2
    STATUS = 101
    RAW_IMU = 102
    MOTOR = 104
    RC = 105
    ATTITUDE = 108
    STATUS_EX = 150
    SET_RAW_RC = 200


class MspError(RuntimeError):
    """A malformed frame, or an error reply from the flight controller."""


# bit i of MSP_STATUS_EX's arming-disable word, as ``fc/runtime_config.c`` names them (Betaflight 4.6)
ARMING_DISABLE_NAMES = (
    "NOGYRO", "FAILSAFE", "RXLOSS", "NOT_DISARMED", "BOXFAILSAFE", "RUNAWAY", "CRASH", "THROTTLE", "ANGLE",
    "BOOTGRACE", "NOPREARM", "LOAD", "CALIB", "CLI", "CMS", "BST", "MSP", "PARALYZE", "GPS", "RESCUE_SW",
    "DSHOT_TELEM", "REBOOT_REQD", "DSHOT_BBANG", "NO_ACC_CAL", "MOTOR_PROTO", "FLIP_SWITCH", "ALT_HOLD_SW",
    "POS_HOLD_SW", "ARM_SWITCH",
)


def crc8_dvb_s2(data: bytes, crc: int = 0) -> int:
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0xD5) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def _xor(data: bytes) -> int:
    c = 0
    for b in data:
        c ^= b
    return c


def encode_v1(cmd: int, payload: bytes = b"", direction: str = "<") -> bytes:
    if cmd > 255 or len(payload) > 255:
        raise ValueError(f"MSP v1 carries cmd <= 255 and <= 255 payload bytes (cmd {cmd}, {len(payload)} B)")
    body = bytes([len(payload), cmd]) + payload
    return b"$M" + direction.encode() + body + bytes([_xor(body)])


def encode_v2(cmd: int, payload: bytes = b"", direction: str = "<", flag: int = 0) -> bytes:
    body = struct.pack("<BHH", flag, cmd, len(payload)) + payload
    return b"$X" + direction.encode() + body + bytes([crc8_dvb_s2(body)])


@dataclass(frozen=True)
class MspFrame:
    version: int       # 1 or 2
    direction: str     # '<' request, '>' reply, '!' error reply
    cmd: int
    payload: bytes

    @property
    def is_error(self) -> bool:
        return self.direction == "!"


class MspDecoder:
    """Feed bytes in any chunking; ``feed`` returns the complete frames. Bytes outside frames (CLI text,
    line noise) are skipped; a frame with a bad checksum is dropped and counted in ``bad_checksums``."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.bad_checksums = 0

    def feed(self, data: bytes) -> list[MspFrame]:
        self._buf += data
        frames = []
        while True:
            start = self._buf.find(b"$")
            if start < 0:
                self._buf.clear()
                return frames
            del self._buf[:start]
            if len(self._buf) < 3:
                return frames
            kind, direction = chr(self._buf[1]), chr(self._buf[2])
            if kind not in "MX" or direction not in "<>!":
                del self._buf[:1]
                continue
            frame, used = (self._parse_v1 if kind == "M" else self._parse_v2)(direction)
            if used == 0:
                return frames  # incomplete
            del self._buf[:used]
            if frame is not None:
                frames.append(frame)

    def _parse_v1(self, direction: str) -> tuple[MspFrame | None, int]:
        b = self._buf
        if len(b) < 6:
            return None, 0
        size, cmd = b[3], b[4]
        end = 5 + size
        if len(b) < end + 1:
            return None, 0
        if _xor(bytes(b[3:end])) != b[end]:
            self.bad_checksums += 1
            return None, end + 1
        return MspFrame(1, direction, cmd, bytes(b[5:end])), end + 1

    def _parse_v2(self, direction: str) -> tuple[MspFrame | None, int]:
        b = self._buf
        if len(b) < 9:
            return None, 0
        _flag, cmd, size = struct.unpack_from("<BHH", b, 3)
        end = 8 + size
        if len(b) < end + 1:
            return None, 0
        if crc8_dvb_s2(bytes(b[3:end])) != b[end]:
            self.bad_checksums += 1
            return None, end + 1
        return MspFrame(2, direction, cmd, bytes(b[8:end])), end + 1


# ---- payloads ------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class StatusEx:
    """MSP_STATUS_EX: armed (flight-mode bit 0 = BOXARM), the arming-disable word, PID cycle time [µs]."""

    cycle_time_us: int
    mode_flags: int
    arming_disable_flags: int
    cpu_load: int

    @property
    def armed(self) -> bool:
        return bool(self.mode_flags & 1)

    @property
    def arming_blocks(self) -> list[str]:
        """Names of the active arming-disable flags, lowest bit first (e.g. ['CALIB', 'ARM_SWITCH'])."""
        return [name for i, name in enumerate(ARMING_DISABLE_NAMES) if self.arming_disable_flags >> i & 1]


def parse_status_ex(p: bytes) -> StatusEx:
    if len(p) < 16:
        raise MspError(f"MSP_STATUS_EX payload of {len(p)} bytes is too short")
    cycle, _i2c, _sensors, modes, _profile, load = struct.unpack_from("<HHHIBH", p, 0)
    extra_modes = p[15] & 0x0F
    off = 16 + extra_modes
    if len(p) < off + 5:
        raise MspError(f"MSP_STATUS_EX payload of {len(p)} bytes ends before the arming flags")
    (arming,) = struct.unpack_from("<I", p, off + 1)  # after the flag-count byte
    return StatusEx(cycle_time_us=cycle, mode_flags=modes, arming_disable_flags=arming, cpu_load=load)


@dataclass(frozen=True)
class Attitude:
    """MSP_ATTITUDE in Betaflight's convention: roll, pitch [deg] (0.1° on the wire), heading [deg]."""

    roll_deg: float
    pitch_deg: float
    yaw_deg: float


def parse_attitude(p: bytes) -> Attitude:
    if len(p) < 6:
        raise MspError(f"MSP_ATTITUDE payload of {len(p)} bytes is too short")
    r, pt, y = struct.unpack_from("<hhh", p, 0)
    return Attitude(r / 10.0, pt / 10.0, float(y))


# MSP_RAW_IMU's gyro is gyroRateDps() = filtered rate / the driver's scale, i.e. counts of a ±2000 deg/s sensor
# (GYRO_SCALE_2000DPS, the scale of the SITL's virtual gyro and of the MPU/ICM/BMI drivers)
GYRO_DPS_PER_COUNT = 2000.0 / 32768.0


@dataclass(frozen=True)
class RawImu:
    """MSP_RAW_IMU: accelerometer (counts, acc_1G per g), gyro [deg/s] on Betaflight's roll/pitch/yaw axes."""

    acc: tuple[int, int, int]
    gyro_dps: tuple[float, float, float]


def parse_raw_imu(p: bytes) -> RawImu:
    if len(p) < 12:
        raise MspError(f"MSP_RAW_IMU payload of {len(p)} bytes is too short")
    v = struct.unpack_from("<6h", p, 0)
    return RawImu(acc=v[0:3], gyro_dps=tuple(c * GYRO_DPS_PER_COUNT for c in v[3:6]))


def pack_set_raw_rc(channels_us) -> bytes:
    """MSP_SET_RAW_RC payload: up to 18 channels [µs] as u16, in the receiver's channel order (AETR + AUX)."""
    ch = [int(round(c)) for c in channels_us]
    if not 4 <= len(ch) <= 18 or not all(800 <= c <= 2200 for c in ch):
        raise ValueError(f"RC channels must be 4..18 values in 800..2200 µs, got {ch}")
    return struct.pack(f"<{len(ch)}H", *ch)


def parse_u16_list(p: bytes) -> list[int]:
    return list(struct.unpack(f"<{len(p) // 2}H", p[: len(p) // 2 * 2]))
