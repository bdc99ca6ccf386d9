"""``catavs bench loop --view``: the loop rate with a Foxglove viewer connected against without.

The viewer is :class:`~catavs.view.server.LiveView` (started once the launch's router is up) and a
WebSocket client (the ``websockets`` library, Foxglove WebSocket protocol v1) in a thread that
subscribes to every channel as it is advertised and decodes every message, as Foxglove would.
"""

from __future__ import annotations

import asyncio
import json
import threading

from catavs.bench.loop import bench_loop
from catavs.runtime.config import free_port
from catavs.view.server import LiveView

__all__ = ["bench_loop_view"]


async def _drain(port: int, stop: threading.Event, counts: dict) -> None:
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                                  max_size=None) as ws:
        subscribed: set[int] = set()
        while not stop.is_set():
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=0.2)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, str):
                op = json.loads(frame)
                if op.get("op") == "advertise":
                    new = [c["id"] for c in op["channels"] if c["id"] not in subscribed]
                    subscribed.update(new)
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": cid, "channelId": cid} for cid in new]}))
            elif frame[0] == 1:
                json.loads(frame[13:])
                counts["messages"] = counts.get("messages", 0) + 1
                counts["bytes"] = counts.get("bytes", 0) + len(frame)


def bench_loop_view(scenario: str = "arm-eye-in-hand", max_steps: int | None = None, image_rate_hz: float = 10.0,
                    image_scale: float = 0.5) -> dict:
    """``bench_loop`` without, then with a viewer; ``rate_ratio_with_view`` = with / without."""
    without = bench_loop(scenario, max_steps)
    holder: dict = {}
    stop = threading.Event()
    counts: dict = {}

    def during(lx, step: int) -> None:
        if "view" in holder:
            return
        view = LiveView(lx.port, port=free_port(), image_rate_hz=image_rate_hz, image_scale=image_scale)
        view.start()
        holder["view"] = view
        thread = threading.Thread(target=lambda: asyncio.run(_drain(view.port, stop, counts)), daemon=True)
        thread.start()
        holder["thread"] = thread

    try:
        with_view = bench_loop(scenario, max_steps, during_extra=during)
    finally:
        stop.set()
        if "thread" in holder:
            holder["thread"].join(timeout=10)
        if "view" in holder:
            holder["view"].stop()
    r0, r1 = without["distributed"]["loop_rate_hz"], with_view["distributed"]["loop_rate_hz"]
    return {"scenario": scenario, "without_view": without["distributed"], "with_view": with_view["distributed"],
            "viewer": {"messages_received": counts.get("messages", 0), "bytes_received": counts.get("bytes", 0),
                       "image_rate_hz": image_rate_hz, "image_scale": image_scale,
                       "relay": dict(holder["view"].counters) if "view" in holder else {}},
            "rate_ratio_with_view": r1 / r0 if r0 and r1 else None}
