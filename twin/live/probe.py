"""A minimal viewer for benchmarks: ``python -m twin.live.probe ws://HOST:PORT``.

Connects with ``websockets`` (subprotocol ``foxglove.sdk.v1``), subscribes to every channel
as it is advertised, counts message data frames until the server goes away, and prints
``{"messages": N, "bytes": B, "channels": C}`` on stdout.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
REFUSED = "Unknown channel ID: "


async def watch(url: str, connect_timeout_s: float = 30.0) -> dict[str, int]:
    import websockets

    deadline = time.monotonic() + connect_timeout_s
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.05)
    counts = {"messages": 0, "bytes": 0, "channels": 0}
    subscribed: set[int] = set()
    try:
        async for frame in ws:
            if isinstance(frame, bytes):
                counts["messages"] += 1
                counts["bytes"] += len(frame)
                continue
            msg = json.loads(frame)
            if msg.get("op") == "status" and msg["message"].startswith(REFUSED):
                # foxglove-sdk 0.30 can refuse a subscribe sent right after a new channel's
                # advertise (it tells the client before it knows the channel for it): again
                cid = int(msg["message"][len(REFUSED) :])
                await asyncio.sleep(0.05)
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": cid, "channelId": cid}]}))  # fmt: skip
            elif msg.get("op") == "advertise":
                new = [c["id"] for c in msg["channels"] if c["id"] not in subscribed]
                subscribed.update(new)
                subs = [{"id": cid, "channelId": cid} for cid in new]
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    except websockets.ConnectionClosed:
        pass
    counts["channels"] = len(subscribed)
    return counts


if __name__ == "__main__":
    print(json.dumps(asyncio.run(watch(sys.argv[1]))))
