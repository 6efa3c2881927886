"""A small rosbridge v2 server for tests: speaks subscribe / advertise / publish JSON.

It records what clients send, pushes messages to subscribers on request, and can drop every
connection to test reconnects. Bound to 127.0.0.1 on a free port.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time

import websockets


class RosbridgeTestServer:
    def __init__(self) -> None:
        self.received: list[dict] = []
        self.subscriptions: dict[str, set] = {}
        self.connections = 0
        self._clients: set = set()
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        self._ready.wait(10)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)

        async def main():
            self._server = await websockets.serve(self._handler, "127.0.0.1", 0)
            self.port = self._server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._server.wait_closed()

        self._loop.run_until_complete(main())

    async def _handler(self, ws) -> None:
        self.connections += 1
        self._clients.add(ws)
        try:
            async for raw in ws:
                msg = json.loads(raw)
                self.received.append(msg)
                if msg.get("op") == "subscribe":
                    self.subscriptions.setdefault(msg["topic"], set()).add(ws)
        except websockets.ConnectionClosed:
            pass
        finally:
            self._clients.discard(ws)
            for subs in self.subscriptions.values():
                subs.discard(ws)

    def publish(self, topic: str, msg: dict) -> int:
        """Send `msg` on `topic` to every subscriber; returns how many got it."""
        subs = list(self.subscriptions.get(topic, ()))
        payload = json.dumps({"op": "publish", "topic": topic, "msg": msg})
        for ws in subs:
            asyncio.run_coroutine_threadsafe(ws.send(payload), self._loop).result(5)
        return len(subs)

    def drop_clients(self) -> None:
        for ws in list(self._clients):
            asyncio.run_coroutine_threadsafe(ws.close(), self._loop).result(5)

    def wait_for(self, pred, timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        self._loop.call_soon_threadsafe(self._server.close)
        self._thread.join(5)
