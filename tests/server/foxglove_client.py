"""A minimal Foxglove WebSocket client for the tests: the ``foxglove.websocket.v1`` protocol as the ws-protocol
specification has it (JSON ``serverInfo`` / ``advertise`` / ``subscribe``, binary ``MessageData`` frames: opcode
0x01, uint32 subscription id, uint64 log time, payload), on the ``websockets`` package, in a thread of its own so it
reads while the test's mission runs. Payloads are decoded with mcap_ros2 from the advertised ``ros2msg`` schema."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time
from collections import defaultdict
from typing import Any

from mcap_ros2._dynamic import generate_dynamic

PROTOCOL = "foxglove.websocket.v1"
MESSAGE_DATA = 0x01


class FoxgloveClient:
    """Connects to ``url``, subscribes to ``topics`` as soon as they are advertised and keeps every decoded
    message by topic until :meth:`close`."""

    def __init__(self, url: str, topics: list[str], *, subprotocol: str = PROTOCOL, timeout_s: float = 20.0) -> None:
        self.url, self.wanted, self.subprotocol = url, set(topics), subprotocol
        self.server_info: dict | None = None
        self.negotiated: str | None = None
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self.messages: dict[str, list[Any]] = defaultdict(list)
        self.log_times: dict[str, list[int]] = defaultdict(list)
        self.errors: list[BaseException] = []
        self.subscribed = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self._thread.start()
        if not self.subscribed.wait(timeout_s):
            self.close()
            raise TimeoutError(f"not subscribed to {sorted(self.wanted)} within {timeout_s} s: {self.errors}")

    async def _run(self) -> None:
        from websockets.asyncio.client import connect

        try:
            async with connect(self.url, subprotocols=[self.subprotocol], max_size=None) as ws:
                self.negotiated = ws.subprotocol
                subs: dict[int, tuple[str, Any]] = {}
                while not self._stop.is_set():
                    try:
                        frame = await asyncio.wait_for(ws.recv(), 0.2)
                    except TimeoutError:
                        continue
                    if isinstance(frame, bytes):
                        op, sub_id, log_time = struct.unpack_from("<BIQ", frame)
                        if op == MESSAGE_DATA and sub_id in subs:
                            topic, decode = subs[sub_id]
                            self.messages[topic].append(decode(frame[13:]))
                            self.log_times[topic].append(log_time)
                        continue
                    msg = json.loads(frame)
                    if msg["op"] == "serverInfo":
                        self.server_info = msg
                    elif msg["op"] == "advertise":
                        new = []
                        for ch in msg["channels"]:
                            self.channels[ch["topic"]] = ch
                            if ch["topic"] in self.wanted:
                                assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg", ch
                                sub_id = len(subs) + 1
                                decode = generate_dynamic(ch["schemaName"], ch["schema"])[ch["schemaName"]]
                                subs[sub_id] = (ch["topic"], decode)
                                new.append({"id": sub_id, "channelId": ch["id"]})
                        if new:
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                        if self.wanted <= {t for t, _ in subs.values()}:
                            self.subscribed.set()
        except BaseException as e:  # noqa: BLE001 - handed to the test
            self.errors.append(e)

    def drain(self, quiet_s: float = 0.5, timeout_s: float = 10.0) -> None:
        """Wait until nothing has arrived for ``quiet_s`` (what was sent is in)."""
        deadline, last, quiet_since = time.monotonic() + timeout_s, -1, time.monotonic()
        while time.monotonic() < deadline:
            n = sum(len(m) for m in self.messages.values())
            if n != last:
                last, quiet_since = n, time.monotonic()
            elif time.monotonic() - quiet_since >= quiet_s:
                return
            time.sleep(0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
