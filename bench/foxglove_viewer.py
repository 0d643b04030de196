"""A Foxglove live-view client for scripts/bench-live.sh: connects to ws://ADDR with the SDK's
subprotocol, subscribes to every channel it is advertised, counts messages per topic until
the server closes, and prints the counts as JSON (what the Foxglove app would pull)."""
import asyncio
import json
import struct
import sys

import websockets


async def main(addr: str) -> None:
    counts: dict[str, int] = {}
    topics: dict[int, str] = {}
    subs: dict[int, int] = {}
    async with websockets.connect(
        f"ws://{addr}", subprotocols=["foxglove.sdk.v1"], max_size=None
    ) as ws:
        try:
            async for msg in ws:
                if isinstance(msg, str):
                    op = json.loads(msg)
                    if op.get("op") != "advertise":
                        continue
                    new = []
                    for c in op["channels"]:
                        topics[c["id"]] = c["topic"]
                        sid = len(subs) + 1
                        subs[sid] = c["id"]
                        new.append({"id": sid, "channelId": c["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                elif msg[0] == 1:
                    (sid,) = struct.unpack_from("<I", msg, 1)
                    t = topics[subs[sid]]
                    counts[t] = counts.get(t, 0) + 1
        except websockets.ConnectionClosed:
            pass
    print(json.dumps(counts))


asyncio.run(main(sys.argv[1]))
