"""The two RC transports of the adapter, and the motion-capture pose receiver.

- :class:`UdpRcLink`: RC packets to Betaflight SITL (UDP, ``<d16H``).
- :class:`MspRcLink`: ``MSP_SET_RAW_RC`` over the MSP port of a real board (receiver set to MSP, ``feature RX_MSP``).
- :class:`PoseReceiver`: the simulated motion-capture stream (``flight_sim.MOCAP`` packets); a VICON/OptiTrack
  client for the real vehicle would offer the same ``latest()``.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass

import numpy as np

from drone_link.vehicles.betaflight.msp_client import MspClient
from drone_link.vehicles.betaflight.sitl_packets import MOCAP, mocap_unpack, pack_rc


class UdpRcLink:
    def __init__(self, host: str, port: int) -> None:
        self.addr = (host, port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sent = 0

    def send(self, channels: list[int]) -> None:
        self._sock.sendto(pack_rc(time.monotonic(), channels), self.addr)
        self.sent += 1

    def close(self) -> None:
        self._sock.close()


class MspRcLink:
    def __init__(self, msp: MspClient) -> None:
        self.msp = msp
        self.sent = 0

    def send(self, channels: list[int]) -> None:
        self.msp.set_raw_rc(channels)
        self.sent += 1

    def close(self) -> None:
        pass


@dataclass(frozen=True)
class PoseSample:
    """A motion-capture pose: ``t`` = capture time on time.monotonic [s]."""

    t: float
    position: np.ndarray
    quaternion: np.ndarray


class PoseReceiver:
    """Receives pose packets on a UDP port in a thread; ``latest()`` returns the newest sample (or None)."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.settimeout(0.1)
        self._latest: PoseSample | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mocap-rx", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(256)
            except socket.timeout:
                continue
            except OSError:
                return
            if len(data) < MOCAP.size:
                continue
            t, p, q = mocap_unpack(data)
            with self._lock:
                self._latest = PoseSample(t, p, q)

    def latest(self) -> PoseSample | None:
        with self._lock:
            return self._latest

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._sock.close()
