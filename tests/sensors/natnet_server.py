"""A NatNet server for tests: packets built with ``struct`` from the layout of the NatNet SDK (4.1 and 3.1), sent
over real UDP. It answers NAT_CONNECT with server info and NAT_REQUEST_MODELDEF with the model definitions, and
sends frames of data to whoever pinged it (unicast)."""

from __future__ import annotations

import socket
import struct
import threading
from dataclasses import dataclass


def _msg(msg_id: int, body: bytes) -> bytes:
    return struct.pack("<HH", msg_id, len(body)) + body


def _cstr(s: str) -> bytes:
    return s.encode() + b"\0"


@dataclass
class Body:
    id: int
    name: str
    position: tuple[float, float, float]  # Motive axes (Y up)
    quat_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    tracked: bool = True


def server_info(version: tuple[int, int]) -> bytes:
    name = b"Motive".ljust(256, b"\0")
    return _msg(1, name + bytes([3, 1, 0, 0]) + bytes([version[0], version[1], 0, 0]))


def model_definitions(bodies: list[Body], version: tuple[int, int]) -> bytes:
    v41 = version >= (4, 1)
    sets = []
    ms = _cstr("all") + struct.pack("<i", 2) + _cstr("m1") + _cstr("m2")
    sets.append((0, ms))
    for b in bodies:
        n = 3
        desc = _cstr(b.name) + struct.pack("<ii3f", b.id, -1, 0.0, 0.0, 0.0) + struct.pack("<i", n)
        desc += struct.pack(f"<{3 * n}f", *([0.01] * 3 * n)) + struct.pack(f"<{n}i", *([0] * n))
        if version >= (4, 0):
            desc += b"".join(_cstr(f"{b.name}_{i}") for i in range(n))
        sets.append((1, desc))
    if v41:
        sets.append((5, b"\x07" * 40))  # a camera description: skipped by its byte count
    out = struct.pack("<i", len(sets))
    for kind, desc in sets:
        out += struct.pack("<i", kind) + (struct.pack("<i", len(desc)) if v41 else b"") + desc
    return _msg(5, out)


def frame(number: int, bodies: list[Body], version: tuple[int, int], timestamp: float = 0.0) -> bytes:
    v41 = version >= (4, 1)

    def block(n: int, items: bytes) -> bytes:
        return struct.pack("<i", n) + (struct.pack("<i", len(items)) if v41 else b"") + items

    out = struct.pack("<i", number)
    out += block(1, _cstr("all") + struct.pack("<i", 2) + struct.pack("<6f", *range(6)))  # marker sets
    out += block(1, struct.pack("<3f", 9.0, 9.0, 9.0))  # unlabeled markers
    out += block(len(bodies), b"".join(struct.pack("<i3f4ffh", b.id, *b.position, *b.quat_xyzw, 0.0005,
                                                   1 if b.tracked else 0) for b in bodies))
    out += block(0, b"")  # skeletons
    if v41:
        out += block(0, b"")  # assets
    out += block(2, b"".join(struct.pack("<i3ffhf", i, 0.0, 0.0, 0.0, 0.01, 0, 0.0) for i in range(2)))
    out += block(1, struct.pack("<ii", 1, 1) + struct.pack("<i2f", 2, 1.0, 2.0))  # a force plate
    out += block(0, b"")  # devices
    out += struct.pack("<IId3Q", 0, 0, timestamp, 1, 2, 3)
    if v41:
        out += struct.pack("<II", 0, 0)
    out += struct.pack("<hi", 0, 0)
    return _msg(7, out)


class FakeMotive:
    """Real UDP sockets on loopback: the command port answers pings and model-definition requests."""

    def __init__(self, bodies: list[Body], version: tuple[int, int] = (4, 1), answer_modeldef: bool = True) -> None:
        self.bodies, self.version, self.answer_modeldef = bodies, version, answer_modeldef
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.clients: set[tuple[str, int]] = set()
        self.keepalives = 0
        self.modeldef_requests = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                return
            msg_id = struct.unpack_from("<H", data)[0]
            self.clients.add(addr)
            if msg_id == 0:
                self.sock.sendto(server_info(self.version), addr)
            elif msg_id == 4:
                self.modeldef_requests += 1
                if self.answer_modeldef:
                    self.sock.sendto(model_definitions(self.bodies, self.version), addr)
            elif msg_id == 10:
                self.keepalives += 1

    def send(self, payload: bytes) -> None:
        for addr in list(self.clients):
            self.sock.sendto(payload, addr)

    def send_frame(self, number: int) -> None:
        self.send(frame(number, self.bodies, self.version))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()
