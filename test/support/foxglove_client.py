"""A test client of the Foxglove WebSocket protocol (``foxglove.sdk.v1``) with ``websockets``.

It runs its own asyncio loop in a thread, subscribes to every channel the server advertises
(also ones advertised later) and keeps every message: the JSON control messages and, per
topic, the payloads of the binary message frames (opcode 1: ``u32`` subscription id, ``u64``
log time, the message bytes).
"""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 1


class FoxgloveClient:
    """Connects to ``ws://host:port``; ``messages[topic]`` fills in as frames arrive."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.url = f"ws://{host}:{port}"
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, dict[str, Any]] = {}  # channel id -> advertised channel
        self.messages: dict[str, list[bytes]] = {}
        self.errors: list[str] = []
        self._subs: dict[int, str] = {}  # subscription id -> topic
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self._thread.start()

    async def _main(self) -> None:
        import websockets

        try:
            async with websockets.connect(self.url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
                while not self._stop.is_set():
                    try:
                        frame = await asyncio.wait_for(ws.recv(), 0.05)
                    except asyncio.TimeoutError:
                        continue
                    if isinstance(frame, str):
                        await self._control(ws, json.loads(frame))
                    elif frame[0] == MESSAGE_DATA:
                        sub, _ = struct.unpack_from("<IQ", frame, 1)
                        with self._lock:
                            self.messages.setdefault(self._subs[sub], []).append(bytes(frame[13:]))
        except Exception as exc:  # noqa: BLE001 - reported to the test
            self.errors.append(repr(exc))

    async def _control(self, ws: Any, msg: dict[str, Any]) -> None:
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            subs = []
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch
                sid = len(self._subs) + 1
                self._subs[sid] = ch["topic"]
                subs.append({"id": sid, "channelId": ch["id"]})
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def topics(self) -> set[str]:
        return {c["topic"] for c in self.channels.values()}

    def got(self, topic: str) -> list[bytes]:
        with self._lock:
            return list(self.messages.get(topic, ()))

    def wait(self, until: Callable[[], bool], spin: Callable[[], None], timeout: float, what: str) -> None:
        """Spin (the test's executor) until ``until()``; AssertionError naming ``what`` after ``timeout`` s."""
        end = time.monotonic() + timeout
        while not until():
            assert not self.errors, self.errors
            assert time.monotonic() < end, f"timed out waiting for {what}"
            spin()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
