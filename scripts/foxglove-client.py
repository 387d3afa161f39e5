#!/usr/bin/env python3
"""A Foxglove WebSocket client for scripts/bench-foxglove.sh: subscribes to every channel the
server advertises (subprotocol foxglove.sdk.v1) and counts what arrives; on SIGTERM prints
one line: messages and megabytes per channel kind.

usage: foxglove-client.py ws://HOST:PORT [TOPIC_SUFFIX ...]
  with suffixes, only the channels whose topic ends with one of them (e.g. hand/state view/skin)
"""
import asyncio
import json
import signal
import sys

import websockets


async def main(url, only):
    got = {"messages": 0, "bytes": 0}
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        next_id = 1

        async def read():
            nonlocal next_id
            async for m in ws:
                if isinstance(m, str):
                    msg = json.loads(m)
                    if msg.get("op") == "advertise":
                        subs = []
                        for c in msg["channels"]:
                            if only and not any(c["topic"].endswith(o) for o in only):
                                continue
                            subs.append({"id": next_id, "channelId": c["id"]})
                            next_id += 1
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    got["messages"] += 1
                    got["bytes"] += len(m)

        reader = asyncio.create_task(read())
        await stop.wait()
        reader.cancel()
    print(f"{got['messages']} messages, {got['bytes'] / 1e6:.1f} MB on {next_id - 1} channels")


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], sys.argv[2:]))
