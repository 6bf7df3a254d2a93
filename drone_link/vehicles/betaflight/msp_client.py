"""MSP request/reply over a byte stream: a serial port (a real board's USB VCP or UART) or the SITL's TCP UART.

    msp = MspClient("/dev/ttyACM0")                 # real board (pyserial)
    msp = MspClient("socket://127.0.0.1:5761")      # Betaflight SITL UART1
    msp.status_ex().arming_blocks, msp.attitude(), msp.set_raw_rc([1500, 1500, 1000, 1500, 1000])

An absent port raises :class:`MspPortError` at once; a port that opens but never answers raises
:class:`MspTimeout` after ``timeout`` seconds — never a hang. One lock serialises requests from several threads;
frames sent without waiting (``send``: RC) only wait for the write of a whole frame, never for a pending reply, so
a slow or lost reply to a telemetry request cannot hold back RC (on the serial path Betaflight declares RX loss
after 150 ms without a frame).
"""

from __future__ import annotations

import threading
import time

from drone_link.vehicles.betaflight.msp import (
    Attitude,
    MspCode,
    MspDecoder,
    MspError,
    MspFrame,
    RawImu,
    StatusEx,
    encode_v1,
    encode_v2,
    pack_set_raw_rc,
    parse_attitude,
    parse_raw_imu,
    parse_status_ex,
)


class MspPortError(RuntimeError):
    """The MSP port cannot be opened, or failed while in use."""


class MspTimeout(MspPortError):
    """The port is open but the flight controller did not answer in time."""


def open_port(url: str, baudrate: int, write_timeout: float):
    """A pyserial port for a device path or a pyserial URL (``socket://host:port``)."""
    import serial

    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=0.01, write_timeout=write_timeout)
    except (serial.SerialException, OSError, ValueError) as e:
        raise MspPortError(f"cannot open the MSP port {url!r}: {e}") from e


class MspClient:
    """MSP v1 (or v2 with ``version=2``) client. ``timeout``: seconds to wait for each reply."""

    def __init__(self, url: str, *, baudrate: int = 115200, timeout: float = 1.0, version: int = 1) -> None:
        self.url = url
        self.timeout = timeout
        self._encode = encode_v1 if version == 1 else encode_v2
        self._port = open_port(url, baudrate, timeout)
        self._decoder = MspDecoder()
        self._lock = threading.Lock()        # one request/reply cycle at a time
        self._write_lock = threading.Lock()  # one whole frame at a time on the wire
        self.replies = 0

    # ---- transport -----------------------------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        try:
            with self._write_lock:
                self._port.write(data)
        except Exception as e:  # noqa: BLE001 - pyserial raises several types for a vanished device
            raise MspPortError(f"writing to the MSP port {self.url!r} failed: {e}") from e

    def _read_some(self) -> bytes:
        try:
            return self._port.read(max(1, self._port.in_waiting))  # a pyserial port, or its URL handlers
        except Exception as e:  # noqa: BLE001
            raise MspPortError(f"reading the MSP port {self.url!r} failed: {e}") from e

    def request_many(self, cmds: list[int], payloads: list[bytes] | None = None) -> dict[int, bytes]:
        """Send several requests at once and wait for every reply (one round trip). Raises on an error reply."""
        payloads = payloads or [b""] * len(cmds)
        with self._lock:
            self._write(b"".join(self._encode(c, p) for c, p in zip(cmds, payloads)))
            wanted, got = set(cmds), {}
            deadline = time.monotonic() + self.timeout
            while wanted - got.keys():
                if time.monotonic() > deadline:
                    names = ", ".join(_name(c) for c in sorted(wanted - got.keys()))
                    raise MspTimeout(f"no MSP reply to {names} from {self.url!r} within {self.timeout:.2f} s "
                                     "(is a Betaflight flight controller on this port, with MSP enabled?)")
                for frame in self._decoder.feed(self._read_some()):
                    self._take(frame, wanted, got)
            return got

    def _take(self, frame: MspFrame, wanted: set[int], got: dict[int, bytes]) -> None:
        if frame.cmd not in wanted:
            return  # a late reply to an earlier request (e.g. the ack of a SET_RAW_RC sent without waiting)
        if frame.is_error:
            raise MspError(f"flight controller refused {_name(frame.cmd)}")
        got[frame.cmd] = frame.payload
        self.replies += 1

    def request(self, cmd: int, payload: bytes = b"") -> bytes:
        return self.request_many([cmd], [payload])[cmd]

    def send(self, cmd: int, payload: bytes = b"") -> None:
        """Send without waiting for the acknowledgement (it is skipped when it arrives)."""
        self._write(self._encode(cmd, payload))

    # ---- the messages the adapter uses ----------------------------------------------------------------------------
    def status_ex(self) -> StatusEx:
        return parse_status_ex(self.request(MspCode.STATUS_EX))

    def attitude(self) -> Attitude:
        return parse_attitude(self.request(MspCode.ATTITUDE))

    def raw_imu(self) -> RawImu:
        return parse_raw_imu(self.request(MspCode.RAW_IMU))

    def telemetry(self) -> tuple[StatusEx, Attitude, RawImu]:
        r = self.request_many([MspCode.STATUS_EX, MspCode.ATTITUDE, MspCode.RAW_IMU])
        return (parse_status_ex(r[MspCode.STATUS_EX]), parse_attitude(r[MspCode.ATTITUDE]),
                parse_raw_imu(r[MspCode.RAW_IMU]))

    def set_raw_rc(self, channels_us, wait: bool = False) -> None:
        payload = pack_set_raw_rc(channels_us)
        if wait:
            self.request(MspCode.SET_RAW_RC, payload)
        else:
            self.send(MspCode.SET_RAW_RC, payload)

    def close(self) -> None:
        try:
            self._port.close()
        except Exception:  # noqa: BLE001
            pass


def _name(cmd: int) -> str:
    try:
        return f"MSP_{MspCode(cmd).name}"
    except ValueError:
        return f"MSP command {cmd}"
